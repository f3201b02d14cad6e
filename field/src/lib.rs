//! `field`: a Co-SLAM-style neural implicit field and frame-to-model pose optimisation.
//!
//! Role (ARCHITECTURE.md §5): given a subsequence of RGB-D frames and initial
//! `world_from_camera` poses, refine the poses by tracking (field frozen) and mapping
//! (field and poses of the batch together) against a multi-resolution hash-grid SDF and
//! colour field. It depends on `rgbd` only and knows nothing about the registration
//! model.
//!
//! Conventions are `rgbd`'s; Co-SLAM's OpenGL camera frame is converted at this
//! crate's boundary. Tensors are libtorch's through tch 0.26.0 (LEARNING.md), f32, on
//! the device the caller passes ([`device`] resolves `--device auto|cpu|cuda[:N]`);
//! `build.rs` links libtorch (see `scripts/setup-torch`). What stays on the host: the
//! hash grid's vertex indices, trilinear weights and, for a frozen table, its values and
//! Jacobian; the one-blob encoding; masks and sample depths. The graph carries only what
//! gradients need. The field's parameters are plain tensors that require a gradient,
//! stepped by [`optim::Adam::step`] into new tensors (never in place), so a kept copy
//! stays valid.
//!
//! Modules, in dependency order: [`tensor`] (host values in and out), [`optim`] (Adam),
//! [`encoding`] (tiny-cuda-nn's hash grid, as a direct
//! reference and as a differentiable tensor module, and the one-blob encoding),
//! [`decoder`] (the bias-free SDF and colour MLPs), [`render`] (ray samples, SDF-to-weight
//! conversion, compositing), [`losses`], [`model`] (bounds and the field behind one
//! query), [`rays`] (keyframe pixels as camera rays, with the colour mask), [`pose`]
//! (learnable pose corrections), [`exposure`] (per-keyframe affine brightness) and
//! [`optimize`] (tracking and mapping keyframe by keyframe, [`FrameToModel`], and the
//! one-shot entry point [`optimize_poses`]); [`device`] and [`process`] serve the binaries
//! (`--device`, the allocators' settings).

#![deny(missing_docs)]

pub mod decoder;
pub mod device;
pub mod encoding;
pub mod exposure;
pub mod losses;
pub mod model;
pub mod optim;
pub mod optimize;
pub mod pose;
pub mod process;
pub mod rays;
pub mod render;
pub mod tensor;

pub use model::{Bounds, Field, FieldConfig};
pub use optimize::{
    FrameToModel, OptimizeConfig, OptimizeError, PoseRefinement, Progress, optimize_poses,
    optimize_poses_with_recovery,
};
