//! Frame-to-model pose optimisation (METHOD.md §4): tracking and mapping against the
//! field, keyframe by keyframe ([`FrameToModel`]), and the one-shot entry point
//! [`optimize_poses`].
//!
//! For keyframes `0..n`:
//! 1. A fresh field over the given bounds; keyframe 0 is the anchor and is mapped alone
//!    (`first_mapping_iters`, pose fixed).
//! 2. Each next keyframe `i` arrives with an untracked pose. **Tracking** optimises it
//!    against the frozen field (`tracking_iters`, `rays_per_keyframe` rays drawn once,
//!    with their sample depths drawn once too when `tracking_fixed_samples`, learning
//!    rates going exponentially from `tracking_lr_start_factor` to
//!    `tracking_lr_end_factor` times the pose learning rates) and keeps the best-loss
//!    pose; with `tracking_constant_velocity` it tracks from the constant-velocity pose
//!    too, on the same rays, and keeps the start that ends at the lower loss. The keyframe joins the batch and **mapping** optimises the field and the poses
//!    of every batch member but the first (the anchor) for `mapping_iters`, each
//!    iteration drawing `rays_per_keyframe` new rays from every member; pose gradients
//!    accumulate over `mapping_pose_every` iterations per pose step (Co-SLAM's
//!    `pose_accum_step`). When the batch holds `batch_size` keyframes it is complete
//!    ([`Added::completed_batch`]) and empties except its last, which anchors the next.
//! 3. With `exposure`, every keyframe also has an affine brightness ([`crate::exposure`])
//!    learnt with its pose in tracking and mapping; the anchor's is the identity.
//!
//! [`optimize_poses`] chains the initial poses' relative motion onto the mapped previous
//! keyframe, `T_i = T^_{i-1} (T0_{i-1}^-1 T0_i)`, as chained registrations would give it.
//!
//! Optimisers (METHOD-SOURCES.md §5.4): Adam on the grid (lr 0.01, betas 0.9/0.99, eps
//! 1e-15), on the decoders (lr 0.01, betas 0.9/0.99, weight decay 1e-6) and on the poses
//! (lr 1e-3 for rotation and for translation, default betas), one fresh pose optimiser
//! per tracking or mapping round, the field's optimisers kept for the whole run.
//! Every random choice derives from `(seed, keyframe, stage)`.
//!
//! Nothing turns NaN silently: a non-finite loss stops the tracking or mapping round
//! before its step, keeps the last good state and is recorded in the keyframe's notes.
//! A keyframe with valid depth on fewer than [`MIN_DEPTH_FRACTION`] of its pixels is
//! skipped (its pose stays untracked, it does not join the batch), with the reason
//! recorded.

use std::time::Instant;

use burn::module::{Module, ParamId};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, decay::WeightDecayConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rgbd::{Pose, RgbdFrame};

use crate::exposure::{self, Affine, Exposure};
use crate::losses::{LossConfig, ray_losses, smoothness};
use crate::model::{Bounds, Field, FieldConfig};
use crate::pose::{PoseDeltas, pose_tensors};
use crate::rays::{ColorMask, KeyframePixels, RaySet};
use crate::render::SamplingConfig;

/// Keyframes with valid depth on fewer than this fraction of their sampled pixels are
/// skipped: the losses would have almost nothing to compare.
pub const MIN_DEPTH_FRACTION: f64 = 0.01;

/// Everything [`optimize_poses`] needs to know.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimizeConfig {
    /// Field layout.
    pub field: FieldConfig,
    /// Ray samples.
    pub sampling: SamplingConfig,
    /// Loss weights.
    pub losses: LossConfig,
    /// Which pixels' colour the losses use. The default drops a 4 px band at depth
    /// edges, for colour of unknown registration; callers that know how the colour was
    /// stored take [`ColorMask::for_registration`] (as `f2m` does).
    pub color_mask: ColorMask,
    /// Learn a per-keyframe affine brightness (auto-exposure) with the poses. Off by
    /// default: on a sequence whose exposure is fixed (ICL-NUIM) the two extra unknowns
    /// per keyframe trade against the pose; turn it on where the capture changed
    /// exposure (the registry's `auto_exposure`, as `f2m optimize-poses` does).
    pub exposure: bool,
    /// Rays per keyframe per iteration (N_t = 1024).
    pub rays_per_keyframe: usize,
    /// Tracking iterations per keyframe (100).
    pub tracking_iters: usize,
    /// Tracking draws its rays' sample depths once, not every iteration, so that every
    /// iteration's loss is the same function of the pose and the best-loss pose is the
    /// best pose, not the luckiest jitter.
    pub tracking_fixed_samples: bool,
    /// Tracking draws new rays (and samples) every iteration and keeps the last pose:
    /// stochastic descent on the whole keyframe's loss rather than on one draw of
    /// `rays_per_keyframe` rays, whose own optimum scatters with the draw. The loss
    /// reported (and compared between starts) is measured on one fixed draw.
    pub tracking_resample_rays: bool,
    /// Tracking's learning rates start at this factor of `lr_rotation` and
    /// `lr_translation`...
    pub tracking_lr_start_factor: f64,
    /// ...and decay exponentially to this factor of them at the last iteration (both 1
    /// keep them constant).
    pub tracking_lr_end_factor: f64,
    /// Tracking also starts from the constant-velocity pose (the previous keyframe's
    /// motion applied once more) and keeps whichever start ends at the lower loss, on the
    /// same rays and samples. It catches a registration that failed outright.
    pub tracking_constant_velocity: bool,
    /// A tracked keyframe whose rendered depth agrees with its measured depth (within
    /// [`DEPTH_AGREEMENT_M`]) on fewer than this fraction of its rays did not converge: it
    /// keeps its untracked pose and is not mapped (recorded as skipped). 0 keeps every
    /// keyframe.
    pub tracking_min_depth_agreement: f64,
    /// Mapping iterations after each new keyframe.
    pub mapping_iters: usize,
    /// Mapping iterations on the anchor keyframe alone (Co-SLAM ScanNet: 500).
    pub first_mapping_iters: usize,
    /// Mapping steps the poses (and exposures) once per this many iterations, on their
    /// accumulated gradients (Co-SLAM's `pose_accum_step` 5; 1 steps every iteration).
    pub mapping_pose_every: usize,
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
    /// Exposure learning rate (log-gain and bias).
    pub lr_exposure: f64,
    /// Points per side of the smoothness block (Co-SLAM 64; see [`Default`]).
    pub smooth_points: usize,
    /// Spacing of the smoothness block, metres (0.1).
    pub smooth_spacing_m: f64,
    /// Seed of every random choice.
    pub seed: u64,
}

impl Default for OptimizeConfig {
    /// The paper's settings (METHOD.md §4: 1024 rays, 32 + 21 samples, 100 tracking
    /// iterations) with Co-SLAM's where the paper is silent (optimisers, edges,
    /// truncation, pose steps every 5 mapping iterations). Not from either source, and
    /// measured on the real 7-Scenes sequence and ICL-NUIM (reports/pose-refinement/):
    /// 30 mapping iterations per new keyframe and 200 on the anchor (F2M maps keyframes
    /// 20 frames apart, where Co-SLAM maps every 5th frame 10 times), a batch of 5
    /// keyframes, tracking on fixed samples from two starts (the given pose and the
    /// constant-velocity one) with learning rates from 10x down to 1x the pose rates,
    /// colour dropped within 4 px of depth edges (see [`ColorMask::for_registration`]
    /// for colour stored registered), no exposure model, and a 32^3
    /// smoothness block instead of Co-SLAM's 64^3 (a 64^3 block is 4.6x the points of
    /// the rays of one keyframe on the CPU).
    fn default() -> Self {
        OptimizeConfig {
            field: FieldConfig::default(),
            sampling: SamplingConfig::default(),
            losses: LossConfig::default(),
            color_mask: ColorMask {
                edge_px: ColorMask::UNREGISTERED_EDGE_PX,
            },
            exposure: false,
            rays_per_keyframe: 1024,
            tracking_iters: 100,
            tracking_fixed_samples: true,
            tracking_resample_rays: false,
            tracking_lr_start_factor: 10.0,
            tracking_lr_end_factor: 1.0,
            tracking_constant_velocity: true,
            tracking_min_depth_agreement: 0.5,
            mapping_iters: 30,
            first_mapping_iters: 200,
            mapping_pose_every: 5,
            batch_size: 5,
            edge_px: 20,
            bounds_margin_m: 0.2,
            lr_field: 0.01,
            lr_rotation: 1e-3,
            lr_translation: 1e-3,
            lr_exposure: 1e-2,
            smooth_points: 32,
            smooth_spacing_m: 0.1,
            seed: 0,
        }
    }
}

impl OptimizeConfig {
    /// The settings before the real-data changes (issue 21's starting point): colour
    /// everywhere, no exposure, fresh sample depths every tracking iteration at a
    /// constant learning rate from the given start only and kept whatever its loss, poses
    /// stepped every mapping iteration. Kept for
    /// comparisons and ablations.
    pub fn co_slam_baseline() -> Self {
        OptimizeConfig {
            color_mask: ColorMask { edge_px: 0 },
            exposure: false,
            tracking_fixed_samples: false,
            tracking_resample_rays: false,
            tracking_lr_start_factor: 1.0,
            tracking_lr_end_factor: 1.0,
            tracking_constant_velocity: false,
            tracking_min_depth_agreement: 0.0,
            mapping_pose_every: 1,
            ..OptimizeConfig::default()
        }
    }

    fn validate(&self) -> Result<(), OptimizeError> {
        let bad = |m: String| Err(OptimizeError::Config(m));
        if self.batch_size < 2 {
            return bad(format!(
                "batch_size {} (at least 2: the anchor and one keyframe)",
                self.batch_size
            ));
        }
        if self.rays_per_keyframe == 0 || self.sampling.per_ray() == 0 {
            return bad("no rays or no samples per ray".into());
        }
        if self.mapping_pose_every == 0 {
            return bad("mapping_pose_every must be at least 1".into());
        }
        for (name, v) in [
            ("tracking_lr_start_factor", self.tracking_lr_start_factor),
            ("tracking_lr_end_factor", self.tracking_lr_end_factor),
            ("sampling.far_m", self.sampling.far_m),
            ("field.voxel_m", self.field.voxel_m),
            ("lr_field", self.lr_field),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(format!("{name} {v} (must be positive)"));
            }
        }
        if !(self.sampling.near_m >= 0.0 && self.sampling.near_m < self.sampling.far_m) {
            return bad(format!(
                "sampling.near_m {} (must be at least 0 and below far_m {})",
                self.sampling.near_m, self.sampling.far_m
            ));
        }
        let l = &self.losses;
        for (name, v) in [
            ("losses.rgb", l.rgb),
            ("losses.depth", l.depth),
            ("losses.sdf", l.sdf),
            ("losses.free_space", l.free_space),
            ("losses.smoothness", l.smoothness),
            ("lr_rotation", self.lr_rotation),
            ("lr_translation", self.lr_translation),
            ("lr_exposure", self.lr_exposure),
            ("bounds_margin_m", self.bounds_margin_m),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(format!("{name} {v} (must be 0 or more)"));
            }
        }
        if !(0.0..=1.0).contains(&self.tracking_min_depth_agreement) {
            return bad(format!(
                "tracking_min_depth_agreement {} (a fraction of the rays, 0 to 1)",
                self.tracking_min_depth_agreement
            ));
        }
        if !(1..=30).contains(&self.field.log2_table) {
            return bad(format!(
                "field.log2_table {} (1 to 30)",
                self.field.log2_table
            ));
        }
        Ok(())
    }
}

/// What happened to one keyframe.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KeyframeDiagnostics {
    /// Keyframe index.
    pub index: usize,
    /// Pose before tracking (chained from the initial relative pose).
    pub untracked: Pose,
    /// The start tracking kept: `given` (the untracked pose), `constant velocity`, or
    /// the label of a recovery start ([`FrameToModel::add_keyframe_with_recovery`]).
    pub tracking_start: String,
    /// Best tracking loss from each start tried, in the order given, constant velocity,
    /// recovery.
    pub tracking_start_losses: Vec<f64>,
    /// Pose after tracking.
    pub tracked: Pose,
    /// Final (mapped) pose.
    pub mapped: Pose,
    /// Affine brightness `(log-gain, bias)` after mapping (`(0, 0)` without exposure).
    pub exposure: Affine,
    /// Tracking loss at the untracked pose.
    pub tracking_loss_first: f64,
    /// Best tracking loss (the kept pose's).
    pub tracking_loss_best: f64,
    /// Iteration of the best tracking loss.
    pub tracking_best_iter: usize,
    /// Standard deviation of the tracking loss at the kept pose over
    /// [`SPREAD_DRAWS`] fresh draws of the sample depths (same rays): how far apart two
    /// iterations' losses lie by sampling alone, to set against the loss the tracking
    /// removed.
    pub tracking_loss_sampling_std: f64,
    /// Fraction of its rays with measured depth whose rendered depth at the tracked pose
    /// agrees with it (within [`DEPTH_AGREEMENT_M`]).
    pub tracking_depth_agreement: f64,
    /// Loss of the last mapping iteration after this keyframe joined.
    pub mapping_loss_last: f64,
    /// Wall time of tracking (every start), seconds.
    pub tracking_s: f64,
    /// Wall time of the mapping round after this keyframe joined, seconds.
    pub mapping_s: f64,
    /// Fraction of its sampled pixels with valid depth.
    pub depth_fraction: f64,
    /// Fraction of its sampled pixels whose colour the losses use.
    pub color_fraction: f64,
    /// Why it was not tracked and mapped, if it was not (its pose stayed untracked).
    pub skipped: Option<String>,
    /// What else a user should know (a round stopped by a non-finite loss, colour not
    /// used).
    pub notes: Vec<String>,
    /// Whether its tracking or mapping met a non-finite loss (and kept the last good
    /// state; the note says where).
    pub non_finite: bool,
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
    /// The anchor keyframe cannot be mapped.
    #[error("the anchor keyframe ({id}) cannot be mapped: {why}")]
    Anchor {
        /// Frame id.
        id: String,
        /// Why.
        why: String,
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
    /// Keyframe `index` of `total` was tracked and mapped (or skipped).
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

/// A fresh Adam (default betas) for one pose or exposure parameter.
fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

fn rng_for(seed: u64, keyframe: usize, stage: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((keyframe as u64) << 8) | stage);
    rng
}

/// The rays of one evaluation: per keyframe slot a ray set, and the sample depths of all
/// rays (row-major `[rays, samples]`).
#[derive(Clone)]
struct Batch {
    rays: Vec<RaySet>,
    z: Vec<f32>,
}

impl Batch {
    fn new(rays: Vec<RaySet>, sampling: &SamplingConfig, rng: &mut impl Rng) -> Self {
        let depth: Vec<f32> = rays.iter().flat_map(|r| r.depth_m.clone()).collect();
        let z = sampling.sample_depths(&depth, rng);
        Batch { rays, z }
    }
}

/// One rendering of a set of rays from several keyframes: the loss terms' weighted sum.
struct Objective<'a> {
    config: &'a OptimizeConfig,
    device: &'a Device,
}

impl Objective<'_> {
    /// Loss of `batch` under per-slot poses (`rotation [k, 3, 3]`, `translation [k, 3]`)
    /// and, when given, per-slot affine brightness (`[k, 2]`).
    fn ray_loss(
        &self,
        field: &Field,
        batch: &Batch,
        rotation: Tensor<3>,
        translation: Tensor<2>,
        exposure: Option<Tensor<2>>,
    ) -> Tensor<1> {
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
                exposure::apply(rendered.color, values, &counts)
            }
            None => rendered.color,
        };
        let gt = Tensor::<2>::from_data(TensorData::new(color, [n, 3]), self.device);
        ray_losses(
            predicted,
            gt,
            &color_weight,
            rendered.depth,
            &depth,
            rendered.sdf,
            &batch.z,
            &self.config.losses,
            self.device,
        )
        .total
    }

    /// The rays of `batch` rendered under per-slot poses (`rotation [k, 3, 3]`,
    /// `translation [k, 3]`).
    fn render(
        &self,
        field: &Field,
        batch: &Batch,
        rotation: Tensor<3>,
        translation: Tensor<2>,
    ) -> crate::model::Rendered {
        let mut origins = Vec::with_capacity(batch.rays.len());
        let mut directions = Vec::with_capacity(batch.rays.len());
        for (slot, set) in batch.rays.iter().enumerate() {
            let n = set.len();
            let r = rotation.clone().narrow(0, slot, 1).reshape([3, 3]);
            let t = translation.clone().narrow(0, slot, 1);
            let dir =
                Tensor::<2>::from_data(TensorData::new(set.direction.clone(), [n, 3]), self.device);
            directions.push(dir.matmul(r.transpose()));
            origins.push(t.expand([n, 3]));
        }
        field.render(
            Tensor::cat(origins, 0),
            Tensor::cat(directions, 0),
            &batch.z,
            self.config.field.truncation_m,
        )
    }

    /// Fraction of the rays of `batch` (one keyframe's) with measured depth whose
    /// rendered depth at `pose` lies within [`DEPTH_AGREEMENT_M`] of it.
    fn depth_agreement(&self, field: &Field, batch: &Batch, pose: &Pose) -> f64 {
        let (r, t) = pose_tensors(std::slice::from_ref(pose), self.device);
        let rendered = self.render(field, batch, r, t);
        let predicted: Vec<f32> = rendered.depth.to_data().try_to_vec().expect("float");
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

/// A constant `[k, 2]` tensor of host exposures.
fn exposure_tensor(values: &[Affine], device: &Device) -> Tensor<2> {
    let v: Vec<f32> = values
        .iter()
        .flat_map(|[a, b]| [*a as f32, *b as f32])
        .collect();
    Tensor::from_data(TensorData::new(v, [values.len(), 2]), device)
}

/// Sums of gradients over several iterations, per parameter, until a step takes them.
#[derive(Default)]
struct Accumulated {
    sums: Vec<(ParamId, Tensor<2>)>,
}

impl Accumulated {
    fn add(&mut self, id: ParamId, grads: &GradientsParams) {
        let Some(g) = grads.get::<2>(id) else {
            return;
        };
        match self.sums.iter_mut().find(|(i, _)| *i == id) {
            Some((_, sum)) => *sum = sum.clone() + g,
            None => self.sums.push((id, g)),
        }
    }

    fn take(&mut self, id: ParamId) -> GradientsParams {
        let mut out = GradientsParams::new();
        if let Some(pos) = self.sums.iter().position(|(i, _)| *i == id) {
            let (_, g) = self.sums.swap_remove(pos);
            out.register(id, g);
        }
        out
    }
}

/// Tracking's result.
struct Tracked {
    pose: Pose,
    exposure: Affine,
    first: f64,
    best: f64,
    best_iter: usize,
    note: Option<String>,
}

/// Tracking: the pose (and exposure) of the rays of `batch` (one keyframe's) against
/// the frozen field, starting at `base` and `exposure_start`.
fn track(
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
    let (mut opt_r, mut opt_t, mut opt_e) = (adam(), adam(), adam());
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
        let e = config.exposure.then(|| exposure.values.val());
        let loss = objective.ray_loss(frozen, &batch, r, t, e);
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
        let mut grads = loss.backward();
        let (rid, tid) = deltas.ids();
        let gr = GradientsParams::from_params(&mut grads, &deltas, &[rid]);
        let gt = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
        deltas = opt_r.step(config.lr_rotation * decay, deltas, gr);
        deltas = opt_t.step(config.lr_translation * decay, deltas, gt);
        if config.exposure {
            let ge = GradientsParams::from_module(&mut grads, &exposure);
            exposure = opt_e.step(config.lr_exposure * decay, exposure, ge);
        }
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
        let (r, t) = deltas.compose(bases);
        let e = config.exposure.then(|| exposure.values.val());
        scalar(&objective.ray_loss(frozen, eval, r, t, e))
    };
    let mut deltas = PoseDeltas::identity(1, device);
    let mut exposure = Exposure::new(&[exposure_start], device);
    let (mut opt_r, mut opt_t, mut opt_e) = (adam(), adam(), adam());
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
        let e = config.exposure.then(|| exposure.values.val());
        let loss = objective.ray_loss(frozen, &batch, r, t, e);
        let value = scalar(&loss);
        if !value.is_finite() {
            note = Some(format!(
                "tracking stopped at iteration {it}: loss {value}; the last pose with a finite loss is kept"
            ));
            break;
        }
        let good = (deltas.clone(), exposure.clone());
        let decay = tracking_decay(config, it, iters);
        let mut grads = loss.backward();
        let (rid, tid) = deltas.ids();
        let gr = GradientsParams::from_params(&mut grads, &deltas, &[rid]);
        let gt = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
        deltas = opt_r.step(config.lr_rotation * decay, deltas, gr);
        deltas = opt_t.step(config.lr_translation * decay, deltas, gt);
        if config.exposure {
            let ge = GradientsParams::from_module(&mut grads, &exposure);
            exposure = opt_e.step(config.lr_exposure * decay, exposure, ge);
        }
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
fn sampling_spread(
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
            scalar(&objective.ray_loss(
                frozen,
                &draw,
                r.clone(),
                t.clone(),
                config.exposure.then(|| e.clone()),
            ))
        })
        .collect();
    let mean = losses.iter().sum::<f64>() / losses.len() as f64;
    (losses.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (losses.len() - 1) as f64).sqrt()
}

/// Mapping's result.
struct Mapped {
    last: f64,
    note: Option<String>,
}

/// Frame-to-model optimisation, one keyframe at a time: the field, its optimisers, the
/// keyframes seen so far with their poses and exposures, and the current batch.
///
/// [`FrameToModel::new`] maps the anchor; [`FrameToModel::add_keyframe`] tracks and
/// maps each next keyframe and says when a batch is complete (the hook where the
/// frame-to-model trainer trains the registration model on the batch's mapped poses).
pub struct FrameToModel {
    config: OptimizeConfig,
    device: Device,
    field: Field,
    optimisers: FieldOptimisers,
    pixels: Vec<Option<KeyframePixels>>,
    poses: Vec<Pose>,
    exposures: Vec<Affine>,
    batch: Vec<usize>,
    keyframes: Vec<KeyframeDiagnostics>,
    first_mapping_loss: f64,
}

/// What [`FrameToModel::track_only`] found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrackOutcome {
    /// The kept (best-loss) pose.
    pub pose: Pose,
    /// Loss at the start.
    pub loss_first: f64,
    /// The kept pose's loss.
    pub loss_best: f64,
    /// Its iteration.
    pub best_iter: usize,
    /// Fraction of the rays with depth whose rendered depth agrees at the kept pose.
    pub depth_agreement: f64,
}

/// What [`FrameToModel::add_keyframe`] did.
pub struct Added<'a> {
    /// The new keyframe's record.
    pub diagnostics: &'a KeyframeDiagnostics,
    /// When the new keyframe completed a batch: its keyframe indices (the first is the
    /// batch's anchor); their current poses are [`FrameToModel::poses`]. The next batch
    /// starts from the last of them.
    pub completed_batch: Option<Vec<usize>>,
}

impl FrameToModel {
    /// A fresh field over `bounds` with `anchor` (keyframe 0, at `anchor_pose`) mapped
    /// alone. `device` is a plain device; autodiff is added here.
    pub fn new(
        anchor: &RgbdFrame,
        anchor_pose: Pose,
        bounds: Bounds,
        config: &OptimizeConfig,
        device: &Device,
    ) -> Result<Self, OptimizeError> {
        config.validate()?;
        let device = device.clone().autodiff();
        let pixels = KeyframePixels::with_color_mask(anchor, config.edge_px, &config.color_mask);
        if pixels.candidate_count() == 0 {
            return Err(OptimizeError::TooSmall {
                index: 0,
                id: anchor.id.clone(),
                edge_px: config.edge_px,
            });
        }
        if pixels.depth_fraction() < MIN_DEPTH_FRACTION {
            return Err(OptimizeError::Anchor {
                id: anchor.id.clone(),
                why: format!(
                    "valid depth on {:.2} % of its pixels",
                    100.0 * pixels.depth_fraction()
                ),
            });
        }
        let mut session = FrameToModel {
            field: Field::new(bounds, &config.field, config.seed, &device),
            config: config.clone(),
            device,
            optimisers: FieldOptimisers::new(),
            pixels: vec![Some(pixels)],
            poses: vec![anchor_pose],
            exposures: vec![[0.0, 0.0]],
            batch: vec![0],
            keyframes: Vec::new(),
            first_mapping_loss: f64::NAN,
        };
        let mut rng = rng_for(config.seed, 0, 1);
        let mapped = session.map(config.first_mapping_iters, &mut rng);
        if let Some(note) = mapped.note {
            return Err(OptimizeError::Anchor {
                id: anchor.id.clone(),
                why: note,
            });
        }
        session.first_mapping_loss = mapped.last;
        Ok(session)
    }

    /// The loss of the anchor's last mapping iteration.
    pub fn first_mapping_loss(&self) -> f64 {
        self.first_mapping_loss
    }

    /// Current `world_from_camera` of every keyframe so far (mapping moves the poses of
    /// the current batch's members).
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// Current affine brightness of every keyframe so far.
    pub fn exposures(&self) -> &[Affine] {
        &self.exposures
    }

    /// The record of every keyframe after the anchor, with `mapped` the current pose.
    pub fn diagnostics(&self) -> Vec<KeyframeDiagnostics> {
        let mut out = self.keyframes.clone();
        for d in &mut out {
            d.mapped = self.poses[d.index];
            d.exposure = self.exposures[d.index];
        }
        out
    }

    /// The keyframes of the current (incomplete) batch; the first is its anchor.
    pub fn current_batch(&self) -> &[usize] {
        &self.batch
    }

    /// The field's bounds.
    pub fn bounds(&self) -> Bounds {
        self.field.bounds
    }

    /// Number of keyframes so far, the anchor included.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Always false: the anchor is there from the start.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Tracks `frame` from `start` against the current field with `config`'s tracking
    /// settings (its field and loss settings are the session's), and changes nothing:
    /// what tracking alone would make of a start (for tests of the tracker's basin, and
    /// to check a registration against the model).
    pub fn track_only(
        &self,
        frame: &RgbdFrame,
        start: Pose,
        config: &OptimizeConfig,
        seed: u64,
    ) -> TrackOutcome {
        let pixels =
            KeyframePixels::with_color_mask(frame, self.config.edge_px, &self.config.color_mask);
        let config = OptimizeConfig {
            field: self.config.field,
            sampling: self.config.sampling,
            losses: self.config.losses,
            color_mask: self.config.color_mask,
            exposure: self.config.exposure,
            ..config.clone()
        };
        let objective = Objective {
            config: &config,
            device: &self.device,
        };
        let mut rng = rng_for(seed, self.poses.len(), 6);
        let frozen = self.field.clone().no_grad();
        let batch = Batch::new(
            vec![pixels.sample(config.rays_per_keyframe, &mut rng)],
            &config.sampling,
            &mut rng,
        );
        let exposure = *self.exposures.last().expect("the anchor");
        let tracked = track(
            &frozen,
            &pixels,
            batch.clone(),
            &start,
            exposure,
            &objective,
            &mut rng,
        );
        TrackOutcome {
            pose: tracked.pose,
            loss_first: tracked.first,
            loss_best: tracked.best,
            best_iter: tracked.best_iter,
            depth_agreement: objective.depth_agreement(&frozen, &batch, &tracked.pose),
        }
    }

    /// Tracks `frame` from `untracked` against the current field, adds it to the batch
    /// and maps the batch.
    pub fn add_keyframe(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, true, None)
    }

    /// As [`FrameToModel::add_keyframe`], with a second chance: when tracking from the
    /// untracked and constant-velocity starts fails the depth-agreement gate (it did
    /// not converge), `recovery` is asked for another relative pose `prev_from_this`
    /// (from the previous keyframe to this one, e.g. a global registration that needs
    /// no start) with its label; tracking runs again from the previous keyframe's pose
    /// composed with it, on the same rays, and the keyframe is kept and mapped when that
    /// passes the gate. `recovery` is called only for keyframes that fail, so it may be
    /// expensive. The previous keyframe's pose is whatever it kept: its mapped pose, or
    /// its untracked one if it was skipped itself (then a recovery from it can fail the
    /// gate too, and the keyframe is skipped, as without one).
    pub fn add_keyframe_with_recovery(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        recovery: &mut dyn FnMut() -> Option<(String, Pose)>,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, true, Some(recovery))
    }

    /// Adds `frame` at `untracked` without tracking it (its tracked pose is the untracked
    /// one) and maps the batch, poses included: the trainer's ablation without pose
    /// optimisation before mapping.
    pub fn add_keyframe_untracked(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, false, None)
    }

    fn add(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        tracking: bool,
        recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>>,
    ) -> Result<Added<'_>, OptimizeError> {
        let config = self.config.clone();
        let i = self.poses.len();
        let pixels = KeyframePixels::with_color_mask(frame, config.edge_px, &config.color_mask);
        if pixels.candidate_count() == 0 {
            return Err(OptimizeError::TooSmall {
                index: i,
                id: frame.id.clone(),
                edge_px: config.edge_px,
            });
        }
        let mut record = KeyframeDiagnostics {
            index: i,
            untracked,
            tracking_start: "given".into(),
            tracking_start_losses: Vec::new(),
            tracked: untracked,
            mapped: untracked,
            exposure: *self.exposures.last().expect("the anchor"),
            tracking_loss_first: f64::NAN,
            tracking_loss_best: f64::NAN,
            tracking_best_iter: 0,
            tracking_loss_sampling_std: f64::NAN,
            tracking_depth_agreement: f64::NAN,
            mapping_loss_last: f64::NAN,
            tracking_s: 0.0,
            mapping_s: 0.0,
            depth_fraction: pixels.depth_fraction(),
            color_fraction: pixels.color_fraction(),
            skipped: None,
            notes: pixels.color_note().map(String::from).into_iter().collect(),
            non_finite: false,
        };
        if record.depth_fraction < MIN_DEPTH_FRACTION {
            record.skipped = Some(format!(
                "valid depth on {:.2} % of its pixels (fewer than {:.0} %)",
                100.0 * record.depth_fraction,
                100.0 * MIN_DEPTH_FRACTION
            ));
            return Ok(self.skip(record));
        }
        if !tracking {
            record.tracking_start = "not tracked".into();
            return Ok(self.join_and_map(record, pixels, untracked, None));
        }
        let start = Instant::now();
        let objective = Objective {
            config: &config,
            device: &self.device,
        };
        let mut rng = rng_for(config.seed, i, 2);
        let frozen = self.field.clone().no_grad();
        let batch = Batch::new(
            vec![pixels.sample(config.rays_per_keyframe, &mut rng)],
            &config.sampling,
            &mut rng,
        );
        let mut starts = vec![("given", untracked)];
        if config.tracking_constant_velocity && i >= 2 {
            let (a, b) = (self.poses[i - 2], self.poses[i - 1]);
            starts.push(("constant velocity", Pose(b.0 * (a.inverse().0 * b.0))));
        }
        let mut best: Option<(&str, Tracked)> = None;
        for (name, pose) in &starts {
            // Every start sees the same rays and samples (and, with fresh samples, the
            // same sequence of them), so their losses compare.
            let mut start_rng = rng.clone();
            let tracked = track(
                &frozen,
                &pixels,
                batch.clone(),
                pose,
                record.exposure,
                &objective,
                &mut start_rng,
            );
            record.tracking_start_losses.push(tracked.best);
            if best.as_ref().is_none_or(|(_, b)| tracked.best < b.best) {
                best = Some((name, tracked));
            }
        }
        let (name, tracked) = best.expect("one start at least");
        record.tracking_start = name.to_string();
        record.tracking_s = start.elapsed().as_secs_f64();
        record.tracking_loss_sampling_std = sampling_spread(
            &frozen,
            &batch,
            &tracked,
            &objective,
            &mut rng_for(config.seed, i, 5),
        );
        record.tracking_depth_agreement = objective.depth_agreement(&frozen, &batch, &tracked.pose);
        record.tracked = tracked.pose;
        record.tracking_loss_first = tracked.first;
        record.tracking_loss_best = tracked.best;
        record.tracking_best_iter = tracked.best_iter;
        record.non_finite |= tracked.note.is_some();
        record.notes.extend(tracked.note.clone());
        let mut tracked = tracked;
        if record.tracking_depth_agreement < config.tracking_min_depth_agreement {
            let first_try = record.tracking_depth_agreement;
            let mut recovered = None;
            let asked = Instant::now();
            let alternative = recovery.and_then(|r| r());
            // The registration's own time is not tracking time.
            let registration_s = asked.elapsed().as_secs_f64();
            if let Some((label, prev_from_this)) = alternative {
                let pose = Pose(self.poses[i - 1].0 * prev_from_this.0);
                let again = track(
                    &frozen,
                    &pixels,
                    batch.clone(),
                    &pose,
                    record.exposure,
                    &objective,
                    &mut rng.clone(),
                );
                record.tracking_start_losses.push(again.best);
                let agreement = objective.depth_agreement(&frozen, &batch, &again.pose);
                record.tracking_s = start.elapsed().as_secs_f64() - registration_s;
                record.notes.push(format!(
                    "{label}: registration {registration_s:.1} s, depth agreement {agreement:.2}"
                ));
                recovered = Some((label, again, agreement));
            }
            match recovered {
                Some((label, again, agreement))
                    if agreement >= config.tracking_min_depth_agreement =>
                {
                    record.notes.push(format!(
                        "recovered: tracking from the {} start did not converge (depth agreement {:.2}); tracked from {label} instead (agreement {:.2})",
                        record.tracking_start, first_try, agreement
                    ));
                    record.tracking_start = label;
                    record.tracking_depth_agreement = agreement;
                    record.tracked = again.pose;
                    record.tracking_loss_first = again.first;
                    record.tracking_loss_best = again.best;
                    record.tracking_best_iter = again.best_iter;
                    record.non_finite |= again.note.is_some();
                    record.notes.extend(again.note.clone());
                    record.tracking_loss_sampling_std = sampling_spread(
                        &frozen,
                        &batch,
                        &again,
                        &objective,
                        &mut rng_for(config.seed, i, 5),
                    );
                    tracked = again;
                }
                other => {
                    let also = match other {
                        Some((label, _, agreement)) => {
                            format!(", {:.0} % from {label}", 100.0 * agreement)
                        }
                        None => String::new(),
                    };
                    record.skipped = Some(format!(
                        "tracking did not converge: rendered depth agrees with the measured depth on {:.0} % of the rays{also} (fewer than {:.0} %); the untracked pose is kept and the keyframe is not mapped",
                        100.0 * first_try,
                        100.0 * config.tracking_min_depth_agreement
                    ));
                    return Ok(self.skip(record));
                }
            }
        }
        let exposure = config.exposure.then_some(tracked.exposure);
        Ok(self.join_and_map(record, pixels, tracked.pose, exposure))
    }

    /// Adds a keyframe at `pose` to the batch, maps the batch and says whether it is
    /// complete.
    fn join_and_map(
        &mut self,
        mut record: KeyframeDiagnostics,
        pixels: KeyframePixels,
        pose: Pose,
        exposure: Option<Affine>,
    ) -> Added<'_> {
        let config = self.config.clone();
        let i = record.index;
        let exposure = exposure.unwrap_or(if config.exposure {
            record.exposure
        } else {
            [0.0, 0.0]
        });
        self.pixels.push(Some(pixels));
        self.poses.push(pose);
        self.exposures.push(exposure);
        self.batch.push(i);
        let start = Instant::now();
        let mut rng = rng_for(config.seed, i, 3);
        let mapped = self.map(config.mapping_iters, &mut rng);
        record.mapping_s = start.elapsed().as_secs_f64();
        record.mapping_loss_last = mapped.last;
        record.non_finite |= mapped.note.is_some();
        record.notes.extend(mapped.note);
        record.mapped = self.poses[i];
        record.exposure = self.exposures[i];
        self.keyframes.push(record);
        let completed_batch = (self.batch.len() >= config.batch_size).then(|| {
            let full = std::mem::take(&mut self.batch);
            self.batch = vec![i];
            full
        });
        Added {
            diagnostics: self.keyframes.last().expect("just pushed"),
            completed_batch,
        }
    }

    /// Records a keyframe that is not mapped: it keeps its untracked pose.
    fn skip(&mut self, record: KeyframeDiagnostics) -> Added<'_> {
        self.pixels.push(None);
        self.poses.push(record.untracked);
        self.exposures
            .push(*self.exposures.last().expect("the anchor"));
        self.keyframes.push(record);
        Added {
            diagnostics: self.keyframes.last().expect("just pushed"),
            completed_batch: None,
        }
    }

    /// Mapping: the field and the poses (and exposures) of `batch[1..]` together.
    fn map(&mut self, iters: usize, rng: &mut ChaCha8Rng) -> Mapped {
        let config = self.config.clone();
        let device = self.device.clone();
        let objective = Objective {
            config: &config,
            device: &device,
        };
        let batch = self.batch.clone();
        let anchor = [self.poses[batch[0]]];
        let bases: Vec<Pose> = batch[1..].iter().map(|&i| self.poses[i]).collect();
        let mut deltas = PoseDeltas::identity(bases.len(), &device);
        let starts: Vec<Affine> = batch[1..].iter().map(|&i| self.exposures[i]).collect();
        let mut exposure = Exposure::new(&starts, &device);
        let anchor_exposure = exposure_tensor(&[self.exposures[batch[0]]], &device);
        let (mut opt_r, mut opt_t, mut opt_e) = (adam(), adam(), adam());
        let mut pending = Accumulated::default();
        let mut out = Mapped {
            last: f64::NAN,
            note: None,
        };
        let mut field = self.field.clone();
        // The state whose loss was last finite, to return to if a step breaks it.
        let mut good = (field.clone(), deltas.clone(), exposure.clone());
        for it in 0..iters {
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
            let (ra, ta) = pose_tensors(&anchor, &device);
            let (r, t, e) = if bases.is_empty() {
                (ra, ta, anchor_exposure.clone())
            } else {
                let (rb, tb) = deltas.compose(&bases);
                (
                    Tensor::cat(vec![ra, rb], 0),
                    Tensor::cat(vec![ta, tb], 0),
                    Tensor::cat(vec![anchor_exposure.clone(), exposure.values.val()], 0),
                )
            };
            let mut loss =
                objective.ray_loss(&field, &ray_batch, r, t, config.exposure.then_some(e));
            if config.losses.smoothness > 0.0 {
                loss = loss
                    + objective
                        .smoothness(&field, rng)
                        .mul_scalar(config.losses.smoothness);
            }
            let value = scalar(&loss);
            if !value.is_finite() {
                out.note = Some(format!(
                    "mapping stopped at iteration {it} of {iters}: loss {value}; the field and poses of the last finite loss are kept"
                ));
                (field, deltas, exposure) = good.clone();
                // Adam's moments saw the broken step: start them afresh.
                self.optimisers = FieldOptimisers::new();
                break;
            }
            good = (field.clone(), deltas.clone(), exposure.clone());
            out.last = value;
            let mut grads = loss.backward();
            let g_grid = GradientsParams::from_module(&mut grads, &field.grid);
            let g_dec = GradientsParams::from_module(&mut grads, &field.decoders);
            if !bases.is_empty() {
                let (rid, tid) = deltas.ids();
                let gr = GradientsParams::from_params(&mut grads, &deltas, &[rid]);
                let gt = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
                pending.add(rid, &gr);
                pending.add(tid, &gt);
                if config.exposure {
                    let ge = GradientsParams::from_module(&mut grads, &exposure);
                    pending.add(exposure.values.id, &ge);
                }
            }
            field.grid = self
                .optimisers
                .grid
                .step(config.lr_field, field.grid, g_grid);
            field.decoders = self
                .optimisers
                .decoders
                .step(config.lr_field, field.decoders, g_dec);
            if !bases.is_empty() && ((it + 1) % config.mapping_pose_every == 0 || it + 1 == iters) {
                let (rid, tid) = deltas.ids();
                let eid = exposure.values.id;
                deltas = opt_r.step(config.lr_rotation, deltas, pending.take(rid));
                deltas = opt_t.step(config.lr_translation, deltas, pending.take(tid));
                if config.exposure {
                    exposure = opt_e.step(config.lr_exposure, exposure, pending.take(eid));
                }
            }
        }
        // The last step's result has no loss yet: check it is finite before keeping it.
        // In the graph's own single precision: a quaternion can overflow there and still
        // normalise to a finite rotation in double precision on the host.
        let finite = |f: &Field, d: &PoseDeltas, e: &Exposure| {
            let mut sum = f.grid.table.val().sum() + f.decoders.weight_sum();
            if !bases.is_empty() {
                let (r, t) = d.compose(&bases);
                sum = sum + r.sum() + t.sum() + e.values.val().sum();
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
        self.field = field;
        for (slot, pose) in deltas.apply(&bases).into_iter().enumerate() {
            self.poses[batch[slot + 1]] = pose;
        }
        if config.exposure {
            for (slot, value) in exposure.host().into_iter().enumerate() {
                self.exposures[batch[slot + 1]] = value;
            }
        }
        out
    }
}

/// Refines the `world_from_camera` poses of `keyframes` (in order; the first is the
/// anchor and keeps its pose) by frame-to-model optimisation. Only the initial poses'
/// relative motion between consecutive keyframes is used, as registration would give it.
pub fn optimize_poses(
    keyframes: &[RgbdFrame],
    initial_world_from_camera: &[Pose],
    config: &OptimizeConfig,
    device: &Device,
    progress: impl FnMut(&Progress),
) -> Result<PoseRefinement, OptimizeError> {
    optimize_poses_with_recovery(
        keyframes,
        initial_world_from_camera,
        config,
        device,
        |_| None,
        progress,
    )
}

/// [`optimize_poses`], where a keyframe whose tracking does not converge gets a second
/// start from `recovery(i)`: a relative pose from keyframe `i - 1` to `i` and its label
/// (see [`FrameToModel::add_keyframe_with_recovery`]); it is asked only for those
/// keyframes.
pub fn optimize_poses_with_recovery(
    keyframes: &[RgbdFrame],
    initial_world_from_camera: &[Pose],
    config: &OptimizeConfig,
    device: &Device,
    mut recovery: impl FnMut(usize) -> Option<(String, Pose)>,
    mut progress: impl FnMut(&Progress),
) -> Result<PoseRefinement, OptimizeError> {
    if keyframes.len() != initial_world_from_camera.len() {
        return Err(OptimizeError::Mismatch {
            frames: keyframes.len(),
            poses: initial_world_from_camera.len(),
        });
    }
    config.validate()?;
    let bounds = Bounds::from_depth(
        keyframes,
        initial_world_from_camera,
        8,
        config.bounds_margin_m,
    )
    .ok_or(OptimizeError::NoDepth)?;
    if let Some(i) = keyframes
        .iter()
        .position(|f| KeyframePixels::new(f, config.edge_px).candidate_count() == 0)
    {
        return Err(OptimizeError::TooSmall {
            index: i,
            id: keyframes[i].id.clone(),
            edge_px: config.edge_px,
        });
    }
    let Some(anchor) = keyframes.first() else {
        return Ok(PoseRefinement {
            world_from_camera: Vec::new(),
            keyframes: Vec::new(),
            bounds,
        });
    };
    let mut session =
        FrameToModel::new(anchor, initial_world_from_camera[0], bounds, config, device)?;
    progress(&Progress::FirstMapping {
        loss: session.first_mapping_loss(),
    });
    for i in 1..keyframes.len() {
        let prev_from_this =
            initial_world_from_camera[i - 1].inverse().0 * initial_world_from_camera[i].0;
        let untracked = Pose(session.poses()[i - 1].0 * prev_from_this);
        let added =
            session.add_keyframe_with_recovery(&keyframes[i], untracked, &mut || recovery(i))?;
        progress(&Progress::Keyframe {
            index: i,
            total: keyframes.len(),
            diagnostics: Box::new(added.diagnostics.clone()),
        });
    }
    Ok(PoseRefinement {
        world_from_camera: session.poses().to_vec(),
        keyframes: session.diagnostics(),
        bounds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::HashGridSpec;
    use burn::module::Param;
    use rgbd::synthetic::room_frame;

    #[test]
    fn a_configuration_that_cannot_be_right_is_refused_naming_its_field() {
        assert!(OptimizeConfig::default().validate().is_ok());
        type Break = fn(&mut OptimizeConfig);
        let cases: [(&str, Break); 6] = [
            ("sampling.far_m -1", |c| c.sampling.far_m = -1.0),
            ("sampling.far_m NaN", |c| c.sampling.far_m = f64::NAN),
            ("losses.rgb -1", |c| c.losses.rgb = -1.0),
            ("tracking_min_depth_agreement 1.5", |c| {
                c.tracking_min_depth_agreement = 1.5
            }),
            ("field.log2_table 0", |c| c.field.log2_table = 0),
            ("batch_size 1", |c| c.batch_size = 1),
        ];
        for (named, break_it) in cases {
            let mut c = OptimizeConfig::default();
            break_it(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(named), "{named}: {e}");
        }
    }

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
        let batch = Batch::new(
            vec![pixels.sample(64, &mut rng)],
            &config.sampling,
            &mut rng,
        );
        let exposure = [0.1f32, -0.05];
        let loss_at =
            |q: [f32; 4], t: [f32; 3], e: [f32; 2]| -> (f64, Vec<f32>, Vec<f32>, Vec<f32>) {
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
                let ex = Exposure::new(&[[f64::from(e[0]), f64::from(e[1])]], &device);
                let (r, tr) = deltas.compose(std::slice::from_ref(&pose));
                let loss = objective.ray_loss(&field, &batch, r, tr, Some(ex.values.val()));
                let value = scalar(&loss);
                let grads = loss.backward();
                let gq = deltas.rotation.val().grad(&grads).unwrap();
                let gt = deltas.translation.val().grad(&grads).unwrap();
                let ge = ex.values.val().grad(&grads).unwrap();
                (
                    value,
                    gq.to_data().try_to_vec().unwrap(),
                    gt.to_data().try_to_vec().unwrap(),
                    ge.to_data().try_to_vec().unwrap(),
                )
            };
        let q0 = [1.0f32, 0.01, -0.02, 0.015];
        let t0 = [0.03f32, -0.02, 0.01];
        let (_, gq, gt, ge) = loss_at(q0, t0, exposure);
        let check = |name: &str, an: f64, fd: f64| {
            assert!(
                (fd - an).abs() < 0.1 * fd.abs().max(an.abs()).max(0.05),
                "{name}: analytic {an} vs numeric {fd}"
            );
        };
        let h = 2e-3f32;
        let mut checked = 0;
        for d in 0..3 {
            let (mut a, mut b) = (t0, t0);
            a[d] += h;
            b[d] -= h;
            let fd =
                (loss_at(q0, a, exposure).0 - loss_at(q0, b, exposure).0) / (2.0 * f64::from(h));
            check(&format!("translation {d}"), f64::from(gt[d]), fd);
            checked += 1;
        }
        // A quaternion step turns the camera by about 2 h rad: at 3 m that moves points
        // 6 mm per 1e-3, so a smaller step keeps the samples' masks unchanged.
        let h = 3e-4f32;
        for d in 1..4 {
            let (mut a, mut b) = (q0, q0);
            a[d] += h;
            b[d] -= h;
            let fd =
                (loss_at(a, t0, exposure).0 - loss_at(b, t0, exposure).0) / (2.0 * f64::from(h));
            check(&format!("quaternion {d}"), f64::from(gq[d]), fd);
            checked += 1;
        }
        // The exposure enters only the colour term, smoothly.
        let h = 1e-3f32;
        for d in 0..2 {
            let (mut a, mut b) = (exposure, exposure);
            a[d] += h;
            b[d] -= h;
            let fd = (loss_at(q0, t0, a).0 - loss_at(q0, t0, b).0) / (2.0 * f64::from(h));
            check(&format!("exposure {d}"), f64::from(ge[d]), fd);
            assert!(
                ge[d].abs() > 1e-3,
                "exposure gradient {d} is negligible: {}",
                ge[d]
            );
            checked += 1;
        }
        assert!(
            gq[1..].iter().chain(&gt).any(|g| g.abs() > 1e-2),
            "pose gradient negligible"
        );
        assert_eq!(checked, 8);
    }

    /// Gradients summed over iterations come back as one step's gradient, per parameter.
    #[test]
    fn accumulated_gradients_sum_per_parameter() {
        let device = Device::flex().autodiff();
        let deltas = PoseDeltas::identity(1, &device);
        let (rid, tid) = deltas.ids();
        let mut acc = Accumulated::default();
        for scale in [1.0f32, 2.0] {
            let (_, t) = deltas.compose(&[Pose::identity()]);
            let mut grads = t.sum().mul_scalar(scale).backward();
            let g = GradientsParams::from_params(&mut grads, &deltas, &[tid]);
            acc.add(tid, &g);
        }
        let g = acc.take(tid);
        let v: Vec<f32> = g.get::<2>(tid).unwrap().to_data().try_to_vec().unwrap();
        assert_eq!(v, vec![3.0, 3.0, 3.0]);
        assert!(acc.take(tid).is_empty() && acc.take(rid).is_empty());
    }
}
