//! The Lambertian material (Mitsuba's `diffuse`): albedo the base colour, no
//! precomputation, and no glossy lanes (the wavefront samples it by the cosine).

use std::f64::consts::PI;

use nalgebra::Vector3;

use super::frame::{Frame, cosine_hemisphere};
use super::scalar::{BsdfSample, Lobe};
use super::{BsdfModel, ParameterError, Prepared};

/// Lambertian reflection of the base colour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Diffuse;

impl BsdfModel for Diffuse {
    fn check(&self) -> Result<(), ParameterError> {
        Ok(())
    }

    fn mitsuba(&self, color: serde_json::Value) -> serde_json::Value {
        serde_json::json!({ "type": "diffuse", "color": color })
    }

    fn prepare(&self, color_mean: f64) -> Prepared {
        Prepared {
            color_mean,
            coating: None,
            lanes: None,
        }
    }

    fn lobe<'a>(&self, color: [f64; 3], _: &'a Prepared) -> Box<dyn Lobe + 'a> {
        Box::new(DiffuseLobe { color })
    }
}

/// A Lambertian lobe.
#[derive(Clone, Copy, Debug)]
pub struct DiffuseLobe {
    /// Albedo per channel.
    pub color: [f64; 3],
}

impl Lobe for DiffuseLobe {
    fn eval_local(&self, _: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
        (self.color.map(|a| a / PI), wi.z / PI)
    }

    fn sample_local(&self, _: &Vector3<f64>, u: [f64; 3]) -> Option<Vector3<f64>> {
        Some(cosine_hemisphere(u[1], u[2]))
    }

    /// Lambertian reflection is two-sided in `wo`: only `wi` must be above the surface.
    fn eval(&self, n: &Vector3<f64>, _: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
        let c = n.dot(wi);
        if c <= 0.0 {
            return ([0.0; 3], 0.0);
        }
        (self.color.map(|a| a / PI), c / PI)
    }

    /// Cosine sampling: the weight is the albedo.
    fn sample(&self, n: &Vector3<f64>, _: &Vector3<f64>, u: [f32; 3]) -> Option<BsdfSample> {
        let frame = Frame::new(n);
        let wi_l = cosine_hemisphere(f64::from(u[1]), f64::from(u[2]));
        let pdf = wi_l.z / PI;
        (pdf > 0.0).then(|| BsdfSample {
            wi: frame.to_world(&wi_l),
            weight: self.color,
            pdf,
        })
    }
}
