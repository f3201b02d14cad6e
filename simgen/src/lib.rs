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
//! What is here so far: ray casting behind one trait ([`accel`]); the OpenCV pinhole
//! camera and exact pixel-centre z-depth ([`camera`], [`depth`]); a scene description
//! with Lambertian materials, area lights and a constant environment ([`scene`],
//! [`lights`]); a path tracer with next-event estimation, MIS and Russian roulette over
//! a deterministic sampler ([`integrator`], [`sampler`]); EXR/PNG/NPY outputs
//! ([`output`]); the Mitsuba exporter for cross-checks ([`export`]); and test scenes
//! ([`clutter`], [`testscenes`]). Glossy materials, textures, the Sim-RGBD recipe and
//! the dataset writer come next.

#![deny(missing_docs)]

pub mod accel;
pub mod bsdf;
pub mod camera;
pub mod clutter;
pub mod depth;
pub mod export;
pub mod integrator;
pub mod lights;
pub mod output;
pub mod sampler;
pub mod scene;
pub mod testscenes;
pub mod texture;
pub mod trace;
