//! The loss of a set of rays from several keyframes under their poses, the field's and
//! the poses' optimisers, and the seeded random streams.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rgbd::Pose;
use tch::{Device, Tensor};

use super::OptimizeConfig;
use super::tracking::DEPTH_AGREEMENT_M;
use crate::exposure::{self, Affine};
use crate::losses::{ray_losses, smoothness};
use crate::model::Field;
use crate::optim::{Adam, AdamConfig};
use crate::pose::pose_tensors;
use crate::rays::RaySet;
use crate::render::SamplingConfig;
use crate::tensor::{from_host, to_host};
/// The field's two optimisers.
pub(super) struct FieldOptimisers {
    pub(super) grid: Adam,
    pub(super) decoders: Adam,
}

impl FieldOptimisers {
    pub(super) fn new() -> Self {
        FieldOptimisers {
            grid: Adam::new(AdamConfig {
                beta_2: 0.99,
                epsilon: 1e-15,
                ..AdamConfig::default()
            }),
            decoders: Adam::new(AdamConfig {
                beta_2: 0.99,
                epsilon: 1e-8,
                weight_decay: 1e-6,
                ..AdamConfig::default()
            }),
        }
    }

    /// One step of both at learning rate `lr`, from the gradients of
    /// [`Field::parameters`] (in that order): the stepped field.
    pub(super) fn step(&mut self, lr: f64, field: &Field, grads: Vec<Option<Tensor>>) -> Field {
        let mut grads = grads.into_iter();
        let table = grads.next().expect("the table's gradient");
        let mut next = field.shallow_clone();
        next.grid.table = self.grid.step(lr, &[&field.grid.table], &[table]).remove(0);
        let decoders: Vec<Option<Tensor>> = grads.collect();
        let weights: [Tensor; 4] = self
            .decoders
            .step(lr, &field.decoders.weights(), &decoders)
            .try_into()
            .expect("four weights");
        next.decoders = crate::decoder::Decoders::from_weights(weights);
        next
    }
}

/// A fresh Adam (default betas, epsilon 1e-8) for one pose or exposure parameter.
pub(super) fn adam() -> Adam {
    Adam::new(AdamConfig::default())
}

pub(super) fn rng_for(seed: u64, keyframe: usize, stage: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((keyframe as u64) << 8) | stage);
    rng
}

/// The rays of one evaluation: per keyframe slot a ray set, and the sample depths of all
/// rays (row-major `[rays, samples]`).
#[derive(Clone)]
pub(super) struct Batch {
    pub(super) rays: Vec<RaySet>,
    pub(super) z: Vec<f32>,
}

impl Batch {
    pub(super) fn new(rays: Vec<RaySet>, sampling: &SamplingConfig, rng: &mut impl Rng) -> Self {
        let depth: Vec<f32> = rays.iter().flat_map(|r| r.depth_m.clone()).collect();
        let z = sampling.sample_depths(&depth, rng);
        Batch { rays, z }
    }
}

/// One rendering of a set of rays from several keyframes: the loss terms' weighted sum.
pub(super) struct Objective<'a> {
    pub(super) config: &'a OptimizeConfig,
    pub(super) device: Device,
}

impl Objective<'_> {
    /// Loss of `batch` under per-slot poses (`rotation [k, 3, 3]`, `translation [k, 3]`)
    /// and, when given, per-slot affine brightness (`[k, 2]`).
    pub(super) fn ray_loss(
        &self,
        field: &Field,
        batch: &Batch,
        rotation: &Tensor,
        translation: &Tensor,
        exposure: Option<&Tensor>,
    ) -> Tensor {
        let rays = &batch.rays;
        let mut color = Vec::new();
        let mut color_weight = Vec::new();
        let mut depth = Vec::new();
        for set in rays {
            color.extend_from_slice(&set.color);
            color_weight.extend_from_slice(&set.color_weight);
            depth.extend_from_slice(&set.depth_m);
        }
        let n = depth.len();
        let rendered = self.render(field, batch, rotation, translation);
        let predicted = match exposure {
            Some(values) => {
                let counts: Vec<usize> = rays.iter().map(RaySet::len).collect();
                exposure::apply(&rendered.color, values, &counts)
            }
            None => rendered.color,
        };
        let gt = from_host(&color, &[n, 3], self.device);
        ray_losses(
            &predicted,
            &gt,
            &color_weight,
            &rendered.depth,
            &depth,
            &rendered.sdf,
            &batch.z,
            &self.config.losses,
            self.device,
        )
        .total
    }

    /// The rays of `batch` rendered under per-slot poses (`rotation [k, 3, 3]`,
    /// `translation [k, 3]`).
    pub(super) fn render(
        &self,
        field: &Field,
        batch: &Batch,
        rotation: &Tensor,
        translation: &Tensor,
    ) -> crate::model::Rendered {
        let mut origins = Vec::with_capacity(batch.rays.len());
        let mut directions = Vec::with_capacity(batch.rays.len());
        for (slot, set) in batch.rays.iter().enumerate() {
            let n = set.len();
            let r = rotation.narrow(0, slot as i64, 1).reshape([3, 3]);
            let t = translation.narrow(0, slot as i64, 1);
            let dir = from_host(&set.direction, &[n, 3], self.device);
            directions.push(dir.matmul(&r.tr()));
            origins.push(t.expand([n as i64, 3], false));
        }
        field.render(
            &Tensor::cat(&origins, 0),
            &Tensor::cat(&directions, 0),
            &batch.z,
            self.config.field.truncation_m,
        )
    }

    /// Fraction of the rays of `batch` (one keyframe's) with measured depth whose
    /// rendered depth at `pose` lies within [`DEPTH_AGREEMENT_M`] of it.
    pub(super) fn depth_agreement(&self, field: &Field, batch: &Batch, pose: &Pose) -> f64 {
        let (r, t) = pose_tensors(std::slice::from_ref(pose), self.device);
        let rendered = self.render(field, batch, &r, &t);
        let predicted = to_host(&rendered.depth);
        let measured = &batch.rays[0].depth_m;
        let valid = measured.iter().filter(|d| **d > 0.0).count();
        let agree = measured
            .iter()
            .zip(&predicted)
            .filter(|(d, p)| **d > 0.0 && f64::from((**d - **p).abs()) < DEPTH_AGREEMENT_M)
            .count();
        agree as f64 / valid.max(1) as f64
    }

    /// Co-SLAM's smoothness term on a random axis-aligned block inside the bounds.
    pub(super) fn smoothness(&self, field: &Field, rng: &mut impl Rng) -> Tensor {
        let s = self.config.smooth_points.max(2);
        let spacing = self.config.smooth_spacing_m;
        let b = &field.bounds;
        let side = spacing * (s - 1) as f64;
        let corner: [f64; 3] = std::array::from_fn(|a| {
            let room = (b.extent_m()[a] - side - 0.1).max(0.0);
            b.min_m[a] + 0.05 + room * rng.random::<f64>() + spacing * rng.random::<f64>()
        });
        let mut pts = Vec::with_capacity(3 * s * s * s);
        for i in 0..s {
            for j in 0..s {
                for k in 0..s {
                    for (a, idx) in [i, j, k].into_iter().enumerate() {
                        pts.push((corner[a] + spacing * idx as f64) as f32);
                    }
                }
            }
        }
        let pts = from_host(&pts, &[s * s * s, 3], self.device);
        let f = field.grid_features(&pts);
        let (dim, s) = (f.size()[1], s as i64);
        smoothness(&f.reshape([s, s, s, dim]), (s * s * s) as f64)
    }
}

pub(super) use crate::tensor::scalar;

/// A constant `[k, 2]` tensor of host exposures.
pub(super) fn exposure_tensor(values: &[Affine], device: Device) -> Tensor {
    let v: Vec<f32> = values
        .iter()
        .flat_map(|[a, b]| [*a as f32, *b as f32])
        .collect();
    from_host(&v, &[values.len(), 2], device)
}

/// Sums of gradients over several iterations, per parameter, until a step takes them.
#[derive(Default)]
pub(super) struct Accumulated {
    pub(super) sums: Vec<(&'static str, Tensor)>,
}

impl Accumulated {
    /// Adds `grad` (nothing when `None`) to the sum of `name`.
    pub(super) fn add(&mut self, name: &'static str, grad: Option<Tensor>) {
        let Some(g) = grad else {
            return;
        };
        match self.sums.iter_mut().find(|(n, _)| *n == name) {
            Some((_, sum)) => *sum = &*sum + g,
            None => self.sums.push((name, g)),
        }
    }

    /// The sum of `name`, emptied (`None` when nothing was added since).
    pub(super) fn take(&mut self, name: &'static str) -> Option<Tensor> {
        let pos = self.sums.iter().position(|(n, _)| *n == name)?;
        Some(self.sums.swap_remove(pos).1)
    }
}
