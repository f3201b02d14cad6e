//! `registration`: the F2M-Reg registration model and its trainer, and the classic
//! baselines.
//!
//! Role (ARCHITECTURE.md §6): the two-branch (visual U-Net + KPConv) model with fused
//! 32-d features, matching and the randomised weighted-SVD pose estimator, circle and
//! correspondence losses, the synthetic warm-up and the unsupervised frame-to-model
//! trainer (which calls `field`), and the classic baselines ([`classic`]). Every method
//! reaches `bench` only through `rgbd::RegistrationMethod`.
//!
//! Conventions are `rgbd`'s: an estimate is `est_ref_from_src`; frames are UR&R's
//! 128x128 (`rgbd::preprocess`); descriptors are one per pixel, row-major, L2-normalised.
//! Modules: [`model`] (the network and its host-side geometry), [`train`] (the warm-up
//! objective and trainer, the unsupervised frame-to-model and frame-to-frame stages on
//! unposed sequences, checkpoint directories, pose quality for reports), [`pipeline`] (the
//! one registration pipeline, prepare / describe / match / estimate / refine, that every
//! method is a choice of stages of), [`learned`] (a checkpoint as a pipeline),
//! [`methods`] (the methods by name, as `bench` runs them), [`matching`] (mutual top-k
//! and randomised weighted SVD for any descriptors), [`ransac`] (the one RANSAC loop: the
//! classic methods' and the learned refinement), [`losses`] (reference circle and
//! correspondence losses with analytic gradients), [`classic`] (the classic stages and
//! the ICP, FPFH and SIFT pipelines), [`pose_refinement`]
//! (initial poses and errors for `f2m optimize-poses`), [`process`] (allocator and
//! device choice of the binaries).

#![deny(missing_docs)]

pub mod classic;
pub mod learned;
pub mod losses;
pub mod matching;
pub mod methods;
pub mod model;
pub mod pipeline;
pub mod pose_refinement;
pub mod process;
pub mod ransac;
pub mod train;
