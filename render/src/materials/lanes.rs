//! The glossy materials on SIMD lanes in single precision, for the wavefront's glossy
//! lanes. Each material's part of the formula is in its own file, beside its
//! double-precision lobe (the reference the tests compare with):
//! [`super::conductor::lane_value`] (the specular lobe alone, tinted, Fresnel 1) and
//! [`super::plastic::lane_value`] (a dielectric's Fresnel factor and the coated
//! diffuse base) with [`super::plastic::lane_specular_probability`]. This kernel owns
//! what they share: packing, shading frames, the GGX terms and sampling, and the
//! selection per lane; each material enters it as its [`GlossyMaterial`] parameters.
//!
//! The lanes are the glossy paths of a round, packed densely ([`GlossyLanes::load`]):
//! a pass over them is a loop over blocks of [`W`] lanes without branches (every
//! material's value is computed and one is selected), so that the compiler
//! vectorises it; the coating's transmittance tables are the only scalar lookups, in
//! passes of their own between the SIMD passes. The passes are inlined into the
//! wavefront's SIMD clones (`#[inline(always)]`), which compile them for the CPU's
//! vector width. A new glossy material adds its value to [`eval_local`]'s selection.
//!
//! Directions: `wo` points to the viewer, `wi` to the light (unit, world space); `n`
//! is the shading normal on the side of `wo`.

use std::f32::consts::{FRAC_1_PI, PI};

use super::frame::unit_circle_f32;
use super::table::Table;
use super::{conductor, plastic};
use crate::lanes::{Lanes3, W, column, dot, frame, load, load3, padded, set_column, store, store3};

/// One glossy material as the lanes read it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct GlossyMaterial {
    /// GGX roughness.
    pub(super) alpha: f32,
    /// 1 for a plastic (a dielectric's Fresnel factor and a coated diffuse base), 0
    /// for a conductor (the specular lobe alone, tinted, Fresnel 1).
    pub(super) plastic: f32,
    /// The coating's relative IOR.
    pub(super) eta: f32,
    /// The plastic's diffuse factor `1 / (pi eta^2 (1 - R_internal))`.
    pub(super) diffuse_scale: f32,
    /// The specular lobe's probability weight before the transmittance factor.
    pub(super) specular_weight: f32,
}

/// The glossy lanes of one round and their per-lane arrays (reused round to round).
#[derive(Default)]
pub(crate) struct GlossyLanes {
    /// The wavefront lane of each glossy lane.
    pub(crate) lane: Vec<u32>,
    /// Each lane's material index (for its coating table).
    material: Vec<u32>,
    /// The shading frame: tangent, bitangent, normal.
    frame: [Lanes3; 3],
    wo_local: Lanes3,
    color: Lanes3,
    alpha: Vec<f32>,
    plastic: Vec<f32>,
    eta: Vec<f32>,
    diffuse_scale: Vec<f32>,
    specular_weight: Vec<f32>,
    /// The coating's transmittance towards the viewer (0 for conductors).
    t_o: Vec<f32>,
    /// Per query: the local incident direction and its transmittance.
    wi_local: Lanes3,
    t_i: Vec<f32>,
    /// Results: `f` (or the sample's weight `f cos / pdf`), the density, and (for
    /// samples) the world direction.
    pub(crate) f: Lanes3,
    pub(crate) pdf: Vec<f32>,
    pub(crate) wi: Lanes3,
}

/// Smith's masking for GGX, one direction of local cosine `c` (positive).
#[inline(always)]
fn smith_g1(c: f32, a2: f32) -> f32 {
    let c2 = c * c;
    let tan2 = (1.0 - c2).max(0.0) / c2;
    2.0 / (1.0 + (1.0 + a2 * tan2).sqrt())
}

/// The lobes of a block of lanes.
struct Lobes {
    color: [[f32; W]; 3],
    alpha: [f32; W],
    plastic: [f32; W],
    eta: [f32; W],
    diffuse_scale: [f32; W],
    p_spec: [f32; W],
    t_o: [f32; W],
}

impl Lobes {
    /// Lane `j`'s.
    #[inline(always)]
    fn lane(&self, j: usize) -> Lobe {
        Lobe {
            color: column(&self.color, j),
            alpha: self.alpha[j],
            plastic: self.plastic[j] != 0.0,
            eta: self.eta[j],
            diffuse_scale: self.diffuse_scale[j],
            p_spec: self.p_spec[j],
            t_o: self.t_o[j],
        }
    }
}

/// Lane values of one material and query.
struct Lobe {
    color: [f32; 3],
    alpha: f32,
    plastic: bool,
    eta: f32,
    diffuse_scale: f32,
    p_spec: f32,
    t_o: f32,
}

/// `f` (without the cosine) and the density of local directions `wo`, `wi` with the
/// incident transmittance `t_i`: the shared GGX terms, then each material's value,
/// selected per lane.
#[inline(always)]
fn eval_local(l: &Lobe, wo: [f32; 3], wi: [f32; 3], t_i: f32) -> ([f32; 3], f32) {
    let a2 = l.alpha * l.alpha;
    let sum = [wo[0] + wi[0], wo[1] + wi[1], wo[2] + wi[2]];
    let inv_len = 1.0 / dot(sum, sum).sqrt();
    let h = sum.map(|x| x * inv_len);
    let d = h[2] * h[2] * (a2 - 1.0) + 1.0;
    let distribution = a2 / (PI * d * d);
    let g = smith_g1(wo[2], a2) * smith_g1(wi[2], a2);
    let c = dot(wo, h).abs();
    let spec_f = distribution * g / (4.0 * wo[2] * wi[2]);
    let pdf_spec = distribution * h[2] / (4.0 * c);
    let diffuse = l.t_o * t_i * l.diffuse_scale;
    let coated = plastic::lane_value(l.color, spec_f, c, l.eta, diffuse);
    let tinted = conductor::lane_value(l.color, spec_f);
    let f = if l.plastic { coated } else { tinted };
    let pdf = l.p_spec * pdf_spec + (1.0 - l.p_spec) * wi[2] * FRAC_1_PI;
    if wo[2] > 0.0 && wi[2] > 0.0 {
        (f, pdf)
    } else {
        ([0.0; 3], 0.0)
    }
}

impl GlossyLanes {
    /// Packs the glossy lanes `lanes` of the wavefront: their view-facing normals `n`,
    /// ray directions `dir` (towards the surface), base colours and materials
    /// (`material_of`, indices into the prepared `table`).
    #[inline(always)]
    pub(crate) fn load(
        &mut self,
        lanes: &[u32],
        n: &Lanes3,
        dir: &Lanes3,
        color: &Lanes3,
        material_of: &[u32],
        table: &Table,
    ) {
        let count = lanes.len();
        let p = padded(count);
        self.lane.clear();
        self.lane.extend_from_slice(lanes);
        self.material.clear();
        self.material
            .extend(lanes.iter().map(|&i| material_of[i as usize]));
        for v in [&mut self.color, &mut self.wo_local, &mut self.wi_local]
            .into_iter()
            .chain(&mut self.frame)
            .chain([&mut self.f, &mut self.wi])
        {
            for c in v {
                c.clear();
                c.resize(p, 0.0);
            }
        }
        for v in [
            &mut self.alpha,
            &mut self.plastic,
            &mut self.eta,
            &mut self.diffuse_scale,
            &mut self.specular_weight,
            &mut self.t_o,
            &mut self.t_i,
            &mut self.pdf,
        ] {
            v.clear();
            v.resize(p, 0.0);
        }
        for (g, &i) in lanes.iter().enumerate() {
            let i = i as usize;
            for k in 0..3 {
                // The normal and the view direction, in the frame's last row and in the
                // local view direction until the frames are made.
                self.frame[2][k][g] = n[k][i];
                self.wo_local[k][g] = -dir[k][i];
                self.color[k][g] = color[k][i];
            }
            let m = table.lanes[material_of[i] as usize].unwrap_or_default();
            self.alpha[g] = m.alpha;
            self.plastic[g] = m.plastic;
            self.eta[g] = m.eta;
            self.diffuse_scale[g] = m.diffuse_scale;
            self.specular_weight[g] = m.specular_weight;
        }
        // The frames and the local view directions.
        for b in 0..p / W {
            let (nn, w) = (load3(&self.frame[2], b), load3(&self.wo_local, b));
            let (mut t, mut bt, mut local) = ([[0.0; W]; 3], [[0.0; W]; 3], [[0.0; W]; 3]);
            for j in 0..W {
                let nj = column(&nn, j);
                let (tj, bj) = frame(nj);
                let wj = column(&w, j);
                let l = [dot(wj, tj), dot(wj, bj), dot(wj, nj)];
                for k in 0..3 {
                    t[k][j] = tj[k];
                    bt[k][j] = bj[k];
                    local[k][j] = l[k];
                }
            }
            store3(&mut self.frame[0], b, t);
            store3(&mut self.frame[1], b, bt);
            store3(&mut self.wo_local, b, local);
        }
        // The view side's transmittance (scalar: table lookups).
        for g in 0..count {
            if let Some(coat) = &table.coatings[self.material[g] as usize] {
                self.t_o[g] = coat.transmittance(f64::from(self.wo_local[2][g])) as f32;
            }
        }
    }

    /// Number of glossy lanes.
    #[inline(always)]
    pub(crate) fn len(&self) -> usize {
        self.lane.len()
    }

    /// The incident directions' transmittances (scalar: table lookups).
    #[inline(always)]
    fn incident_transmittance(&mut self, table: &Table) {
        for g in 0..self.len() {
            self.t_i[g] = match &table.coatings[self.material[g] as usize] {
                Some(coat) => coat.transmittance(f64::from(self.wi_local[2][g])) as f32,
                None => 0.0,
            };
        }
    }

    /// The lobes of block `b` (whole blocks loaded at once, so that the passes index
    /// only fixed-size arrays and vectorise).
    #[inline(always)]
    fn lobes(&self, b: usize) -> Lobes {
        let (t_o, weight, is_plastic) = (
            load(&self.t_o, b),
            load(&self.specular_weight, b),
            load(&self.plastic, b),
        );
        let mut p_spec = [1.0; W];
        for j in 0..W {
            if is_plastic[j] != 0.0 {
                p_spec[j] = plastic::lane_specular_probability(t_o[j], weight[j]);
            }
        }
        Lobes {
            color: load3(&self.color, b),
            alpha: load(&self.alpha, b),
            plastic: is_plastic,
            eta: load(&self.eta, b),
            diffuse_scale: load(&self.diffuse_scale, b),
            p_spec,
            t_o,
        }
    }

    /// `f` and the density of incident world directions `wi` (one per glossy lane, in
    /// [`GlossyLanes::wi`]), into [`GlossyLanes::f`] and [`GlossyLanes::pdf`].
    #[inline(always)]
    pub(crate) fn eval(&mut self, table: &Table) {
        let blocks = self.len().div_ceil(W);
        for b in 0..blocks {
            let (t, bt, nn, wi) = (
                load3(&self.frame[0], b),
                load3(&self.frame[1], b),
                load3(&self.frame[2], b),
                load3(&self.wi, b),
            );
            let mut local = [[0.0; W]; 3];
            for j in 0..W {
                let w = column(&wi, j);
                let l = [
                    dot(w, column(&t, j)),
                    dot(w, column(&bt, j)),
                    dot(w, column(&nn, j)),
                ];
                set_column(&mut local, j, l);
            }
            store3(&mut self.wi_local, b, local);
        }
        self.incident_transmittance(table);
        for b in 0..blocks {
            let (wo, wi, t_i) = (
                load3(&self.wo_local, b),
                load3(&self.wi_local, b),
                load(&self.t_i, b),
            );
            let (mut f, mut pdf) = ([[0.0; W]; 3], [0.0; W]);
            let lobes = self.lobes(b);
            for j in 0..W {
                let (fj, pj) = eval_local(&lobes.lane(j), column(&wo, j), column(&wi, j), t_i[j]);
                for k in 0..3 {
                    f[k][j] = fj[k];
                }
                pdf[j] = pj;
            }
            store3(&mut self.f, b, f);
            store(&mut self.pdf, b, pdf);
        }
    }

    /// Samples an incident direction per glossy lane from its numbers `u` (the lobe
    /// pick, then two for the direction; indexed by glossy lane): the world direction
    /// into [`GlossyLanes::wi`], the weight `f cos / pdf` into [`GlossyLanes::f`] and
    /// the density into [`GlossyLanes::pdf`] (0 where no direction was sampled).
    #[inline(always)]
    pub(crate) fn sample(&mut self, u: [&[f32]; 3], table: &Table) {
        let blocks = self.len().div_ceil(W);
        for b in 0..blocks {
            let (wo, pick, u1, u2) = (
                load3(&self.wo_local, b),
                load(u[0], b),
                load(u[1], b),
                load(u[2], b),
            );
            let mut local = [[0.0; W]; 3];
            let lobes = self.lobes(b);
            for j in 0..W {
                let l = lobes.lane(j);
                let (a, v) = (u1[j], u2[j]);
                let (sin_phi, cos_phi) = unit_circle_f32(v);
                // GGX half vector, density D(h) cos(theta_h), and its reflection.
                let tan2 = l.alpha * l.alpha * a / (1.0 - a).max(1e-12);
                let cos_h = 1.0 / (1.0 + tan2).sqrt();
                let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
                let h = [sin_h * cos_phi, sin_h * sin_phi, cos_h];
                let woj = column(&wo, j);
                let twice = 2.0 * dot(woj, h);
                let reflected = [0, 1, 2].map(|k| h[k] * twice - woj[k]);
                // Cosine-weighted.
                let r = a.sqrt();
                let cosine = [r * cos_phi, r * sin_phi, (1.0 - a).max(0.0).sqrt()];
                let w = if pick[j] < l.p_spec {
                    reflected
                } else {
                    cosine
                };
                for k in 0..3 {
                    local[k][j] = w[k];
                }
            }
            store3(&mut self.wi_local, b, local);
        }
        self.incident_transmittance(table);
        for b in 0..blocks {
            let (t, bt, nn) = (
                load3(&self.frame[0], b),
                load3(&self.frame[1], b),
                load3(&self.frame[2], b),
            );
            let (wo, wi, t_i) = (
                load3(&self.wo_local, b),
                load3(&self.wi_local, b),
                load(&self.t_i, b),
            );
            let (mut weight, mut pdf, mut world) = ([[0.0; W]; 3], [0.0; W], [[0.0; W]; 3]);
            let lobes = self.lobes(b);
            for j in 0..W {
                let l = column(&wi, j);
                let (f, p) = eval_local(&lobes.lane(j), column(&wo, j), l, t_i[j]);
                let ok = p > 0.0 && wo[2][j] > 0.0 && l[2] > 0.0;
                let scale = l[2] / p;
                for k in 0..3 {
                    weight[k][j] = if ok { f[k] * scale } else { 0.0 };
                    world[k][j] = t[k][j] * l[0] + bt[k][j] * l[1] + nn[k][j] * l[2];
                }
                pdf[j] = if ok { p } else { 0.0 };
            }
            store3(&mut self.f, b, weight);
            store(&mut self.pdf, b, pdf);
            store3(&mut self.wi, b, world);
        }
    }
}

#[cfg(test)]
#[path = "lanes_tests.rs"]
mod tests;
