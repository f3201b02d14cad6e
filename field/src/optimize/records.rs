//! What pose refinement reports: a record per keyframe, the one-shot result, progress,
//! and why a run cannot go on.

use rgbd::Pose;

use crate::exposure::Affine;
use crate::model::Bounds;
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
