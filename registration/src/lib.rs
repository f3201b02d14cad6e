//! `registration`: the F2M-Reg registration model and its trainer, and the classic
//! baselines.
//!
//! Role (ARCHITECTURE.md §6): the two-branch (visual U-Net + KPConv) model with fused
//! 32-d features, matching and the randomised weighted-SVD pose estimator, circle and
//! correspondence losses, the synthetic warm-up and the unsupervised frame-to-model
//! trainer (which calls `field`), and the classic baselines ([`classic`]). Every method
//! reaches `bench` only through `rgbd::RegistrationMethod`.
//!
//! Conventions are `rgbd`'s: an estimate is `est_ref_from_src`. Here now: the classic
//! baselines ([`classic`]) and the model-independent pose estimator from per-point
//! descriptors ([`matching`]: mutual top-k matches, randomised weighted SVD, RANSAC),
//! which `fpfh-svd` runs on FPFH; and the reference losses ([`losses`]: circle and
//! correspondence loss with analytic gradients), and [`pose_refinement`] (initial poses,
//! frame-to-frame baselines and pose errors for `f2m optimize-poses`, which runs
//! `field::optimize_poses`). The learned model arrives with its own issue.

#![deny(missing_docs)]

pub mod classic;
pub mod learned;
pub mod losses;
pub mod matching;
pub mod model;
pub mod pose_refinement;
pub mod process;
pub mod train;
