//! The GGX rough plastic (Mitsuba's `roughplastic`, linear mode): a dielectric
//! coating's specular lobe plus a diffuse base seen through the coating's directional
//! transmittance, with the internal reflections of the coating folded into
//! `1 / (1 - R_internal)`. Its per-render precomputation is the coating's tables
//! ([`Coating`], memoised process-wide); on the glossy lanes it is `lane_value` and
//! `lane_specular_probability`.

use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::Vector3;

use super::frame::cosine_hemisphere;
use super::ggx::{self, fresnel_dielectric, sample_half, smith_g1};
use super::lanes::GlossyMaterial;
use super::scalar::Lobe;
use super::{BsdfModel, ParameterError, Prepared};

/// A diffuse base (the base colour) under a GGX rough dielectric coating.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoughPlastic {
    /// GGX roughness of the coating, in [1e-3, 1].
    pub alpha: f32,
    /// Index of refraction of the coating (relative to the outside), above 1.
    pub ior: f32,
}

impl BsdfModel for RoughPlastic {
    fn check(&self) -> Result<(), ParameterError> {
        let ior = self.ior;
        if !(ior > 1.0 && ior < 4.0) {
            return Err(ParameterError::Ior(ior));
        }
        ggx::check_roughness(self.alpha)
    }

    fn mitsuba(&self, color: serde_json::Value) -> serde_json::Value {
        serde_json::json!({ "type": "roughplastic", "color": color, "alpha": self.alpha, "ior": self.ior })
    }

    fn prepare(&self, color_mean: f64) -> Prepared {
        let coat = Coating::shared(self.alpha, self.ior);
        let eta = coat.eta;
        let lanes = GlossyMaterial {
            alpha: coat.alpha as f32,
            plastic: 1.0,
            eta: eta as f32,
            diffuse_scale: (1.0 / (PI * eta * eta * (1.0 - coat.internal_reflectance))) as f32,
            specular_weight: specular_weight(color_mean) as f32,
        };
        Prepared {
            color_mean,
            coating: Some(coat),
            lanes: Some(lanes),
        }
    }

    fn lobe<'a>(&self, color: [f64; 3], prepared: &'a Prepared) -> Box<dyn Lobe + 'a> {
        Box::new(PlasticLobe {
            color,
            coat: prepared.coating.as_deref().expect("the plastic's coating"),
            specular_weight: specular_weight(prepared.color_mean),
        })
    }
}

/// The probability weight of the specular lobe before the transmittance factor
/// (Mitsuba's `specular_sampling_weight`) for a material of mean base colour
/// `color_mean` (over its texture).
fn specular_weight(color_mean: f64) -> f64 {
    1.0 / (1.0 + color_mean)
}

/// A rough plastic's lobe.
#[derive(Clone, Copy, Debug)]
pub struct PlasticLobe<'a> {
    /// Diffuse colour per channel.
    pub color: [f64; 3],
    /// The coating's tables.
    pub coat: &'a Coating,
    /// Probability weight of the specular lobe before the transmittance factor
    /// (Mitsuba's `specular_sampling_weight`).
    pub specular_weight: f64,
}

impl Lobe for PlasticLobe<'_> {
    fn eval_local(&self, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
        let coat = self.coat;
        let (f, pdf_spec, c) = ggx::reflection(wo, wi, coat.alpha);
        let spec = fresnel_dielectric(c, coat.eta) * f;
        let (t_o, t_i) = (coat.transmittance(wo.z), coat.transmittance(wi.z));
        let diffuse = t_o * t_i / (PI * coat.eta * coat.eta * (1.0 - coat.internal_reflectance));
        let p_spec = specular_probability(t_o, self.specular_weight);
        let pdf = p_spec * pdf_spec + (1.0 - p_spec) * wi.z / PI;
        (self.color.map(|d| spec + d * diffuse), pdf)
    }

    fn sample_local(&self, wo: &Vector3<f64>, u: [f64; 3]) -> Option<Vector3<f64>> {
        if wo.z <= 0.0 {
            return None;
        }
        let p_spec = specular_probability(self.coat.transmittance(wo.z), self.specular_weight);
        Some(if u[0] < p_spec {
            ggx::sample_reflection(self.coat.alpha, wo, u[1], u[2])
        } else {
            cosine_hemisphere(u[1], u[2])
        })
    }
}

/// The probability of picking the specular lobe when the view side's transmittance
/// is `t_o`.
fn specular_probability(t_o: f64, specular_weight: f64) -> f64 {
    let s = (1.0 - t_o) * specular_weight;
    let d = t_o * (1.0 - specular_weight);
    if s + d > 0.0 { s / (s + d) } else { 0.0 }
}

/// The plastic's `f` on the glossy lanes ([`super::lanes`]) from the GGX specular term
/// `spec_f = D G / (4 cos_o cos_i)`, the cosine `cos_h` between the view and the half
/// vector, the coating's relative IOR `eta`, and the coated base's factor `diffuse =
/// t_o t_i / (pi eta^2 (1 - R_internal))`: [`PlasticLobe`]'s value in single
/// precision.
#[inline(always)]
pub(super) fn lane_value(
    color: [f32; 3],
    spec_f: f32,
    cos_h: f32,
    eta: f32,
    diffuse: f32,
) -> [f32; 3] {
    let spec = lane_fresnel(cos_h, eta) * spec_f;
    color.map(|k| spec + k * diffuse)
}

/// [`specular_probability`] on the glossy lanes.
#[inline(always)]
pub(super) fn lane_specular_probability(t_o: f32, specular_weight: f32) -> f32 {
    let s = (1.0 - t_o) * specular_weight;
    let d = t_o * (1.0 - specular_weight);
    if s + d > 0.0 { s / (s + d) } else { 0.0 }
}

/// The coating's unpolarised Fresnel reflectance ([`ggx::fresnel_dielectric`]) on the
/// glossy lanes.
#[inline(always)]
fn lane_fresnel(cos_i: f32, eta: f32) -> f32 {
    let sin_t2 = (1.0 - cos_i * cos_i).max(0.0) / (eta * eta);
    let cos_t = (1.0 - sin_t2).max(0.0).sqrt();
    let rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    let rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    if sin_t2 >= 1.0 {
        1.0
    } else {
        0.5 * (rs * rs + rp * rp)
    }
}

/// Number of directional-table entries (Mitsuba's `MI_ROUGH_TRANSMITTANCE_RES`).
const TABLE_RES: usize = 64;

/// A rough dielectric coating: roughness, relative IOR, and its precomputed
/// directional transmittance and internal diffuse reflectance.
#[derive(Clone, Debug)]
pub struct Coating {
    alpha: f64,
    eta: f64,
    /// Transmittance into the coating for `cos theta` at `i / (TABLE_RES - 1)`.
    transmittance: [f64; TABLE_RES],
    /// Mean cosine-weighted reflectance from inside (Mitsuba's definition:
    /// `2 mean_i R(mu_i, 1 / eta) mu_i` over the same 64 cosines).
    internal_reflectance: f64,
}

/// Coatings by the bits of (alpha, ior).
type CoatingMap = HashMap<(u32, u32), Arc<Coating>>;

/// The coatings computed so far in this process: they depend only on roughness and
/// IOR, so frames and scenes that reuse a material do not recompute them.
fn memo() -> &'static Mutex<CoatingMap> {
    static MEMO: OnceLock<Mutex<CoatingMap>> = OnceLock::new();
    MEMO.get_or_init(Default::default)
}

impl Coating {
    /// The coating of roughness `alpha` and IOR `ior`, computed on first use in the
    /// process (outside the lock, so materials prepared in parallel compute theirs in
    /// parallel) and shared afterwards.
    pub fn shared(alpha: f32, ior: f32) -> Arc<Coating> {
        let key = (alpha.to_bits(), ior.to_bits());
        if let Some(c) = memo().lock().expect("coating memo").get(&key) {
            return Arc::clone(c);
        }
        let computed = Arc::new(Coating::new(f64::from(alpha), f64::from(ior)));
        let mut m = memo().lock().expect("coating memo");
        Arc::clone(m.entry(key).or_insert(computed))
    }

    /// Computes the tables by stratified quadrature over GGX half vectors (32 x 32
    /// strata per direction); the integrals are Mitsuba's `eval_reflectance` and
    /// `eval_transmittance`.
    pub fn new(alpha: f64, eta: f64) -> Self {
        const N: usize = 32;
        let integrate = |mu: f64, eta: f64, transmit: bool| {
            let wi = Vector3::new((1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu);
            let mut sum = 0.0;
            for a in 0..N {
                for b in 0..N {
                    let u = (a as f64 + 0.5) / N as f64;
                    let v = (b as f64 + 0.5) / N as f64;
                    let h = sample_half(alpha, u, v);
                    let c = wi.dot(&h);
                    if c <= 0.0 {
                        continue;
                    }
                    let f = fresnel_dielectric(c, eta);
                    let wo = if transmit {
                        // Refraction through the microfacet h.
                        let sin_t2 = (1.0 - c * c) / (eta * eta);
                        if sin_t2 >= 1.0 {
                            continue;
                        }
                        let cos_t = (1.0 - sin_t2).sqrt();
                        -wi / eta + h * (c / eta - cos_t)
                    } else {
                        h * (2.0 * c) - wi
                    };
                    if (transmit && wo.z >= 0.0) || (!transmit && wo.z <= 0.0) {
                        continue;
                    }
                    let g = smith_g1(&wi, alpha) * smith_g1(&wo, alpha);
                    let energy = if transmit { 1.0 - f } else { f };
                    sum += energy * g * c / (mu * h.z);
                }
            }
            sum / (N * N) as f64
        };
        let mus: Vec<f64> = (0..TABLE_RES)
            .map(|i| (i as f64 / (TABLE_RES - 1) as f64).max(1e-6))
            .collect();
        let mut transmittance = [0.0; TABLE_RES];
        for (t, mu) in transmittance.iter_mut().zip(&mus) {
            *t = integrate(*mu, eta, true);
        }
        let internal_reflectance = 2.0
            * mus
                .iter()
                .map(|mu| integrate(*mu, 1.0 / eta, false) * mu)
                .sum::<f64>()
            / TABLE_RES as f64;
        Coating {
            alpha,
            eta,
            transmittance,
            internal_reflectance,
        }
    }

    /// Directional transmittance at `cos theta`, linearly interpolated.
    pub fn transmittance(&self, cos: f64) -> f64 {
        let x = cos.clamp(0.0, 1.0) * (TABLE_RES - 1) as f64;
        let i = (x as usize).min(TABLE_RES - 2);
        let w = x - i as f64;
        self.transmittance[i] * (1.0 - w) + self.transmittance[i + 1] * w
    }

    /// The internal diffuse reflectance.
    pub fn internal_reflectance(&self) -> f64 {
        self.internal_reflectance
    }

    /// GGX roughness.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Relative index of refraction.
    pub fn eta(&self) -> f64 {
        self.eta
    }
}
