//! `simgen`: the Sim-RGBD generator.
//!
//! Role (ARCHITECTURE.md §4): build Sim-RGBD scenes (two nested boxes, N ShapeNet-style
//! objects in the shell between them), sample camera pairs by pitch/yaw/distance with an
//! overlap filter above 0.3 decided on depth, render them with a path tracer over a
//! ray-casting trait (Embree 3 and obvhs backends), and write the native layout plus
//! the layouts of `rgbd::formats`. It depends on `rgbd` only, never on a learning crate.
//!
//! Conventions are `rgbd`'s: OpenCV camera axes, z-depth in metres, `world_from_camera`
//! poses, randomness derived from (seed, scene, frame, pixel, sample).
//!
//! Map: ray casting behind one trait ([`accel`]); the OpenCV pinhole camera and exact
//! pixel-centre z-depth ([`camera`], [`depth`]); the scene description with materials,
//! textures, cut-outs, instances, lights and environments ([`scene`], [`texture`],
//! [`trace`], [`lights`]); the path tracer ([`integrator`], its wavefront of SIMD lanes
//! in the private `wavefront` module with the glossy BSDFs' lanes in `glossy_lanes` and
//! the block helpers in `lanes`, [`bsdf`], [`sampler`], with cache hints from
//! [`prefetch`]); outputs ([`output`]); the Mitsuba exporter and
//! dataset layouts ([`export`]); the Sim-RGBD generator: objects ([`objects`]), the
//! scene recipe ([`recipe`]), camera poses ([`poses`]), the run with its layout and
//! manifest ([`generate`], [`contact_sheet`]), as a Slurm job array ([`slurm`]); and test scenes ([`clutter`],
//! [`testscenes`], the timed ones in [`speed_scenes`]).

#![deny(missing_docs)]

pub mod accel;
pub mod bsdf;
pub mod camera;
pub mod clutter;
pub mod contact_sheet;
pub mod depth;
pub mod export;
pub mod generate;
mod glossy_lanes;
pub mod integrator;
mod lanes;
pub mod lights;
pub mod objects;
pub mod output;
pub mod poses;
pub mod prefetch;
pub mod recipe;
pub mod sampler;
pub mod scene;
pub mod slurm;
pub mod speed_scenes;
pub mod testscenes;
pub mod texture;
pub mod trace;
mod wavefront;
