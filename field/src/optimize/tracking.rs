//! Tracking one keyframe against the frozen field: from one start, on fixed or fresh
//! rays, and the spread of its loss over sample draws.

use rand_chacha::ChaCha8Rng;
use rgbd::Pose;

use super::OptimizeConfig;
use super::objective::{Batch, Objective, exposure_tensor, scalar};
use super::pose_steps::PoseSteps;
use crate::exposure::{Affine, Exposure};
use crate::model::Field;
use crate::pose::{PoseDeltas, pose_tensors};
use crate::rays::KeyframePixels;
/// Tracking's result.
pub(super) struct Tracked {
    pub(super) pose: Pose,
    pub(super) exposure: Affine,
    pub(super) first: f64,
    pub(super) best: f64,
    pub(super) best_iter: usize,
    pub(super) note: Option<String>,
}

/// Tracking: the pose (and exposure) of the rays of `batch` (one keyframe's) against
/// the frozen field, starting at `base` and `exposure_start`.
pub(super) fn track(
    frozen: &Field,
    pixels: &KeyframePixels,
    mut batch: Batch,
    base: &Pose,
    exposure_start: Affine,
    objective: &Objective,
    rng: &mut ChaCha8Rng,
) -> Tracked {
    let config = objective.config;
    if config.tracking_resample_rays {
        return track_resampled(frozen, pixels, &batch, base, exposure_start, objective, rng);
    }
    let device = objective.device;
    let bases = std::slice::from_ref(base);
    let mut deltas = PoseDeltas::identity(1, device);
    let mut exposure = Exposure::new(&[exposure_start], device);
    let mut steps = PoseSteps::new(config.exposure);
    let mut out = Tracked {
        pose: *base,
        exposure: exposure_start,
        first: f64::NAN,
        best: f64::INFINITY,
        best_iter: 0,
        note: None,
    };
    let iters = config.tracking_iters.max(1);
    for it in 0..iters {
        if it > 0 && !config.tracking_fixed_samples {
            batch.z = config.sampling.sample_depths(&batch.rays[0].depth_m, rng);
        }
        let (r, t) = deltas.compose(bases);
        let e = config.exposure.then_some(&exposure.values);
        let loss = objective.ray_loss(frozen, &batch, &r, &t, e);
        let value = scalar(&loss);
        if it == 0 {
            out.first = value;
        }
        if !value.is_finite() {
            out.note = Some(format!(
                "tracking stopped at iteration {it}: loss {value}; the best pose so far is kept"
            ));
            break;
        }
        if value < out.best {
            out.best = value;
            out.best_iter = it;
            out.pose = deltas.apply(bases).remove(0);
            out.exposure = exposure.host()[0];
        }
        if config.tracking_iters == 0 || it + 1 == iters {
            // The last evaluation needs no step: its pose is only a candidate.
            break;
        }
        let decay = tracking_decay(config, it, iters);
        (deltas, exposure) = steps.step(config, decay, &loss, &deltas, &exposure);
    }
    out
}

/// The tracking learning-rate factor at iteration `it` of `iters`: exponential from the
/// start factor to the end factor.
fn tracking_decay(config: &OptimizeConfig, it: usize, iters: usize) -> f64 {
    let (a, b) = (
        config.tracking_lr_start_factor,
        config.tracking_lr_end_factor,
    );
    if iters > 1 {
        a * (b / a).powf(it as f64 / (iters - 1) as f64)
    } else {
        a
    }
}

/// Tracking on fresh rays every iteration (stochastic descent on the whole keyframe's
/// loss, not on one draw of rays): the last pose is kept, and the start's and the kept
/// pose's losses are both measured on `eval`'s rays so that they compare.
fn track_resampled(
    frozen: &Field,
    pixels: &KeyframePixels,
    eval: &Batch,
    base: &Pose,
    exposure_start: Affine,
    objective: &Objective,
    rng: &mut ChaCha8Rng,
) -> Tracked {
    let config = objective.config;
    let device = objective.device;
    let bases = std::slice::from_ref(base);
    let loss_on_eval = |deltas: &PoseDeltas, exposure: &Exposure| {
        let _no_graph = tch::no_grad_guard();
        let (r, t) = deltas.compose(bases);
        let e = config.exposure.then_some(&exposure.values);
        scalar(&objective.ray_loss(frozen, eval, &r, &t, e))
    };
    let mut deltas = PoseDeltas::identity(1, device);
    let mut exposure = Exposure::new(&[exposure_start], device);
    let mut steps = PoseSteps::new(config.exposure);
    let first = loss_on_eval(&deltas, &exposure);
    let mut note = None;
    let iters = config.tracking_iters;
    for it in 0..iters {
        let batch = Batch::new(
            vec![pixels.sample(config.rays_per_keyframe, rng)],
            &config.sampling,
            rng,
        );
        let (r, t) = deltas.compose(bases);
        let e = config.exposure.then_some(&exposure.values);
        let loss = objective.ray_loss(frozen, &batch, &r, &t, e);
        let value = scalar(&loss);
        if !value.is_finite() {
            note = Some(format!(
                "tracking stopped at iteration {it}: loss {value}; the last pose with a finite loss is kept"
            ));
            break;
        }
        let good = (deltas.shallow_clone(), exposure.shallow_clone());
        let decay = tracking_decay(config, it, iters);
        (deltas, exposure) = steps.step(config, decay, &loss, &deltas, &exposure);
        // The last step has no loss of its own yet: measure it on the evaluation rays.
        if it + 1 == iters && !loss_on_eval(&deltas, &exposure).is_finite() {
            note = Some(format!(
                "tracking's last step (iteration {iters}) gave a non-finite loss; the pose before it is kept"
            ));
            (deltas, exposure) = good;
        }
    }
    let best = loss_on_eval(&deltas, &exposure);
    Tracked {
        pose: deltas.apply(bases).remove(0),
        exposure: exposure.host()[0],
        first,
        best,
        best_iter: iters,
        note,
    }
}

/// Rendered and measured depth agree when closer than this, metres (half Co-SLAM's
/// truncation).
pub const DEPTH_AGREEMENT_M: f64 = 0.05;

/// Draws of the sample depths behind [`KeyframeDiagnostics::tracking_loss_sampling_std`].
pub const SPREAD_DRAWS: usize = 8;

/// The standard deviation of the loss at `tracked`'s pose and exposure over fresh
/// sample depths for the rays of `batch`.
pub(super) fn sampling_spread(
    frozen: &Field,
    batch: &Batch,
    tracked: &Tracked,
    objective: &Objective,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let config = objective.config;
    let device = objective.device;
    let (r, t) = pose_tensors(std::slice::from_ref(&tracked.pose), device);
    let e = exposure_tensor(&[tracked.exposure], device);
    let losses: Vec<f64> = (0..SPREAD_DRAWS)
        .map(|_| {
            let draw = Batch {
                rays: batch.rays.clone(),
                z: config.sampling.sample_depths(&batch.rays[0].depth_m, rng),
            };
            scalar(&objective.ray_loss(frozen, &draw, &r, &t, config.exposure.then_some(&e)))
        })
        .collect();
    let mean = losses.iter().sum::<f64>() / losses.len() as f64;
    (losses.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (losses.len() - 1) as f64).sqrt()
}
