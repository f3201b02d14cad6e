//! What [`super::optimize_poses`] and [`super::FrameToModel`] are told: the paper's
//! settings by default, checked before any work.

use crate::losses::LossConfig;
use crate::model::FieldConfig;
use crate::rays::ColorMask;
use crate::render::SamplingConfig;

use super::OptimizeError;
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

    pub(super) fn validate(&self) -> Result<(), OptimizeError> {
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
