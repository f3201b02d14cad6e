//! `rgbd`: the shared data model of the F2M toolkit.
//!
//! Every crate of the toolkit speaks in these types: [`Intrinsics`], [`Pose`],
//! [`RgbdFrame`], [`Sequence`] (frames decoded lazily), [`FramePair`] and [`PointCloud`],
//! plus the geometry each needs once ([`geometry`]), the readers and writers of the
//! layouts users bring ([`formats`]), the dataset registry ([`registry`]) and the
//! [`RegistrationMethod`] trait with the lines external methods exchange ([`exchange`]),
//! and what the toolkit's commands share around them: atomic
//! writes and locks ([`io`]), shards of a job ([`shard`]), progress ([`progress`]) and
//! provenance ([`provenance`]). It depends on no sibling crate, no learning framework
//! and no ray tracer.
//!
//! # Conventions (they hold everywhere in the toolkit)
//!
//! - **Camera axes: OpenCV.** x right, y down, z forward. Anything that differs
//!   (Mitsuba: x left, y up; OpenGL-style fields: y up, −z forward) is converted at
//!   its boundary.
//! - **Pixels.** Pixel `(u, v)` (column, row) has its centre at image coordinates
//!   `(u, v)`; `u = fx x / z + cx`. A centred 640x480 camera has `cx = 319.5`.
//! - **Depth is z-depth in metres** along the optical axis, `f32`, with `0` meaning
//!   invalid. A fronto-parallel plane at distance `d` has depth `d` in every pixel. It
//!   is never the ray length.
//! - **Poses are `world_from_camera`** (camera-to-world). Transforms are named by
//!   frames, `a_from_b`, so `a_from_b * b_from_c` is `a_from_c`. Truth is `gt_`, an
//!   estimate `est_`.
//! - **Pairs** have a `ref` (reference, target) and a `src` (source) frame; the ground
//!   truth is `gt_ref_from_src`, which maps source-camera points into the reference
//!   camera. In UR&R's protocol the source is the later frame.
//! - **Units in names** where a number carries one: `rre_deg`, `rte_cm`, `depth_m`,
//!   `voxel_m`.
//! - **Colour** is 8-bit sRGB on disk and in [`ColorImage`]; a learning input range is
//!   stated by the function that produces it ([`preprocess::normalized_color_chw`]).
//! - **Randomness** derives from (seed, scene, frame/pixel/sample index), never from
//!   thread order: the same seed gives the same bytes.
//! - **Errors** name the file, and the line or key where one applies; writes are atomic
//!   ([`io::atomic_write`]).
//! - **Named files stay inside their root.** A file that a dataset or model names
//!   resolves inside the dataset's or model's folder, symlinks followed
//!   ([`containment`]).

#![deny(missing_docs)]

#[cfg(any(feature = "cli", test))]
pub mod cli;
pub mod cloud;
pub mod color_camera;
pub mod containment;
pub mod error;
pub mod exchange;
pub mod formats;
pub mod frame;
pub mod geometry;
pub mod image;
pub mod intrinsics;
pub mod io;
pub mod method;
pub mod pair;
pub mod pose;
pub mod preprocess;
pub mod progress;
pub mod provenance;
pub mod registry;
pub mod sequence;
pub mod shard;
pub mod synthetic;

pub use cloud::PointCloud;
pub use color_camera::ColorCamera;
pub use error::{Error, Result};
pub use frame::RgbdFrame;
pub use image::{ColorImage, DepthEncoding, DepthImage};
pub use intrinsics::Intrinsics;
pub use method::{Correspondence, Estimate, MethodError, RegistrationMethod};
pub use pair::FramePair;
pub use pose::Pose;
pub use registry::{DatasetEntry, Format, Registry};
pub use sequence::{FrameRecord, Sequence};
