//! The GGX rough conductor (Mitsuba's `roughconductor` with `material = none`):
//! Fresnel 1, tinted by the base colour, separable Smith shadowing. On the glossy
//! lanes it is the specular lobe alone (`lane_value`), always picked.

use nalgebra::Vector3;

use super::ggx;
use super::lanes::GlossyMaterial;
use super::scalar::Lobe;
use super::{BsdfModel, ParameterError, Prepared};

/// A GGX rough conductor with Fresnel 1 tinted by the base colour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoughConductor {
    /// GGX roughness, in [1e-3, 1].
    pub alpha: f32,
}

impl BsdfModel for RoughConductor {
    fn check(&self) -> Result<(), ParameterError> {
        ggx::check_roughness(self.alpha)
    }

    fn mitsuba(&self, color: serde_json::Value) -> serde_json::Value {
        serde_json::json!({ "type": "roughconductor", "color": color, "alpha": self.alpha })
    }

    fn prepare(&self, color_mean: f64) -> Prepared {
        Prepared {
            color_mean,
            coating: None,
            lanes: Some(GlossyMaterial {
                alpha: self.alpha,
                plastic: 0.0,
                eta: 1.0,
                diffuse_scale: 0.0,
                specular_weight: 1.0,
            }),
        }
    }

    fn lobe<'a>(&self, color: [f64; 3], _: &'a Prepared) -> Box<dyn Lobe + 'a> {
        Box::new(ConductorLobe {
            color,
            alpha: f64::from(self.alpha),
        })
    }
}

/// A GGX rough conductor's lobe.
#[derive(Clone, Copy, Debug)]
pub struct ConductorLobe {
    /// Reflectance per channel.
    pub color: [f64; 3],
    /// GGX roughness.
    pub alpha: f64,
}

impl Lobe for ConductorLobe {
    fn eval_local(&self, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
        let (f, pdf, _) = ggx::reflection(wo, wi, self.alpha);
        (self.color.map(|r| r * f), pdf)
    }

    fn sample_local(&self, wo: &Vector3<f64>, u: [f64; 3]) -> Option<Vector3<f64>> {
        Some(ggx::sample_reflection(self.alpha, wo, u[1], u[2]))
    }
}

/// The conductor's `f` on the glossy lanes ([`super::lanes`]) from the GGX specular
/// term `spec_f = D G / (4 cos_o cos_i)`: tinted by `color`, with Fresnel 1. The kernel
/// always picks this lobe (probability 1).
#[inline(always)]
pub(super) fn lane_value(color: [f32; 3], spec_f: f32) -> [f32; 3] {
    color.map(|k| k * spec_f)
}
