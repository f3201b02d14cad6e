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
//!
//! Rooms: the configuration ([`config`]), the records and errors ([`records`]), the
//! losses of a set of rays and the optimisers' set-up (`objective`), the pose
//! optimisers of a round (`pose_steps`), tracking one
//! keyframe (`tracking`), the keyframe-by-keyframe session ([`session`]) with its
//! mapping round (`mapping`), and the one-shot entry ([`one_shot`]).

pub mod config;
mod mapping;
mod objective;
pub mod one_shot;
mod pose_steps;
pub mod records;
pub mod session;
mod tracking;

pub use config::{MIN_DEPTH_FRACTION, OptimizeConfig};
pub use one_shot::{optimize_poses, optimize_poses_with_recovery};
pub use records::{KeyframeDiagnostics, OptimizeError, PoseRefinement, Progress};
pub use session::{Added, FrameToModel, TrackOutcome};
pub use tracking::{DEPTH_AGREEMENT_M, SPREAD_DRAWS};

#[cfg(test)]
mod tests;
