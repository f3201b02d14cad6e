//! Frame-to-model pose optimisation (METHOD.md §4): tracking and mapping against the
//! field, and the one entry point [`optimize_poses`].
//!
//! For keyframes `0..n` with initial poses `T0_i`:
//! 1. Bounds from the depth under the initial poses; a fresh field; keyframe 0 is the
//!    anchor and is mapped alone (`first_mapping_iters`, pose fixed).
//! 2. For each next keyframe `i`: its untracked pose chains the initial relative pose onto
//!    the mapped previous one, `T_i = T^_{i-1} (T0_{i-1}^-1 T0_i)`; **tracking** optimises
//!    it against the frozen field (`tracking_iters`, `rays_per_keyframe` rays drawn once,
//!    fresh sample depths each iteration) and keeps the best-loss pose; the keyframe joins
//!    the batch and **mapping** optimises the field and the poses of every batch member
//!    but the first (the anchor) for `mapping_iters`, each iteration drawing
//!    `rays_per_keyframe` new rays from every member. When the batch holds `batch_size`
//!    keyframes it empties except its last, which anchors the next batch.
//!
//! Optimisers (METHOD-SOURCES.md §5.4): Adam on the grid (lr 0.01, betas 0.9/0.99, eps
//! 1e-15), on the decoders (lr 0.01, betas 0.9/0.99, weight decay 1e-6) and on the poses
//! (lr 1e-3 for rotation and for translation, default betas), one fresh pose optimiser
//! per tracking or mapping round, the field's optimisers kept for the whole run.
//! Every random choice derives from `(seed, keyframe, stage)`.

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, decay::WeightDecayConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rgbd::{Pose, RgbdFrame};

use crate::losses::{LossConfig, ray_losses, smoothness};
use crate::model::{Bounds, Field, FieldConfig};
use crate::pose::{PoseDeltas, pose_tensors};
use crate::rays::{KeyframePixels, RaySet};
use crate::render::SamplingConfig;

/// Everything [`optimize_poses`] needs to know.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimizeConfig {
    /// Field layout.
    pub field: FieldConfig,
    /// Ray samples.
    pub sampling: SamplingConfig,
    /// Loss weights.
    pub losses: LossConfig,
    /// Rays per keyframe per iteration (N_t = 1024).
    pub rays_per_keyframe: usize,
    /// Tracking iterations per keyframe (100).
    pub tracking_iters: usize,
    /// Mapping iterations after each new keyframe.
    pub mapping_iters: usize,
    /// Mapping iterations on the anchor keyframe alone (Co-SLAM ScanNet: 500).
    pub first_mapping_iters: usize,
    /// Keyframes per mapping batch (B).
    pub batch_size: usize,
    /// Border pixels never sampled (Co-SLAM: 20).
    pub edge_px: u32,
    /// Margin added to the depth bounds, metres (0.2).
    pub bounds_margin_m: f64,
    /// Field learning rate (grid and decoders, 0.01).
    pub lr_field: f64,
    /// Pose rotation learning rate (1e-3).
    pub lr_rotation: f64,
    /// Pose translation learning rate (1e-3).
    pub lr_translation: f64,
    /// Points per side of the smoothness block (Co-SLAM 64; see [`Default`]).
    pub smooth_points: usize,
    /// Spacing of the smoothness block, metres (0.1).
    pub smooth_spacing_m: f64,
    /// Seed of every random choice.
    pub seed: u64,
}

impl Default for OptimizeConfig {
    /// The paper's settings (METHOD.md §4: 1024 rays, 32 + 21 samples, 100 tracking
    /// iterations) with Co-SLAM's where the paper is silent (optimisers, first-frame
    /// mapping, edges, truncation). Not from either source: 100 mapping iterations per new
    /// keyframe (F2M maps keyframes 20 frames apart, where Co-SLAM maps every 5th frame 10
    /// times), a batch of 5 keyframes, and a 32^3 smoothness block instead of Co-SLAM's
    /// 64^3 (a 64^3 block is 4.6x the points of the rays of one keyframe on the CPU).
    fn default() -> Self {
        OptimizeConfig {
            field: FieldConfig::default(),
            sampling: SamplingConfig::default(),
            losses: LossConfig::default(),
            rays_per_keyframe: 1024,
            tracking_iters: 100,
            mapping_iters: 100,
            first_mapping_iters: 500,
            batch_size: 5,
            edge_px: 20,
            bounds_margin_m: 0.2,
            lr_field: 0.01,
            lr_rotation: 1e-3,
            lr_translation: 1e-3,
            smooth_points: 32,
            smooth_spacing_m: 0.1,
            seed: 0,
        }
    }
}

/// What happened to one keyframe.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KeyframeDiagnostics {
    /// Keyframe index.
    pub index: usize,
    /// Pose before tracking (chained from the initial relative pose).
    pub untracked: Pose,
    /// Pose after tracking.
    pub tracked: Pose,
    /// Final (mapped) pose.
    pub mapped: Pose,
    /// Tracking loss at the untracked pose.
    pub tracking_loss_first: f64,
    /// Best tracking loss (the kept pose's).
    pub tracking_loss_best: f64,
    /// Iteration of the best tracking loss.
    pub tracking_best_iter: usize,
    /// Loss of the last mapping iteration after this keyframe joined.
    pub mapping_loss_last: f64,
    /// Wall time of tracking, seconds.
    pub tracking_s: f64,
    /// Wall time of the mapping round after this keyframe joined, seconds.
    pub mapping_s: f64,
}

/// The result of [`optimize_poses`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct PoseRefinement {
    /// Refined `world_from_camera` per keyframe (the first equals its initial pose).
    pub world_from_camera: Vec<Pose>,
    /// Per-keyframe record.
    pub keyframes: Vec<KeyframeDiagnostics>,
    /// The bounds the field used.
    pub bounds: Bounds,
}

/// Why [`optimize_poses`] could not run.
#[derive(Debug, thiserror::Error)]
pub enum OptimizeError {
    /// Frames and poses differ in number.
    #[error("{frames} frames but {poses} initial poses")]
    Mismatch {
        /// Frames given.
        frames: usize,
        /// Poses given.
        poses: usize,
    },
    /// No frame has valid depth.
    #[error("no keyframe has valid depth: the scene bounds are undefined")]
    NoDepth,
    /// A keyframe has no pixel inside the border margin.
    #[error("keyframe {index} ({id}) has no pixel inside the {edge_px}-pixel border")]
    TooSmall {
        /// Keyframe index.
        index: usize,
        /// Frame id.
        id: String,
        /// The margin.
        edge_px: u32,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
}

/// Progress reports, one per finished stage.
#[derive(Clone, Debug)]
pub enum Progress {
    /// The anchor keyframe was mapped alone.
    FirstMapping {
        /// Final loss.
        loss: f64,
    },
    /// Keyframe `index` of `total` was tracked and mapped.
    Keyframe {
        /// Index.
        index: usize,
        /// Keyframes in all.
        total: usize,
        /// Its diagnostics so far.
        diagnostics: Box<KeyframeDiagnostics>,
    },
}

/// The field's two optimisers.
struct FieldOptimisers {
    grid: ModuleOptimizer,
    decoders: ModuleOptimizer,
}

impl FieldOptimisers {
    fn new() -> Self {
        FieldOptimisers {
            grid: AdamConfig::new()
                .with_beta_2(0.99)
                .with_epsilon(1e-15)
                .init(),
            decoders: AdamConfig::new()
                .with_beta_2(0.99)
                .with_epsilon(1e-8)
                .with_weight_decay(Some(WeightDecayConfig::new(1e-6)))
                .init(),
        }
    }
}

/// A fresh pose optimiser pair (rotation, translation).
fn pose_optimisers() -> (ModuleOptimizer, ModuleOptimizer) {
    let adam = || AdamConfig::new().with_epsilon(1e-8).init();
    (adam(), adam())
}

fn rng_for(seed: u64, keyframe: usize, stage: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((keyframe as u64) << 8) | stage);
    rng
}

/// One rendering of a set of rays from several keyframes: the loss terms' weighted sum.
struct Objective<'a> {
    config: &'a OptimizeConfig,
    device: &'a Device,
}

impl Objective<'_> {
    /// Loss of `rays` (one set per keyframe slot) under per-slot poses
    /// (`rotation [k, 3, 3]`, `translation [k, 3]`).
    fn ray_loss(
        &self,
        field: &Field,
        rays: &[RaySet],
        rotation: Tensor<3>,
        translation: Tensor<2>,
        rng: &mut impl Rng,
    ) -> Tensor<1> {
        let mut origins = Vec::with_capacity(rays.len());
        let mut directions = Vec::with_capacity(rays.len());
        let mut color = Vec::new();
        let mut depth = Vec::new();
        for (slot, set) in rays.iter().enumerate() {
            let n = set.len();
            let r = rotation.clone().narrow(0, slot, 1).reshape([3, 3]);
            let t = translation.clone().narrow(0, slot, 1);
            let dir =
                Tensor::<2>::from_data(TensorData::new(set.direction.clone(), [n, 3]), self.device);
            directions.push(dir.matmul(r.transpose()));
            origins.push(t.expand([n, 3]));
            color.extend_from_slice(&set.color);
            depth.extend_from_slice(&set.depth_m);
        }
        let n = depth.len();
        let z = self.config.sampling.sample_depths(&depth, rng);
        let rendered = field.render(
            Tensor::cat(origins, 0),
            Tensor::cat(directions, 0),
            &z,
            self.config.field.truncation_m,
        );
        let gt = Tensor::<2>::from_data(TensorData::new(color, [n, 3]), self.device);
        ray_losses(
            rendered.color,
            gt,
            rendered.depth,
            &depth,
            rendered.sdf,
            &z,
            &self.config.losses,
            self.device,
        )
        .total
    }

    /// Co-SLAM's smoothness term on a random axis-aligned block inside the bounds.
    fn smoothness(&self, field: &Field, rng: &mut impl Rng) -> Tensor<1> {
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
        let pts = Tensor::<2>::from_data(TensorData::new(pts, [s * s * s, 3]), self.device);
        let f = field.grid_features(pts);
        let dim = f.dims()[1];
        smoothness(f.reshape([s, s, s, dim]), (s * s * s) as f64)
    }
}

fn scalar(t: &Tensor<1>) -> f64 {
    f64::from(t.clone().into_scalar::<f32>())
}

/// Tracking: the pose of `pixels` against the frozen `field`, starting at `base`.
/// Returns (best pose, first loss, best loss, best iteration).
fn track(
    field: &Field,
    pixels: &KeyframePixels,
    base: &Pose,
    objective: &Objective,
    rng: &mut ChaCha8Rng,
) -> (Pose, f64, f64, usize) {
    let config = objective.config;
    let frozen = field.clone().no_grad();
    let rays = [pixels.sample(config.rays_per_keyframe, rng)];
    let bases = std::slice::from_ref(base);
    let mut deltas = PoseDeltas::identity(1, objective.device);
    let (mut opt_r, mut opt_t) = pose_optimisers();
    let (mut best, mut first, mut best_loss, mut best_iter) = (*base, f64::NAN, f64::INFINITY, 0);
    for it in 0..config.tracking_iters {
        let (r, t) = deltas.compose(bases);
        let loss = objective.ray_loss(&frozen, &rays, r, t, rng);
        let value = scalar(&loss);
        if it == 0 {
            first = value;
        }
        if value < best_loss {
            best_loss = value;
            best_iter = it;
            best = deltas.apply(bases).remove(0);
        }
        let mut grads = loss.backward();
        let (rid, tid) = deltas.ids();
        let gr = GradientsParams::from_params(&mut grads, &deltas, &[rid]);
        let gt = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
        deltas = opt_r.step(config.lr_rotation, deltas, gr);
        deltas = opt_t.step(config.lr_translation, deltas, gt);
    }
    if config.tracking_iters == 0 {
        let (r, t) = deltas.compose(bases);
        first = scalar(&objective.ray_loss(&frozen, &rays, r, t, rng));
        best_loss = first;
    }
    (best, first, best_loss, best_iter)
}

/// Mapping: the field and the poses of `batch[1..]` (indices into `poses`) together.
/// Returns the field and the last iteration's loss.
#[allow(clippy::too_many_arguments)]
fn map(
    mut field: Field,
    optimisers: &mut FieldOptimisers,
    pixels: &[KeyframePixels],
    poses: &mut [Pose],
    batch: &[usize],
    iters: usize,
    objective: &Objective,
    rng: &mut ChaCha8Rng,
) -> (Field, f64) {
    let config = objective.config;
    let device = objective.device;
    let anchor = [poses[batch[0]]];
    let bases: Vec<Pose> = batch[1..].iter().map(|&i| poses[i]).collect();
    let mut deltas = PoseDeltas::identity(bases.len(), device);
    let (mut opt_r, mut opt_t) = pose_optimisers();
    let mut last = f64::NAN;
    for _ in 0..iters {
        let rays: Vec<RaySet> = batch
            .iter()
            .map(|&i| pixels[i].sample(config.rays_per_keyframe, rng))
            .collect();
        let (ra, ta) = pose_tensors(&anchor, device);
        let (r, t) = if bases.is_empty() {
            (ra, ta)
        } else {
            let (rb, tb) = deltas.compose(&bases);
            (Tensor::cat(vec![ra, rb], 0), Tensor::cat(vec![ta, tb], 0))
        };
        let mut loss = objective.ray_loss(&field, &rays, r, t, rng);
        if config.losses.smoothness > 0.0 {
            loss = loss
                + objective
                    .smoothness(&field, rng)
                    .mul_scalar(config.losses.smoothness);
        }
        last = scalar(&loss);
        let mut grads = loss.backward();
        let g_grid = GradientsParams::from_module(&mut grads, &field.grid);
        let g_dec = GradientsParams::from_module(&mut grads, &field.decoders);
        field.grid = optimisers.grid.step(config.lr_field, field.grid, g_grid);
        field.decoders = optimisers
            .decoders
            .step(config.lr_field, field.decoders, g_dec);
        if !bases.is_empty() {
            let (rid, tid) = deltas.ids();
            let gr = GradientsParams::from_params(&mut grads, &deltas, &[rid]);
            let gt = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
            deltas = opt_r.step(config.lr_rotation, deltas, gr);
            deltas = opt_t.step(config.lr_translation, deltas, gt);
        }
    }
    for (slot, pose) in deltas.apply(&bases).into_iter().enumerate() {
        poses[batch[slot + 1]] = pose;
    }
    (field, last)
}

/// Refines the `world_from_camera` poses of `keyframes` (in order; the first is the
/// anchor and keeps its pose) by frame-to-model optimisation. Only the initial poses'
/// relative motion between consecutive keyframes is used, as registration would give it.
pub fn optimize_poses(
    keyframes: &[RgbdFrame],
    initial_world_from_camera: &[Pose],
    config: &OptimizeConfig,
    device: &Device,
    mut progress: impl FnMut(&Progress),
) -> Result<PoseRefinement, OptimizeError> {
    if keyframes.len() != initial_world_from_camera.len() {
        return Err(OptimizeError::Mismatch {
            frames: keyframes.len(),
            poses: initial_world_from_camera.len(),
        });
    }
    if config.batch_size < 2 {
        return Err(OptimizeError::Config(format!(
            "batch_size {} (at least 2: the anchor and one keyframe)",
            config.batch_size
        )));
    }
    if config.rays_per_keyframe == 0 || config.sampling.per_ray() == 0 {
        return Err(OptimizeError::Config(
            "no rays or no samples per ray".into(),
        ));
    }
    let device = &device.clone().autodiff();
    let bounds = Bounds::from_depth(
        keyframes,
        initial_world_from_camera,
        8,
        config.bounds_margin_m,
    )
    .ok_or(OptimizeError::NoDepth)?;
    let pixels: Vec<KeyframePixels> = keyframes
        .iter()
        .map(|f| KeyframePixels::new(f, config.edge_px))
        .collect();
    if let Some(i) = pixels.iter().position(|p| p.candidate_count() == 0) {
        return Err(OptimizeError::TooSmall {
            index: i,
            id: keyframes[i].id.clone(),
            edge_px: config.edge_px,
        });
    }
    let objective = Objective { config, device };
    let mut field = Field::new(bounds, &config.field, config.seed, device);
    let mut optimisers = FieldOptimisers::new();
    let mut poses: Vec<Pose> = vec![initial_world_from_camera[0]];
    let mut diagnostics = Vec::new();
    if keyframes.is_empty() {
        return Ok(PoseRefinement {
            world_from_camera: poses,
            keyframes: diagnostics,
            bounds,
        });
    }
    let mut rng = rng_for(config.seed, 0, 1);
    let (f, first_loss) = map(
        field,
        &mut optimisers,
        &pixels,
        &mut poses,
        &[0],
        config.first_mapping_iters,
        &objective,
        &mut rng,
    );
    field = f;
    progress(&Progress::FirstMapping { loss: first_loss });
    let mut batch = vec![0usize];
    for i in 1..keyframes.len() {
        let prev_from_this =
            initial_world_from_camera[i - 1].inverse().0 * initial_world_from_camera[i].0;
        let untracked = Pose(poses[i - 1].0 * prev_from_this);
        let start = Instant::now();
        let mut rng = rng_for(config.seed, i, 2);
        let (tracked, first, best, best_iter) =
            track(&field, &pixels[i], &untracked, &objective, &mut rng);
        let tracking_s = start.elapsed().as_secs_f64();
        poses.push(tracked);
        batch.push(i);
        let start = Instant::now();
        let mut rng = rng_for(config.seed, i, 3);
        let (f, last) = map(
            field,
            &mut optimisers,
            &pixels,
            &mut poses,
            &batch,
            config.mapping_iters,
            &objective,
            &mut rng,
        );
        field = f;
        let d = KeyframeDiagnostics {
            index: i,
            untracked,
            tracked,
            mapped: poses[i],
            tracking_loss_first: first,
            tracking_loss_best: best,
            tracking_best_iter: best_iter,
            mapping_loss_last: last,
            tracking_s,
            mapping_s: start.elapsed().as_secs_f64(),
        };
        progress(&Progress::Keyframe {
            index: i,
            total: keyframes.len(),
            diagnostics: Box::new(d.clone()),
        });
        diagnostics.push(d);
        if batch.len() >= config.batch_size {
            batch = vec![i];
        }
    }
    // Later mapping rounds move earlier batch members: report the final poses.
    for d in &mut diagnostics {
        d.mapped = poses[d.index];
    }
    Ok(PoseRefinement {
        world_from_camera: poses,
        keyframes: diagnostics,
        bounds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::HashGridSpec;
    use burn::module::Param;
    use rgbd::synthetic::room_frame;

    /// d(loss)/d(pose parameters) of a whole rendering against central differences of the
    /// loss, on a coarse grid (fine levels make finite differences cross cells), within
    /// 10 % (f32 differences through trilinear cells and ReLU kinks).
    #[test]
    fn pose_gradients_match_finite_differences() {
        let device = Device::flex().autodiff();
        let k = rgbd::Intrinsics {
            fx: 30.0,
            fy: 30.0,
            cx: 15.5,
            cy: 11.5,
            width: 32,
            height: 24,
        };
        let frame = room_frame(0, &k, 5.0);
        let pose = frame.world_from_camera.unwrap();
        let mut config = OptimizeConfig::default();
        config.sampling.jitter = false;
        config.sampling.far_m = 6.0;
        config.edge_px = 2;
        let bounds = Bounds {
            min_m: [-4.5, -3.5, -2.0],
            max_m: [4.5, 3.5, 2.0],
        };
        let mut field = Field::new(bounds, &config.field, 5, &device);
        field.grid.spec = HashGridSpec {
            levels: 2,
            features: 2,
            base_resolution: 6.0,
            per_level_scale: 1.5,
            log2_table: 12,
        };
        let (_, rows) = field.grid.spec.offsets();
        let values: Vec<f32> = (0..rows * 2)
            .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
            .collect();
        field.grid.table = Param::from_tensor(Tensor::from_data(
            TensorData::new(values, [rows, 2]),
            &device,
        ));
        // The decoders expect 32 grid features: a 2-level grid gives 4, so rebuild them.
        field.decoders = crate::decoder::Decoders::new(4, 48, &config.field.decoder, 9, &device);
        let field = field.no_grad();
        let objective = Objective {
            config: &config,
            device: &device,
        };
        let pixels = KeyframePixels::new(&frame, config.edge_px);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let rays = [pixels.sample(64, &mut rng)];
        let loss_at = |q: [f32; 4], t: [f32; 3]| -> (f64, Vec<f32>, Vec<f32>) {
            let deltas = PoseDeltas {
                rotation: Param::from_tensor(Tensor::from_data(
                    TensorData::new(q.to_vec(), [1, 4]),
                    &device,
                )),
                translation: Param::from_tensor(Tensor::from_data(
                    TensorData::new(t.to_vec(), [1, 3]),
                    &device,
                )),
            };
            let (r, tr) = deltas.compose(std::slice::from_ref(&pose));
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let loss = objective.ray_loss(&field, &rays, r, tr, &mut rng);
            let value = scalar(&loss);
            let grads = loss.backward();
            let gq = deltas.rotation.val().grad(&grads).unwrap();
            let gt = deltas.translation.val().grad(&grads).unwrap();
            (
                value,
                gq.to_data().try_to_vec().unwrap(),
                gt.to_data().try_to_vec().unwrap(),
            )
        };
        let q0 = [1.0f32, 0.01, -0.02, 0.015];
        let t0 = [0.03f32, -0.02, 0.01];
        let (_, gq, gt) = loss_at(q0, t0);
        let h = 2e-3f32;
        let mut checked = 0;
        for d in 0..3 {
            let (mut a, mut b) = (t0, t0);
            a[d] += h;
            b[d] -= h;
            let fd = (loss_at(q0, a).0 - loss_at(q0, b).0) / (2.0 * f64::from(h));
            let an = f64::from(gt[d]);
            assert!(
                (fd - an).abs() < 0.1 * fd.abs().max(an.abs()).max(0.05),
                "translation {d}: analytic {an} vs numeric {fd}"
            );
            checked += 1;
        }
        // A quaternion step turns the camera by about 2 h rad: at 3 m that moves points
        // 6 mm per 1e-3, so a smaller step keeps the samples' masks unchanged.
        let h = 3e-4f32;
        for d in 1..4 {
            let (mut a, mut b) = (q0, q0);
            a[d] += h;
            b[d] -= h;
            let fd = (loss_at(a, t0).0 - loss_at(b, t0).0) / (2.0 * f64::from(h));
            let an = f64::from(gq[d]);
            assert!(
                (fd - an).abs() < 0.1 * fd.abs().max(an.abs()).max(0.05),
                "quaternion {d}: analytic {an} vs numeric {fd}"
            );
            checked += 1;
        }
        assert_eq!(checked, 6);
    }
}
