//! Materials: what each reflection model owns, and the one list of them.
//!
//! A material is one file. It owns its parameters and their checks, its lobe in
//! double precision (the reference the tests compare the lanes with), its per-render
//! precomputation, its parameters for the wavefront's glossy lanes, and its Mitsuba 3
//! export: [`BsdfModel`]. [`Bsdf`] is the list: a scene names one of its variants per
//! material, and [`Bsdf::model`] is the only place that matches on it. The table of
//! prepared materials ([`table`]) is built once per render.
//!
//! - [`diffuse`]: Lambertian (Mitsuba's `diffuse`).
//! - [`conductor`]: GGX rough conductor, Fresnel 1, tinted (`roughconductor` with
//!   `material = none`).
//! - [`plastic`]: GGX rough plastic (`roughplastic`, linear mode), with its coating's
//!   precomputed tables.
//!
//! The glossy materials share the GGX microfacet model ([`ggx`]) and one SIMD kernel
//! ([`lanes`]): it computes the GGX terms of every glossy lane of a round, then each
//! material's value from its file (`lane_value`: the conductor's tinted specular lobe,
//! the plastic's Fresnel-weighted lobe over its coated base) and selects per lane,
//! without branches. A new glossy material gives its lanes' parameters and its
//! `lane_value`, and joins that selection.
//!
//! All materials are two-sided: the integrator hands them the normal on the side the
//! view ray arrives from. Directions: `wo` points to the viewer, `wi` to the light
//! (both unit, world space).

use std::sync::Arc;

pub mod conductor;
pub mod diffuse;
mod frame;
pub mod ggx;
pub(crate) mod lanes;
pub mod plastic;
pub mod scalar;
pub(crate) mod table;

pub use conductor::RoughConductor;
pub use diffuse::Diffuse;
pub(crate) use frame::unit_circle_f32;
pub use plastic::{Coating, RoughPlastic};
pub use scalar::{BsdfSample, Lobe};

use lanes::GlossyMaterial;

/// The reflection model of a material: the list of materials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bsdf {
    /// Lambertian reflection of the base colour.
    Diffuse,
    /// A GGX rough conductor with Fresnel 1 tinted by the base colour.
    RoughConductor(RoughConductor),
    /// A diffuse base (the base colour) under a GGX rough dielectric coating.
    RoughPlastic(RoughPlastic),
}

impl Bsdf {
    /// The material's model.
    pub fn model(&self) -> &dyn BsdfModel {
        match self {
            Bsdf::Diffuse => &Diffuse,
            Bsdf::RoughConductor(m) => m,
            Bsdf::RoughPlastic(m) => m,
        }
    }
}

/// What a material provides to the renderer.
pub trait BsdfModel: Sync {
    /// Checks the parameters.
    fn check(&self) -> Result<(), ParameterError>;

    /// Mitsuba 3's BSDF dictionary, given the base colour's (`{"rgb": ...}` or
    /// `{"bitmap": ...}`).
    fn mitsuba(&self, color: serde_json::Value) -> serde_json::Value;

    /// The per-render precomputation for a material of mean base colour `color_mean`
    /// (over its texture).
    fn prepare(&self, color_mean: f64) -> Prepared;

    /// The double-precision lobe with base colour `color` at a surface point.
    fn lobe<'a>(&self, color: [f64; 3], prepared: &'a Prepared) -> Box<dyn Lobe + 'a>;
}

/// A material parameter out of its range; the message completes "material N ...".
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ParameterError {
    /// A GGX roughness outside [1e-3, 1].
    #[error("has roughness {0} outside [1e-3, 1]")]
    Roughness(f32),
    /// A coating's index of refraction outside (1, 4).
    #[error("has IOR {0} outside (1, 4)")]
    Ior(f32),
}

/// A material prepared for one render.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The mean base colour it was prepared for.
    pub color_mean: f64,
    /// A plastic's coating tables.
    pub coating: Option<Arc<Coating>>,
    /// Its glossy lanes' parameters (None: the wavefront samples it as Lambertian).
    pub(crate) lanes: Option<GlossyMaterial>,
}

#[cfg(test)]
mod tests;
