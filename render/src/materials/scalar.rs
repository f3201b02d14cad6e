//! The materials' lobes in double precision: the reference that the wavefront's
//! single-precision lanes are tested against. A lobe is a material's BSDF with its
//! colour resolved at a surface point; each material's file implements [`Lobe`] for
//! its own, and the world-space evaluation and sampling here are shared.
//!
//! Directions: `wo` points to the viewer, `wi` to the light (both unit, world space);
//! `n` is the unit normal on the side of `wo`.

use nalgebra::Vector3;

use super::frame::Frame;

/// A sampled direction.
#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    /// World-space incident direction (unit).
    pub wi: Vector3<f64>,
    /// `f cos / pdf` per channel.
    pub weight: [f64; 3],
    /// Solid-angle density of `wi`.
    pub pdf: f64,
}

/// A material's BSDF at one surface point, in double precision.
pub trait Lobe: std::fmt::Debug {
    /// `f` (without the cosine) and the sampling density of local directions `wo`,
    /// `wi`, both above the surface.
    fn eval_local(&self, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64);

    /// A local incident direction from three uniform numbers (`u[0]` picks between
    /// lobes), or None when the lobe samples none for `wo`.
    fn sample_local(&self, wo: &Vector3<f64>, u: [f64; 3]) -> Option<Vector3<f64>>;

    /// The BSDF value `f` (without the cosine) and the density [`Lobe::sample`] would
    /// pick `wi` with.
    fn eval(&self, n: &Vector3<f64>, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
        let frame = Frame::new(n);
        eval_above(self, &frame.to_local(wo), &frame.to_local(wi))
    }

    /// Samples an incident direction from three uniform numbers.
    fn sample(&self, n: &Vector3<f64>, wo: &Vector3<f64>, u: [f32; 3]) -> Option<BsdfSample> {
        let frame = Frame::new(n);
        let wo_l = frame.to_local(wo);
        let wi_l = self.sample_local(&wo_l, u.map(f64::from))?;
        if wo_l.z <= 0.0 || wi_l.z <= 0.0 {
            return None;
        }
        let (f, pdf) = eval_above(self, &wo_l, &wi_l);
        if pdf <= 0.0 {
            return None;
        }
        Some(BsdfSample {
            wi: frame.to_world(&wi_l),
            weight: f.map(|f| f * wi_l.z / pdf),
            pdf,
        })
    }
}

/// [`Lobe::eval_local`], zero unless both directions are above the surface.
fn eval_above<L: Lobe + ?Sized>(lobe: &L, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return ([0.0; 3], 0.0);
    }
    lobe.eval_local(wo, wi)
}
