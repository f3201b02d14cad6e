//! Mapping: the field and the poses (and exposures) of the current batch's members
//! optimised together, with pose gradients accumulated over several iterations.

use rand_chacha::ChaCha8Rng;
use rgbd::Pose;
use tch::{Kind, Tensor};

use super::objective::{Accumulated, Batch, FieldOptimisers, Objective, exposure_tensor, scalar};
use super::pose_steps::PoseSteps;
use super::session::{FrameToModel, Mapped};
use crate::exposure::{Affine, Exposure};
use crate::model::Field;
use crate::pose::{PoseDeltas, pose_tensors};
use crate::rays::RaySet;
use crate::tensor::gradients;

impl FrameToModel {
    /// Mapping: the field and the poses (and exposures) of `batch[1..]` together.
    pub(super) fn map(&mut self, iters: usize, rng: &mut ChaCha8Rng) -> Mapped {
        let config = self.config.clone();
        let device = self.device;
        let objective = Objective {
            config: &config,
            device,
        };
        let batch = self.batch.clone();
        let bases: Vec<Pose> = batch[1..].iter().map(|&i| self.poses[i]).collect();
        let mut deltas = PoseDeltas::identity(bases.len(), device);
        let starts: Vec<Affine> = batch[1..].iter().map(|&i| self.exposures[i]).collect();
        let mut exposure = Exposure::new(&starts, device);
        let mut pose_steps = PoseSteps::new(config.exposure);
        let mut pending = Accumulated::default();
        let mut out = Mapped {
            last: f64::NAN,
            note: None,
        };
        let mut field = self.field.shallow_clone();
        // The state whose loss was last finite, to return to if a step breaks it (steps
        // make new tensors, so keeping the old ones costs no copy).
        let snapshot = |f: &Field, d: &PoseDeltas, e: &Exposure| {
            (f.shallow_clone(), d.shallow_clone(), e.shallow_clone())
        };
        let mut good = snapshot(&field, &deltas, &exposure);
        for it in 0..iters {
            let loss = self.mapping_loss(&objective, &field, &deltas, &exposure, &bases, rng);
            let value = scalar(&loss);
            if !value.is_finite() {
                out.note = Some(format!(
                    "mapping stopped at iteration {it} of {iters}: loss {value}; the field and poses of the last finite loss are kept"
                ));
                (field, deltas, exposure) = snapshot(&good.0, &good.1, &good.2);
                // Adam's moments saw the broken step: start them afresh.
                self.optimisers = FieldOptimisers::new();
                break;
            }
            good = snapshot(&field, &deltas, &exposure);
            out.last = value;
            let mut inputs: Vec<&Tensor> = field.parameters().to_vec();
            if !bases.is_empty() {
                inputs.extend(pose_steps.inputs(&deltas, &exposure));
            }
            let mut grads = gradients(&loss, &inputs);
            let pose_grads = grads.split_off(5);
            let mut pose_grads = pose_grads.into_iter();
            if !bases.is_empty() {
                pending.add("rotation", pose_grads.next().flatten());
                pending.add("translation", pose_grads.next().flatten());
                pending.add("exposure", pose_grads.next().flatten());
            }
            field = self.optimisers.step(config.lr_field, &field, grads);
            if !bases.is_empty() && ((it + 1) % config.mapping_pose_every == 0 || it + 1 == iters) {
                let accumulated = ["rotation", "translation", "exposure"].map(|k| pending.take(k));
                (deltas, exposure) =
                    pose_steps.step_with(&config, 1.0, accumulated, &deltas, &exposure);
            }
        }
        // The last step's result has no loss yet: check it is finite before keeping it.
        // In the graph's own single precision: a quaternion can overflow there and still
        // normalise to a finite rotation in double precision on the host.
        let finite = |f: &Field, d: &PoseDeltas, e: &Exposure| {
            let _no_graph = tch::no_grad_guard();
            let mut sum = f.grid.table.sum(Kind::Float) + f.decoders.weight_sum();
            if !bases.is_empty() {
                let (r, t) = d.compose(&bases);
                sum = sum + r.sum(Kind::Float) + t.sum(Kind::Float) + e.values.sum(Kind::Float);
            }
            scalar(&sum).is_finite()
        };
        if out.note.is_none() && !finite(&field, &deltas, &exposure) {
            out.note = Some(format!(
                "mapping's last step (iteration {iters}) left non-finite values; the field and poses of the last finite loss are kept"
            ));
            (field, deltas, exposure) = good;
            self.optimisers = FieldOptimisers::new();
        }
        self.keep(field, &deltas, &exposure, &bases);
        out
    }

    /// The loss of one mapping iteration: fresh rays from every batch member (the
    /// anchor at its fixed pose and exposure, the others at `deltas` on `bases` with
    /// `exposure`), plus the smoothness term.
    fn mapping_loss(
        &self,
        objective: &Objective,
        field: &Field,
        deltas: &PoseDeltas,
        exposure: &Exposure,
        bases: &[Pose],
        rng: &mut ChaCha8Rng,
    ) -> Tensor {
        let config = objective.config;
        let device = objective.device;
        let batch = &self.batch;
        let anchor = [self.poses[batch[0]]];
        let anchor_exposure = exposure_tensor(&[self.exposures[batch[0]]], device);
        let rays: Vec<RaySet> = batch
            .iter()
            .map(|&i| {
                self.pixels[i]
                    .as_ref()
                    .expect("batch members have pixels")
                    .sample(config.rays_per_keyframe, rng)
            })
            .collect();
        let ray_batch = Batch::new(rays, &config.sampling, rng);
        let (ra, ta) = pose_tensors(&anchor, device);
        let (r, t, e) = if bases.is_empty() {
            (ra, ta, anchor_exposure)
        } else {
            let (rb, tb) = deltas.compose(bases);
            (
                Tensor::cat(&[ra, rb], 0),
                Tensor::cat(&[ta, tb], 0),
                Tensor::cat(&[&anchor_exposure, &exposure.values], 0),
            )
        };
        let mut loss = objective.ray_loss(field, &ray_batch, &r, &t, config.exposure.then_some(&e));
        if config.losses.smoothness > 0.0 {
            loss += objective.smoothness(field, rng) * config.losses.smoothness;
        }
        loss
    }

    /// Keeps the mapped field, and the poses and exposures of the batch's members.
    fn keep(&mut self, field: Field, deltas: &PoseDeltas, exposure: &Exposure, bases: &[Pose]) {
        let batch = &self.batch;
        self.field = field;
        for (slot, pose) in deltas.apply(bases).into_iter().enumerate() {
            self.poses[batch[slot + 1]] = pose;
        }
        if self.config.exposure {
            for (slot, value) in exposure.host().into_iter().enumerate() {
                self.exposures[batch[slot + 1]] = value;
            }
        }
    }
}
