//! BSDFs in a shading frame around the (view-facing) normal: Lambertian, a GGX rough
//! conductor (Trowbridge-Reitz distribution, separable Smith shadowing, Fresnel 1,
//! tinted: Mitsuba's `roughconductor` with `material = none`) and a GGX rough plastic
//! (Mitsuba's `roughplastic`, linear mode: a dielectric coating's specular lobe plus a
//! diffuse base seen through the coating's directional transmittance, with the
//! internal reflections of the coating folded into `1 / (1 - R_internal)`). All are
//! two-sided: the integrator hands them the normal on the side the view ray arrives
//! from.
//!
//! Directions: `wo` points to the viewer, `wi` to the light (both unit, world space).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use std::f64::consts::PI;

use nalgebra::Vector3;

use crate::scene::Bsdf;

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

/// A BSDF with its colour resolved at a surface point.
#[derive(Clone, Copy, Debug)]
pub enum Lobe<'a> {
    /// Lambertian of albedo `color`.
    Diffuse {
        /// Albedo per channel.
        color: [f64; 3],
    },
    /// GGX rough conductor.
    Conductor {
        /// Reflectance per channel.
        color: [f64; 3],
        /// GGX roughness.
        alpha: f64,
    },
    /// GGX rough plastic.
    Plastic {
        /// Diffuse colour per channel.
        color: [f64; 3],
        /// The coating's tables.
        coat: &'a Coating,
        /// Probability weight of the specular lobe before the transmittance factor
        /// (Mitsuba's `specular_sampling_weight`).
        specular_weight: f64,
    },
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

/// Coatings shared between materials of the same roughness and IOR. Tables are
/// memoised process-wide (they depend only on roughness and IOR), so frames and scenes
/// that reuse a material do not recompute them.
#[derive(Default)]
pub struct CoatingCache {
    map: CoatingMap,
}

/// Coatings by the bits of (alpha, ior).
type CoatingMap = HashMap<(u32, u32), Arc<Coating>>;

fn memo() -> &'static Mutex<CoatingMap> {
    static MEMO: OnceLock<Mutex<CoatingMap>> = OnceLock::new();
    MEMO.get_or_init(Default::default)
}

impl CoatingCache {
    /// Makes sure the coatings of every `(alpha, ior)` are available, computing missing
    /// ones in parallel.
    pub fn prepare(&mut self, keys: &[(f32, f32)]) {
        let keys: Vec<(u32, u32)> = keys
            .iter()
            .map(|(a, i)| (a.to_bits(), i.to_bits()))
            .collect();
        let missing: Vec<(u32, u32)> = {
            let m = memo().lock().expect("coating memo");
            let mut v: Vec<(u32, u32)> = keys
                .iter()
                .filter(|k| !m.contains_key(k))
                .copied()
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        let computed: Vec<((u32, u32), Arc<Coating>)> = missing
            .par_iter()
            .map(|&(a, i)| {
                (
                    (a, i),
                    Arc::new(Coating::new(
                        f64::from(f32::from_bits(a)),
                        f64::from(f32::from_bits(i)),
                    )),
                )
            })
            .collect();
        let mut m = memo().lock().expect("coating memo");
        m.extend(computed);
        for k in keys {
            self.map.insert(k, Arc::clone(&m[&k]));
        }
    }

    /// A prepared coating (panics when [`CoatingCache::prepare`] did not cover it).
    pub fn computed(&self, alpha: f32, ior: f32) -> &Arc<Coating> {
        &self.map[&(alpha.to_bits(), ior.to_bits())]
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
fn sample_ggx_half(alpha: f64, u: f64, v: f64) -> Vector3<f64> {
    let tan2 = alpha * alpha * u / (1.0 - u).max(1e-12);
    let cos_h = 1.0 / (1.0 + tan2).sqrt();
    let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
    let (sin_phi, cos_phi) = unit_circle(v);
    Vector3::new(sin_h * cos_phi, sin_h * sin_phi, cos_h)
}

/// `(sin, cos)` of `2 pi v` for `v` in [0, 1]: the quarter turn nearest to `v`, then
/// Taylor polynomials of the rest (at most an eighth of a turn, where the first left-out
/// terms are below 5e-17). Plain IEEE arithmetic without library calls, so the
/// wavefront's SIMD lanes compute it too, with the same bits as scalar code on any
/// x86-64 CPU (libm's `sincosf` has FMA and non-FMA variants).
#[inline(always)]
pub(crate) fn unit_circle(v: f64) -> (f64, f64) {
    let x = 4.0 * v;
    let quarter = x.round();
    let t = (x - quarter) * std::f64::consts::FRAC_PI_2;
    let t2 = t * t;
    // 1/3!, 1/5!, ... 1/15! and 1/2!, 1/4!, ... 1/16!, by Horner's rule.
    let sin = t
        * (1.0
            - t2 * (1.0 / 6.0
                - t2 * (1.0 / 120.0
                    - t2 * (1.0 / 5040.0
                        - t2 * (1.0 / 362_880.0
                            - t2 * (1.0 / 39_916_800.0
                                - t2 * (1.0 / 6_227_020_800.0
                                    - t2 * (1.0 / 1_307_674_368_000.0))))))));
    let cos = 1.0
        - t2 * (1.0 / 2.0
            - t2 * (1.0 / 24.0
                - t2 * (1.0 / 720.0
                    - t2 * (1.0 / 40_320.0
                        - t2 * (1.0 / 3_628_800.0
                            - t2 * (1.0 / 479_001_600.0
                                - t2 * (1.0 / 87_178_291_200.0
                                    - t2 * (1.0 / 20_922_789_888_000.0))))))));
    quarter_turns(quarter as i32, sin, cos)
}

/// `(sin, cos)` of an angle `k` quarter turns (modulo 4) past one of sine `sin` and
/// cosine `cos`: [`unit_circle`]'s last step in either precision.
#[inline(always)]
fn quarter_turns<T: Copy + std::ops::Neg<Output = T>>(k: i32, sin: T, cos: T) -> (T, T) {
    let k = k & 3;
    let (s, c) = if k & 1 == 1 { (cos, sin) } else { (sin, cos) };
    let s = if k >= 2 { -s } else { s };
    let c = if k == 1 || k == 2 { -c } else { c };
    (s, c)
}

/// [`unit_circle`] in single precision (the wavefront's lanes): the same quarter-turn
/// reduction, then polynomials to the ninth and tenth power (the first left-out terms
/// are below 3e-8); error below 4e-7.
#[inline(always)]
pub(crate) fn unit_circle_f32(v: f32) -> (f32, f32) {
    let x = 4.0 * v;
    let quarter = x.round();
    let t = (x - quarter) * std::f32::consts::FRAC_PI_2;
    let t2 = t * t;
    let sin = t
        * (1.0
            - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 * (1.0 / 362_880.0)))));
    let cos = 1.0
        - t2 * (1.0 / 2.0
            - t2 * (1.0 / 24.0
                - t2 * (1.0 / 720.0 - t2 * (1.0 / 40_320.0 - t2 * (1.0 / 3_628_800.0)))));
    quarter_turns(quarter as i32, sin, cos)
}

impl Coating {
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
                    let h = sample_ggx_half(alpha, u, v);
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

/// The lobe of a material's BSDF with base colour `color`; `coating` is a plastic's
/// coating (of its alpha and ior; panics on a plastic without one), and `color_mean`
/// is the material's mean base colour (over its texture) that balances the plastic's
/// two lobes.
pub fn lobe<'a>(
    bsdf: &Bsdf,
    color: [f32; 3],
    color_mean: f64,
    coating: Option<&'a Coating>,
) -> Lobe<'a> {
    let color = color.map(f64::from);
    match *bsdf {
        Bsdf::Diffuse => Lobe::Diffuse { color },
        Bsdf::RoughConductor { alpha } => Lobe::Conductor {
            color,
            alpha: f64::from(alpha),
        },
        Bsdf::RoughPlastic { .. } => Lobe::Plastic {
            color,
            coat: coating.expect("the plastic's coating"),
            specular_weight: 1.0 / (1.0 + color_mean),
        },
    }
}

/// An orthonormal frame with `n` as z.
struct Frame {
    t: Vector3<f64>,
    b: Vector3<f64>,
    n: Vector3<f64>,
}

impl Frame {
    /// The branchless basis of Duff et al., "Building an Orthonormal Basis, Revisited"
    /// (JCGT 2017): no square root, continuous except across `n.z = 0`.
    fn new(n: &Vector3<f64>) -> Self {
        let sign = 1.0f64.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        Frame {
            t: Vector3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            b: Vector3::new(b, sign + n.y * n.y * a, -n.y),
            n: *n,
        }
    }
    fn to_local(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(v.dot(&self.t), v.dot(&self.b), v.dot(&self.n))
    }
    fn to_world(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.t * v.x + self.b * v.y + self.n * v.z
    }
}

/// GGX normal distribution of a local half vector.
fn ggx_d(h: &Vector3<f64>, alpha: f64) -> f64 {
    let a2 = alpha * alpha;
    let c2 = h.z * h.z;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 / (PI * d * d)
}

/// Smith's masking for GGX, one direction (either hemisphere).
fn smith_g1(v: &Vector3<f64>, alpha: f64) -> f64 {
    let c2 = v.z * v.z;
    if c2 <= 0.0 {
        return 0.0;
    }
    let tan2 = (1.0 - c2).max(0.0) / c2;
    2.0 / (1.0 + (1.0 + alpha * alpha * tan2).sqrt())
}

/// The GGX reflection lobe without Fresnel: `D G / (4 cos_o cos_i)`, the density of
/// `D(h) cos(theta_h)` half-vector sampling, and `wo . h`.
fn ggx_f_pdf(wo: &Vector3<f64>, wi: &Vector3<f64>, alpha: f64) -> (f64, f64, f64) {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let h = (wo + wi).normalize();
    let d = ggx_d(&h, alpha);
    let g = smith_g1(wo, alpha) * smith_g1(wi, alpha);
    let c = wo.dot(&h).abs();
    (d * g / (4.0 * wo.z * wi.z), d * h.z / (4.0 * c), c)
}

/// `f` (without the cosine) and the sampling density, in local coordinates.
fn eval_local(lobe: &Lobe, wo: &Vector3<f64>, wi: &Vector3<f64>) -> ([f64; 3], f64) {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return ([0.0; 3], 0.0);
    }
    match *lobe {
        Lobe::Diffuse { color } => (color.map(|a| a / PI), wi.z / PI),
        Lobe::Conductor { color, alpha } => {
            let (f, pdf, _) = ggx_f_pdf(wo, wi, alpha);
            (color.map(|r| r * f), pdf)
        }
        Lobe::Plastic {
            color,
            coat,
            specular_weight,
        } => {
            let (f, pdf_spec, c) = ggx_f_pdf(wo, wi, coat.alpha);
            let spec = fresnel_dielectric(c, coat.eta) * f;
            let (t_o, t_i) = (coat.transmittance(wo.z), coat.transmittance(wi.z));
            let diffuse =
                t_o * t_i / (PI * coat.eta * coat.eta * (1.0 - coat.internal_reflectance));
            let p_spec = plastic_specular_probability(t_o, specular_weight);
            let pdf = p_spec * pdf_spec + (1.0 - p_spec) * wi.z / PI;
            (color.map(|d| spec + d * diffuse), pdf)
        }
    }
}

fn plastic_specular_probability(t_o: f64, specular_weight: f64) -> f64 {
    let s = (1.0 - t_o) * specular_weight;
    let d = t_o * (1.0 - specular_weight);
    if s + d > 0.0 { s / (s + d) } else { 0.0 }
}

/// The BSDF value `f` (without the cosine) and the density [`sample`] would pick `wi`
/// with; `n` is the unit normal on the side of `wo`.
pub fn eval(
    lobe: &Lobe,
    n: &Vector3<f64>,
    wo: &Vector3<f64>,
    wi: &Vector3<f64>,
) -> ([f64; 3], f64) {
    if let Lobe::Diffuse { color } = *lobe {
        let c = n.dot(wi);
        if c <= 0.0 {
            return ([0.0; 3], 0.0);
        }
        return (color.map(|a| a / PI), c / PI);
    }
    let frame = Frame::new(n);
    eval_local(lobe, &frame.to_local(wo), &frame.to_local(wi))
}

/// Samples an incident direction from three uniform numbers (`u[0]` picks the
/// plastic's lobe; cosine-weighted for diffuse, `D(h) cos(theta_h)` half vectors for
/// GGX).
pub fn sample(lobe: &Lobe, n: &Vector3<f64>, wo: &Vector3<f64>, u: [f32; 3]) -> Option<BsdfSample> {
    let frame = Frame::new(n);
    let (pick, a, b) = (f64::from(u[0]), f64::from(u[1]), f64::from(u[2]));
    let cosine = |a: f64, b: f64| {
        let (r, (sin_phi, cos_phi)) = (a.sqrt(), unit_circle(b));
        Vector3::new(r * cos_phi, r * sin_phi, (1.0 - a).max(0.0).sqrt())
    };
    let wo_l = frame.to_local(wo);
    let glossy = |alpha: f64| {
        let h = sample_ggx_half(alpha, a, b);
        h * (2.0 * wo_l.dot(&h)) - wo_l
    };
    let wi_l = match *lobe {
        Lobe::Diffuse { color } => {
            let wi_l = cosine(a, b);
            let pdf = wi_l.z / PI;
            return (pdf > 0.0).then(|| BsdfSample {
                wi: frame.to_world(&wi_l),
                weight: color,
                pdf,
            });
        }
        Lobe::Conductor { alpha, .. } => glossy(alpha),
        Lobe::Plastic {
            coat,
            specular_weight,
            ..
        } => {
            if wo_l.z <= 0.0 {
                return None;
            }
            let p_spec = plastic_specular_probability(coat.transmittance(wo_l.z), specular_weight);
            if pick < p_spec {
                glossy(coat.alpha)
            } else {
                cosine(a, b)
            }
        }
    };
    if wo_l.z <= 0.0 || wi_l.z <= 0.0 {
        return None;
    }
    let (f, pdf) = eval_local(lobe, &wo_l, &wi_l);
    if pdf <= 0.0 {
        return None;
    }
    Some(BsdfSample {
        wi: frame.to_world(&wi_l),
        weight: f.map(|f| f * wi_l.z / pdf),
        pdf,
    })
}

#[cfg(test)]
#[path = "bsdf_tests.rs"]
mod tests;
