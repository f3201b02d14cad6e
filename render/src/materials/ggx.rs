//! The GGX (Trowbridge-Reitz) microfacet model in double precision, shared by the
//! glossy materials: the distribution, separable Smith shadowing, half-vector
//! sampling, the dielectric Fresnel term, and the roughness range every GGX material
//! accepts. Local coordinates: the normal is z.

use std::f64::consts::PI;

use nalgebra::Vector3;

use super::ParameterError;
use super::frame::unit_circle;

/// The roughness range of every GGX material, checked when a scene is validated.
pub(crate) fn check_roughness(alpha: f32) -> Result<(), ParameterError> {
    if (1e-3..=1.0).contains(&alpha) {
        Ok(())
    } else {
        Err(ParameterError::Roughness(alpha))
    }
}

/// Unpolarised Fresnel reflectance of a dielectric interface for a direction making
/// cosine `cos_i > 0` with the normal on the side of relative IOR 1, the other side
/// having relative IOR `eta`; 1 under total internal reflection.
pub fn fresnel_dielectric(cos_i: f64, eta: f64) -> f64 {
    let sin_t2 = (1.0 - cos_i * cos_i).max(0.0) / (eta * eta);
    if sin_t2 >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin_t2).sqrt();
    let rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    let rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    0.5 * (rs * rs + rp * rp)
}

/// GGX half vector from two uniform numbers, density `D(h) cos(theta_h)`.
pub(crate) fn sample_half(alpha: f64, u: f64, v: f64) -> Vector3<f64> {
    let tan2 = alpha * alpha * u / (1.0 - u).max(1e-12);
    let cos_h = 1.0 / (1.0 + tan2).sqrt();
    let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
    let (sin_phi, cos_phi) = unit_circle(v);
    Vector3::new(sin_h * cos_phi, sin_h * sin_phi, cos_h)
}

/// The reflection of local `wo` about a half vector sampled by [`sample_half`].
pub(crate) fn sample_reflection(alpha: f64, wo: &Vector3<f64>, u: f64, v: f64) -> Vector3<f64> {
    let h = sample_half(alpha, u, v);
    h * (2.0 * wo.dot(&h)) - wo
}

/// GGX normal distribution of a local half vector.
fn distribution(h: &Vector3<f64>, alpha: f64) -> f64 {
    let a2 = alpha * alpha;
    let c2 = h.z * h.z;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 / (PI * d * d)
}

/// Smith's masking for GGX, one direction (either hemisphere).
pub(crate) fn smith_g1(v: &Vector3<f64>, alpha: f64) -> f64 {
    let c2 = v.z * v.z;
    if c2 <= 0.0 {
        return 0.0;
    }
    let tan2 = (1.0 - c2).max(0.0) / c2;
    2.0 / (1.0 + (1.0 + alpha * alpha * tan2).sqrt())
}

/// The GGX reflection lobe without Fresnel: `D G / (4 cos_o cos_i)`, the density of
/// `D(h) cos(theta_h)` half-vector sampling, and `wo . h`.
pub(crate) fn reflection(wo: &Vector3<f64>, wi: &Vector3<f64>, alpha: f64) -> (f64, f64, f64) {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let h = (wo + wi).normalize();
    let d = distribution(&h, alpha);
    let g = smith_g1(wo, alpha) * smith_g1(wi, alpha);
    let c = wo.dot(&h).abs();
    (d * g / (4.0 * wo.z * wi.z), d * h.z / (4.0 * c), c)
}
