//! `simgen`: the Sim-RGBD generator.
//!
//! Role (ARCHITECTURE.md §4): build Sim-RGBD scenes (two nested boxes, N ShapeNet-style
//! objects in the shell between them), sample camera pairs by pitch/yaw/distance with an
//! overlap filter above 0.3 decided on depth, render them with the path tracer of
//! [`render`], and write the native layout plus the layouts of `rgbd::formats`. It
//! depends on `rgbd` and `render` only, never on a learning crate.
//!
//! Conventions are `rgbd`'s: OpenCV camera axes, z-depth in metres, `world_from_camera`
//! poses, randomness derived from (seed, scene, frame, pixel, sample).
//!
//! Map: objects from procedural shapes, OBJ, glTF and ShapeNet folders ([`objects`]);
//! the scene recipe ([`recipe`]); camera poses ([`poses`]) and the pair search over
//! them (the private `pair_search`); the configuration ([`config`]); the run, scene by
//! scene ([`generate`]), with its records ([`manifest`]), its shared dataset folder
//! ([`dataset`]) and a contact sheet per scene ([`contact_sheet`]); the layouts other
//! registration code reads ([`export`]); a run as a Slurm job array ([`slurm`]). The named scenes of the speed figures are in `speed_scenes`, behind
//! the `fixtures` feature.

#![deny(missing_docs)]

pub mod config;
pub mod contact_sheet;
pub mod dataset;
pub mod export;
pub mod generate;
pub mod manifest;
pub mod objects;
mod pair_search;
pub mod poses;
pub mod recipe;
pub mod slurm;
#[cfg(any(test, feature = "fixtures"))]
pub mod speed_scenes;
