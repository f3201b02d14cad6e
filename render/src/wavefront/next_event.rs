//! Next-event estimation on the wavefront's lanes: each lane's light sample, the
//! light's geometry, the BSDF value (Lambertian lanes in one pass, glossy lanes on
//! their own), and the shadow rays packed for one batch.

use std::f32::consts::FRAC_1_PI;

use super::{Wavefront, offset_scale};
use crate::context::Context;
use crate::lanes::{
    W, at, column, dot, lanes, lanes_mut, load, load3, padded, resize3, set, store, store3, sub,
};
use crate::lights::{EmitterRecord, point_on};

impl Wavefront {
    /// Next-event estimation: a light sample per lane, the shading normal turned to
    /// the viewer, the light's geometry, the BSDF value (Lambertian on lanes, glossy
    /// lanes by their own passes) and the shadow ray with the contribution it carries.
    #[inline(always)]
    pub(super) fn next_event(&mut self, ctx: &Context) {
        self.face_viewer();
        self.pack_glossy(ctx);
        if !self.pick_emitters(ctx) {
            return;
        }
        let pdf_area = ctx.lights.pdf_area() as f32;
        self.lambertian_shadows(pdf_area);
        self.glossy_shadows(ctx, pdf_area);
        self.pack_shadow_rays();
    }

    /// The view-facing shading normal of every lane.
    #[inline(always)]
    fn face_viewer(&mut self) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        resize3(&mut self.normal, padded(n));
        for b in 0..blocks {
            let (ns, dir) = (load3(&s.shading_normal, b), load3(&self.dir, b));
            let mut out = [[0.0; W]; 3];
            for j in 0..W {
                let ns = [ns[0][j], ns[1][j], ns[2][j]];
                let wo = [-dir[0][j], -dir[1][j], -dir[2][j]];
                let flip = dot(ns, wo) < 0.0;
                for k in 0..3 {
                    out[k][j] = if flip { -ns[k] } else { ns[k] };
                }
            }
            store3(&mut self.normal, b, out);
        }
    }

    /// The live glossy lanes, packed for their BSDF's passes.
    #[inline(always)]
    fn pack_glossy(&mut self, ctx: &Context) {
        let s = &self.surface;
        self.glossy_live.clear();
        self.glossy_live
            .extend(s.glossy.iter().filter(|&&i| self.alive[i as usize]));
        self.glossy.load(
            &self.glossy_live,
            &self.normal,
            &self.dir,
            &s.color,
            &s.material,
            &ctx.materials,
        );
    }

    /// The emitter of each lane's light sample, by area, and its record; false when
    /// the scene has no lights (then no lane casts a shadow ray).
    #[inline(always)]
    fn pick_emitters(&mut self, ctx: &Context) -> bool {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        self.has_shadow.clear();
        self.has_shadow.resize(padded(n), false);
        if ctx.lights.is_empty() {
            return false;
        }
        let which = &self.numbers.light[0];
        self.has_shadow[..n].copy_from_slice(&self.alive[..n]);
        let emitter = &mut self.emitter;
        emitter.clear();
        emitter.resize(padded(n), 0);
        if ctx.lights.len() <= 64 {
            for b in 0..blocks {
                let k = ctx.lights.pick_by_count(load(which, b));
                emitter[b * W..b * W + W].copy_from_slice(&k);
            }
        } else {
            for (e, u) in emitter.iter_mut().zip(&which[..n]) {
                *e = ctx.lights.pick(*u) as u32;
            }
        }
        // Each lane's emitter record (scalar: indexed loads), so that the pass below
        // runs without bounds checks.
        let records = ctx.lights.records();
        self.emitter_records.clear();
        self.emitter_records.extend(
            emitter
                .iter()
                .map(|k| records[(*k as usize).min(records.len() - 1)]),
        );
        true
    }

    /// Light geometry, the Lambertian BSDF, the shadow ray and its contribution, all
    /// in one pass over the lanes (glossy lanes are overwritten by
    /// [`Wavefront::glossy_shadows`]).
    #[inline(always)]
    fn lambertian_shadows(&mut self, pdf_area: f32) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        let [_, u0, u1] = &self.numbers.light;
        for v in [
            &mut self.carried,
            &mut self.shadow_origin,
            &mut self.shadow_dir,
        ] {
            resize3(v, padded(n));
        }
        self.nee_mask.resize(padded(n), 0.0);
        for b in 0..blocks {
            let (p, ng, nn) = (
                load3(&s.position, b),
                load3(&s.geometric_normal, b),
                load3(&self.normal, b),
            );
            let (color, beta) = (load3(&s.color, b), load3(&self.beta, b));
            let (v, w) = (load(u0, b), load(u1, b));
            let rec: &[EmitterRecord; W] = self.emitter_records[b * W..b * W + W]
                .try_into()
                .expect("a block");
            let (mut o, mut d, mut c, mut mask) =
                ([[0.0; W]; 3], [[0.0; W]; 3], [[0.0; W]; 3], [0.0; W]);
            for j in 0..W {
                let (pj, nj) = (column(&p, j), column(&nn, j));
                let light = EmitterPoint::new(&rec[j], v[j], w[j]);
                let g = LightGeometry::new(pj, nj, &light);
                let (f, pdf) = if g.cos_surface <= 0.0 {
                    ([0.0; 3], 0.0)
                } else {
                    (
                        column(&color, j).map(|c| c * FRAC_1_PI),
                        g.cos_surface * FRAC_1_PI,
                    )
                };
                let nee = g.shadow(
                    pj,
                    column(&ng, j),
                    &light,
                    pdf_area,
                    column(&beta, j),
                    f,
                    pdf,
                );
                for k in 0..3 {
                    o[k][j] = nee.origin[k];
                    d[k][j] = nee.direction[k];
                    c[k][j] = nee.carried[k];
                }
                mask[j] = if nee.valid { 1.0 } else { 0.0 };
            }
            store3(&mut self.shadow_origin, b, o);
            store3(&mut self.shadow_dir, b, d);
            store3(&mut self.carried, b, c);
            store(&mut self.nee_mask, b, mask);
        }
    }

    /// The glossy lanes: their BSDF on the glossy lanes' own passes, then the shadow
    /// ray with it.
    #[inline(always)]
    fn glossy_shadows(&mut self, ctx: &Context, pdf_area: f32) {
        let s = &self.surface;
        let [_, u0, u1] = &self.numbers.light;
        let g = &mut self.glossy;
        if g.len() > 0 {
            let records = &self.emitter_records;
            let (position, normal) = (lanes(&s.position), lanes(&self.normal));
            let lights = &mut self.glossy_lights;
            lights.clear();
            for (gi, &i) in g.lane.iter().enumerate() {
                let i = i as usize;
                let light = EmitterPoint::new(&records[i], u0[i], u1[i]);
                let geometry = LightGeometry::new(at(&position, i), at(&normal, i), &light);
                set(&mut lanes_mut(&mut g.wi), gi, geometry.wi);
                lights.push((light, geometry));
            }
            g.eval(&ctx.materials);
            let (geometric_normal, beta) = (lanes(&s.geometric_normal), lanes(&self.beta));
            let (mut o, mut d, mut c) = (
                lanes_mut(&mut self.shadow_origin),
                lanes_mut(&mut self.shadow_dir),
                lanes_mut(&mut self.carried),
            );
            for (gi, (&i, (light, geometry))) in g.lane.iter().zip(lights.iter()).enumerate() {
                let i = i as usize;
                let p = at(&position, i);
                let f = [g.f[0][gi], g.f[1][gi], g.f[2][gi]];
                let nee = geometry.shadow(
                    p,
                    at(&geometric_normal, i),
                    light,
                    pdf_area,
                    at(&beta, i),
                    f,
                    g.pdf[gi],
                );
                set(&mut o, i, nee.origin);
                set(&mut d, i, nee.direction);
                set(&mut c, i, nee.carried);
                self.nee_mask[i] = if nee.valid { 1.0 } else { 0.0 };
            }
        }
    }

    /// Shadow rays where both cosines are positive and the BSDF is not zero, packed
    /// in one pass: every lane is written at the next free place, which advances
    /// only past the lanes that cast (no branch on their random pattern).
    #[inline(always)]
    fn pack_shadow_rays(&mut self) {
        let n = self.slot.len();
        let (has_shadow, mask) = (&self.has_shadow[..n], &self.nee_mask[..n]);
        self.shadow_lane.resize(n, 0);
        for c in self.cast_origin.iter_mut().chain(&mut self.cast_dir) {
            c.resize(n, 0.0);
        }
        let (from_o, from_d) = (lanes(&self.shadow_origin), lanes(&self.shadow_dir));
        let (mut to_o, mut to_d) = (
            lanes_mut(&mut self.cast_origin),
            lanes_mut(&mut self.cast_dir),
        );
        let mut cast = 0;
        for i in 0..n {
            self.shadow_lane[cast] = i as u32;
            set(&mut to_o, cast, at(&from_o, i));
            set(&mut to_d, cast, at(&from_d, i));
            cast += usize::from(has_shadow[i] && mask[i] != 0.0);
        }
        self.shadow_lane.truncate(cast);
        for c in self.cast_origin.iter_mut().chain(&mut self.cast_dir) {
            c.truncate(cast);
        }
    }
}

/// A point on an emitter.
pub(super) struct EmitterPoint {
    point: [f32; 3],
    normal: [f32; 3],
    radiance: [f32; 3],
}

impl EmitterPoint {
    /// The point of numbers `v`, `w` on the emitter of record `r`.
    #[inline(always)]
    fn new(r: &EmitterRecord, v: f32, w: f32) -> Self {
        EmitterPoint {
            point: point_on(r.corner, r.edge1, r.edge2, v, w),
            normal: r.normal,
            radiance: r.radiance,
        }
    }
}

/// From a surface point to a point on an emitter.
pub(super) struct LightGeometry {
    /// Unit direction to the light.
    wi: [f32; 3],
    /// Squared distance to the light.
    distance2: f32,
    /// Cosines at the surface (shading normal) and at the emitter.
    cos_surface: f32,
    cos_light: f32,
}

/// A next-event shadow ray and the contribution it carries if unblocked.
struct ShadowRay {
    origin: [f32; 3],
    direction: [f32; 3],
    carried: [f32; 3],
    /// Both cosines positive and the BSDF not zero.
    valid: bool,
}

impl LightGeometry {
    #[inline(always)]
    fn new(p: [f32; 3], n: [f32; 3], light: &EmitterPoint) -> Self {
        let to = sub(light.point, p);
        let distance2 = dot(to, to);
        let inv_d = 1.0 / distance2.sqrt();
        let wi = to.map(|x| x * inv_d);
        LightGeometry {
            wi,
            distance2,
            cos_surface: dot(n, wi),
            cos_light: -dot(light.normal, wi),
        }
    }

    /// The shadow ray from `p` (geometric normal `ng`) for BSDF value `f` and density
    /// `pdf_bsdf`, weighted by the power heuristic against light sampling (of solid
    /// angle density `pdf_area d^2 / cos_light`).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn shadow(
        &self,
        p: [f32; 3],
        ng: [f32; 3],
        light: &EmitterPoint,
        pdf_area: f32,
        beta: [f32; 3],
        f: [f32; 3],
        pdf_bsdf: f32,
    ) -> ShadowRay {
        let side = if dot(ng, self.wi) < 0.0 {
            ng.map(|x| -x)
        } else {
            ng
        };
        let scale = offset_scale(p);
        let origin = [0, 1, 2].map(|k| p[k] + side[k] * scale);
        // The light's density is positive wherever the ray is valid.
        let inv_pdf_light = self.cos_light / (pdf_area * self.distance2);
        let bsdf_over_light = pdf_bsdf * inv_pdf_light;
        let w = 1.0 / (1.0 + bsdf_over_light * bsdf_over_light);
        let scale = self.cos_surface * inv_pdf_light * w;
        ShadowRay {
            origin,
            direction: sub(light.point, origin),
            carried: [0, 1, 2].map(|k| beta[k] * f[k] * light.radiance[k] * scale),
            valid: self.cos_surface > 0.0
                && self.cos_light > 0.0
                && (f[0] > 0.0 || f[1] > 0.0 || f[2] > 0.0),
        }
    }
}
