//! `render`: the path tracer under `simgen`.
//!
//! Role (ARCHITECTURE.md §4, the renderer half of `simgen`): ray casting behind one
//! trait with Embree 3 and obvhs backends, the scene description (meshes, materials,
//! textures, cut-outs, instances, lights, environments), a unidirectional path tracer
//! checked against Mitsuba 3, exact pixel-centre z-depth, image outputs, and the
//! exporter of scenes to Mitsuba. It depends on `rgbd` only; it knows nothing of
//! datasets, object libraries or camera-pair sampling (that is `simgen`).
//!
//! Conventions are `rgbd`'s: OpenCV camera axes, z-depth in metres, `world_from_camera`
//! poses; every random number derives from (seed, pixel, sample, dimension), so an
//! image is the same for any thread count.
//!
//! Map: ray casting ([`accel`]); the OpenCV pinhole camera and exact z-depth
//! ([`camera`], [`depth`]); unit meshes ([`primitives`]); the scene with materials,
//! textures, cut-outs, instances, lights and environments ([`scene`], [`texture`],
//! [`trace`], [`lights`]); the materials, one file each, with their double-precision lobes, SIMD
//! lanes, precomputation and Mitsuba export ([`materials`]); the path tracer
//! ([`integrator`]: the per-render context in the private `context` module, its
//! wavefront of SIMD lanes in `wavefront` and the block helpers in `lanes`; [`sampler`],
//! cache hints from [`prefetch`]); image files ([`output`]); the Mitsuba exporter
//! ([`mitsuba`]). The scenes of tests, benches and the Mitsuba checks are in
//! [`fixtures`], behind the `fixtures` feature.

#![deny(missing_docs)]

pub mod accel;
pub mod camera;
mod context;
pub mod depth;
#[cfg(any(test, feature = "fixtures"))]
pub mod fixtures;
pub mod integrator;
mod lanes;
pub mod lights;
pub mod materials;
pub mod mitsuba;
pub mod output;
pub mod prefetch;
pub mod primitives;
pub mod sampler;
pub mod scene;
pub mod texture;
pub mod trace;
mod wavefront;
