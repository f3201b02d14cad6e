//! A wavefront of camera paths in structure-of-arrays form, and the passes of one
//! round: intersect every live path's ray in one batch, gather the surface points,
//! shade (emission, next-event estimation, BSDF sampling, Russian roulette), and test
//! all shadow rays in a second batch.
//!
//! Shading runs as passes over lanes (one lane per path) instead of one path at a
//! time: the per-lane arithmetic of Lambertian surfaces, light geometry, MIS weights,
//! throughput and ray set-up are straight loops over single-precision arrays (the
//! precision of the rays Embree traces) that the compiler turns into SIMD code,
//! compiled for AVX-512 and AVX2 besides the baseline and picked at run time
//! (`multiversion`). Glossy lanes are packed for the glossy BSDFs' own lane passes
//! (`glossy_lanes`); lookups (surface records, textures, emitters, the environment)
//! stay scalar. The lanes use IEEE operations only (no fused multiply-adds, no approximate
//! reciprocals), so the SIMD clones give the baseline build's bits, and each lane's
//! numbers depend on its own path only: the image is the same for any thread count.
//!
//! Every live path is at the same vertex and sampler dimension in a round (they all
//! draw the same numbers per vertex), so the round's numbers are drawn for all lanes in
//! one pass ([`SamplerLanes`]).
//!
//! Shading is two-sided: the shading normal is turned towards the viewer, and rays
//! leave on the geometric side of the direction they take (an origin offset that grows
//! with the coordinates' magnitude).

use std::f32::consts::FRAC_1_PI;
use std::ops::Range;

use crate::accel::{Hit, RayCaster, RayLanes, Traversal};
use crate::bsdf;
use crate::camera::RayGenerator;
use crate::context::{Context, environment_radiance};
use crate::glossy_lanes::GlossyLanes;
use crate::lanes::{
    Lanes3, W, at, column, dot, frame, lanes, lanes_mut, load, load3, padded, resize3, set, store,
    store3, sub,
};
use crate::lights::{EmitterRecord, point_on};
use crate::sampler::SamplerLanes;
use crate::scene::Bsdf;
use crate::trace::{TriangleShading, ray_point, single};

/// Paths traced together in one wavefront (about 1 MB of lane arrays).
pub(crate) const PATHS_PER_WAVEFRONT: u32 = 2048;

/// A wavefront's paths and the per-round arrays, kept per worker and reused for every
/// wavefront: allocating these per wavefront went to the kernel's page faults (6 % of a
/// Cornell render).
#[derive(Default)]
pub(crate) struct Wavefront {
    // Path state, one lane per live path.
    /// Where each path's radiance goes in [`Wavefront::radiance`].
    slot: Vec<u32>,
    samplers: SamplerLanes,
    /// Radiance gathered so far.
    sum: Lanes3,
    /// Throughput.
    beta: Lanes3,
    /// Solid-angle density of the BSDF sample that made the ray (unused for camera rays).
    prev_pdf: Vec<f32>,
    /// The ray to trace next: its origin and (unit) direction.
    origin: Lanes3,
    dir: Lanes3,
    alive: Vec<bool>,
    /// Each path's radiance, by slot, once the wavefront is traced.
    pub(crate) radiance: Vec<[f32; 3]>,
    // One round's arrays.
    hits: Vec<Option<Hit>>,
    numbers: RoundNumbers,
    surface: Surfaces,
    /// The view-facing shading normal.
    normal: Lanes3,
    /// The emitter each lane's light sample is on, and its record.
    emitter: Vec<u32>,
    emitter_records: Vec<EmitterRecord>,
    /// Next-event estimation: whether the lane samples a light, then the shadow ray,
    /// the contribution it carries, and whether it is cast (1) or not (0).
    has_shadow: Vec<bool>,
    shadow_origin: Lanes3,
    shadow_dir: Lanes3,
    carried: Lanes3,
    nee_mask: Vec<f32>,
    /// BSDF sampling: the direction, weight and density, whether it gave one.
    wi: Lanes3,
    weight: Lanes3,
    pdf: Vec<f32>,
    sampled: Vec<bool>,
    /// Scratch: ray origins off the surface (swapped with `origin` once computed, as
    /// `wi` with `dir` and `pdf` with `prev_pdf`), the camera paths' pixel offsets and
    /// columns, roulette's verdicts.
    origin_scratch: Lanes3,
    pixel_offset: [Vec<f32>; 2],
    pixel_u: Vec<f64>,
    survives: Vec<f32>,
    /// The live glossy lanes of a round, their BSDF's lanes and their numbers.
    glossy_live: Vec<u32>,
    glossy: GlossyLanes,
    glossy_numbers: [Vec<f32>; 3],
    /// The glossy lanes' light samples, kept from their BSDF's direction to their
    /// shadow ray.
    glossy_lights: Vec<(EmitterPoint, LightGeometry)>,
    /// The shadow rays cast (origins and directions, packed), the lane each belongs
    /// to, and whether it was blocked.
    cast_origin: Lanes3,
    cast_dir: Lanes3,
    shadow_lane: Vec<u32>,
    occluded: Vec<bool>,
    /// The lanes that live on after a round, from its first dead one on.
    keep: Vec<u32>,
}

/// The surface points of a round's hits, by lane (stale on misses and past the last
/// lane: those lanes are dead, and every pass leaves their results unused).
#[derive(Default)]
struct Surfaces {
    hit: Vec<bool>,
    /// The hit's ray parameter (0 on misses).
    t: Vec<f32>,
    position: Lanes3,
    geometric_normal: Lanes3,
    shading_normal: Lanes3,
    /// Base colour.
    color: Lanes3,
    material: Vec<u32>,
    emissive: Vec<bool>,
    primitive: Vec<u32>,
    uv: Vec<[f32; 2]>,
    /// The lanes whose BSDF is not Lambertian (scalar BSDF code).
    glossy: Vec<u32>,
}

/// The numbers of one vertex of every path, by lane.
#[derive(Default)]
struct RoundNumbers {
    /// The light sample: which emitter, then a point on it.
    light: [Vec<f32>; 3],
    /// The BSDF sample: the lobe, then a direction.
    bsdf: [Vec<f32>; 3],
    /// Russian roulette's (when it applies).
    roulette: Vec<f32>,
}

impl RoundNumbers {
    /// Draws every lane's numbers from sampler dimension `d` on (zeros past the last
    /// lane, to whole blocks).
    fn draw(&mut self, samplers: &SamplerLanes, d: u32, roulette: bool) {
        let [which, l0, l1] = &mut self.light;
        samplers.draw_1d(d, which);
        samplers.draw_2d(d + 1, l0, l1);
        let [pick, b0, b1] = &mut self.bsdf;
        samplers.draw_1d(d + 3, pick);
        samplers.draw_2d(d + 4, b0, b1);
        if roulette {
            samplers.draw_1d(d + 6, &mut self.roulette);
        }
        let n = padded(samplers.len());
        for v in self.light.iter_mut().chain(&mut self.bsdf) {
            v.resize(n, 0.0);
        }
        self.roulette.resize(n, 0.0);
    }
}

/// The power heuristic's weight `a^2 / (a^2 + b^2)` of densities `a` and `b`, as
/// `1 / (1 + (b/a)^2)`: squares of single-precision densities overflow where the ratio
/// does not (0 where `a` is 0).
#[inline(always)]
fn power_heuristic(a: f32, b: f32) -> f32 {
    if a > 0.0 {
        let b_over_a = b / a;
        1.0 / (1.0 + b_over_a * b_over_a)
    } else {
        0.0
    }
}

/// The scale of a ray origin's offset off a surface at `p`.
#[inline(always)]
fn offset_scale(p: [f32; 3]) -> f32 {
    1e-4 * (1.0 + p[0].abs().max(p[1].abs()).max(p[2].abs()))
}

/// Keeps the first `start` elements of `v`, then those at the indices `keep`
/// (ascending, from `start` on), in order.
fn compact<T: Copy>(v: &mut Vec<T>, start: usize, keep: &[u32]) {
    for (to, &from) in keep.iter().enumerate() {
        v[start + to] = v[from as usize];
    }
    v.truncate(start + keep.len());
}

impl Wavefront {
    /// The path state's per-channel arrays: radiance, throughput, ray origin and
    /// direction.
    fn path_channels(&mut self) -> [&mut Lanes3; 4] {
        [
            &mut self.sum,
            &mut self.beta,
            &mut self.origin,
            &mut self.dir,
        ]
    }

    /// Removes all paths.
    #[inline(always)]
    fn clear(&mut self) {
        self.slot.clear();
        self.samplers.clear();
        for c in self.path_channels().into_iter().flatten() {
            c.clear();
        }
        self.prev_pdf.clear();
        self.alive.clear();
    }

    /// Adds the camera paths of pixels `pixels` of row `row`, `spp` samples each, in
    /// that order (each path's radiance then goes to [`Wavefront::radiance`] at its
    /// position): the samplers, the pixel positions they draw, and the unit rays through
    /// them, on lanes.
    #[inline(always)]
    fn push_pixels(
        &mut self,
        camera: &RayGenerator,
        seed: u64,
        row: u32,
        pixels: Range<u32>,
        spp: u32,
    ) {
        let start = self.slot.len();
        let [dx, dy] = &mut self.pixel_offset;
        dx.clear();
        dy.clear();
        self.pixel_u.clear();
        for u in pixels {
            self.samplers.push_pixel(seed, (u, row), spp, dx, dy);
            self.pixel_u
                .extend(std::iter::repeat_n(f64::from(u), spp as usize));
        }
        let added = dx.len();
        let y = f64::from(row) - 0.5;
        let (origin, n_dir) = (camera.origin, start + added);
        for (k, o) in origin.iter().enumerate() {
            self.dir[k].resize(n_dir, 0.0);
            self.origin[k].resize(n_dir, *o);
            self.sum[k].resize(n_dir, 0.0);
            self.beta[k].resize(n_dir, 1.0);
        }
        // Zipped slices, no indices: the loop runs on SIMD lanes.
        let [dir_x, dir_y, dir_z] = &mut self.dir;
        let dirs = dir_x[start..]
            .iter_mut()
            .zip(&mut dir_y[start..])
            .zip(&mut dir_z[start..]);
        let offsets = self.pixel_u.iter().zip(dx.iter()).zip(dy.iter());
        for (((x, y_), z), ((u, dx), dy)) in dirs.zip(offsets) {
            [*x, *y_, *z] = camera.unit_direction(u - 0.5 + f64::from(*dx), y + f64::from(*dy));
        }
        self.slot.extend(start as u32..n_dir as u32);
        self.prev_pdf.resize(n_dir, 0.0);
        self.alive.resize(n_dir, true);
    }

    /// Traces the camera paths of pixels `pixels` of row `row`, the settings' samples
    /// per pixel each, to the end: their radiance is then in [`Wavefront::radiance`],
    /// a pixel's samples side by side, pixel after pixel.
    pub(crate) fn trace_pixels(
        &mut self,
        ctx: &Context,
        camera: &RayGenerator,
        row: u32,
        pixels: Range<u32>,
    ) {
        trace(self, ctx, camera, row, pixels);
    }

    /// The rounds, inlined into the SIMD clones of [`trace`].
    #[inline(always)]
    fn trace_rounds(&mut self, ctx: &Context) {
        self.radiance.clear();
        self.radiance.resize(self.slot.len(), [0.0; 3]);
        // The first round's rays are camera rays, a pixel's samples side by side.
        let mut traversal = Traversal::FastCoherent;
        let mut vertex = 1;
        let mut dimension = 2;
        while !self.slot.is_empty() {
            let n = self.slot.len();
            resize3(&mut self.beta, padded(n));
            resize3(&mut self.origin, padded(n));
            resize3(&mut self.dir, padded(n));
            self.hits.clear();
            self.hits.resize(n, None);
            ctx.caster
                .intersect_lanes(rays(&self.origin, &self.dir, n), &mut self.hits, traversal);
            traversal = Traversal::Fast;
            let last = vertex >= ctx.settings.max_depth;
            self.gather(ctx, !last);
            self.emission(ctx, vertex == 1);
            if last {
                // The last vertex only adds emission.
                self.alive.fill(false);
            } else {
                let roulette = vertex + 1 > ctx.settings.rr_depth;
                self.numbers.draw(&self.samplers, dimension, roulette);
                dimension += if roulette { 7 } else { 6 };
                self.next_event(ctx);
                self.sample_bsdf(ctx);
                self.advance(roulette);
                self.test_shadows(ctx);
            }
            vertex += 1;
            self.retire();
        }
    }

    /// The surface point and base colour of every lane's hit (scalar: table lookups).
    /// The triangle records and texels are mostly cache misses on large scenes, so each
    /// hit's triangle is prefetched `AHEAD` hits before its surface point is computed,
    /// and its texels when the surface point is known, one pass before the colour is
    /// read.
    #[inline(always)]
    fn gather(&mut self, ctx: &Context, with_color: bool) {
        const AHEAD: usize = 16;
        let n = self.slot.len();
        let s = &mut self.surface;
        s.hit.clear();
        s.hit.resize(n, false);
        s.material.resize(n, 0);
        s.emissive.resize(n, false);
        s.primitive.resize(n, 0);
        s.uv.resize(n, [0.0; 2]);
        for v in [
            &mut s.position,
            &mut s.geometric_normal,
            &mut s.shading_normal,
            &mut s.color,
        ] {
            resize3(v, padded(n));
        }
        let hits = &self.hits[..n];
        for hit in hits.iter().take(AHEAD).flatten() {
            ctx.surfaces.prefetch(hit.primitive);
        }
        let (mut geometric_normal, mut shading_normal) = (
            lanes_mut(&mut s.geometric_normal),
            lanes_mut(&mut s.shading_normal),
        );
        let (is_hit, material, emissive, primitive, uv) = (
            &mut s.hit[..n],
            &mut s.material[..n],
            &mut s.emissive[..n],
            &mut s.primitive[..n],
            &mut s.uv[..n],
        );
        let t = &mut s.t;
        t.clear();
        t.resize(padded(n), 0.0);
        for i in 0..n {
            if let Some(Some(ahead)) = hits.get(i + AHEAD) {
                ctx.surfaces.prefetch(ahead.primitive);
            }
            let Some(hit) = &hits[i] else {
                continue;
            };
            let sp = TriangleShading::of_hit(&ctx.surfaces, hit);
            if with_color {
                ctx.scene.materials[sp.material as usize]
                    .prefetch_color(&ctx.scene.textures, sp.uv);
            }
            is_hit[i] = true;
            t[i] = hit.t;
            set(&mut geometric_normal, i, single(sp.geometric_normal));
            set(&mut shading_normal, i, single(sp.shading_normal));
            material[i] = sp.material;
            emissive[i] = sp.emissive;
            primitive[i] = hit.primitive;
            uv[i] = sp.uv;
        }
        // The positions on lanes (0 along the ray where it missed).
        for b in 0..n.div_ceil(W) {
            let (o, d, t) = (load3(&self.origin, b), load3(&self.dir, b), load(t, b));
            let mut p = [[0.0; W]; 3];
            for k in 0..3 {
                for j in 0..W {
                    p[k][j] = ray_point(o[k][j], d[k][j], t[j]);
                }
            }
            store3(&mut s.position, b, p);
        }
        s.glossy.clear();
        if !with_color {
            return;
        }
        let mut color = lanes_mut(&mut s.color);
        for (i, (&hit, uv)) in s.hit[..n].iter().zip(&s.uv).enumerate() {
            if !hit {
                continue;
            }
            let material = &ctx.scene.materials[s.material[i] as usize];
            set(&mut color, i, material.color_at(&ctx.scene.textures, *uv));
            if material.bsdf != Bsdf::Diffuse {
                s.glossy.push(i as u32);
            }
        }
    }

    /// Misses gather the environment and end; hits on emitters gather their emission,
    /// weighted against light sampling unless the ray is a camera ray (scalar: few
    /// lanes, table lookups).
    #[inline(always)]
    fn emission(&mut self, ctx: &Context, camera_rays: bool) {
        let s = &self.surface;
        let n = self.slot.len();
        let (beta, dir, origin) = (lanes(&self.beta), lanes(&self.dir), lanes(&self.origin));
        let (position, geometric_normal) = (lanes(&s.position), lanes(&s.geometric_normal));
        let mut sum = lanes_mut(&mut self.sum);
        let (alive, prev_pdf) = (&mut self.alive[..n], &self.prev_pdf[..n]);
        for i in 0..n {
            if s.hit[i] && !s.emissive[i] {
                continue;
            }
            let (beta, dir) = (at(&beta, i), at(&dir, i));
            if !s.hit[i] {
                let env = environment_radiance(ctx.scene, &dir.map(f64::from).into());
                gather(&mut sum, i, beta, env, 1.0);
                alive[i] = false;
                continue;
            }
            let (p, ng) = (at(&position, i), at(&geometric_normal, i));
            let cos = dot(ng, dir.map(|x| -x));
            if cos > 0.0 {
                let w = if camera_rays {
                    1.0
                } else {
                    let d = sub(p, at(&origin, i));
                    let pdf_light = ctx.lights.pdf_area() as f32 * dot(d, d) / cos;
                    power_heuristic(prev_pdf[i], pdf_light)
                };
                let e = ctx.scene.emission_of[s.primitive[i] as usize];
                gather(&mut sum, i, beta, e, w);
            }
        }
    }

    /// Next-event estimation: a light sample per lane, the shading normal turned to
    /// the viewer, the light's geometry, the BSDF value (Lambertian on lanes, glossy
    /// lanes by the scalar code) and the shadow ray with the contribution it carries.
    #[inline(always)]
    fn next_event(&mut self, ctx: &Context) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        resize3(&mut self.normal, padded(n));
        // The view-facing shading normal.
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
        // The live glossy lanes, packed for their BSDF's passes.
        self.glossy_live.clear();
        self.glossy_live
            .extend(s.glossy.iter().filter(|&&i| self.alive[i as usize]));
        self.glossy.load(
            &self.glossy_live,
            &self.normal,
            &self.dir,
            &s.color,
            &s.material,
            &ctx.glossy_materials,
            &ctx.coatings,
        );
        // The emitter of each light sample, by area.
        self.has_shadow.clear();
        self.has_shadow.resize(padded(n), false);
        if ctx.lights.is_empty() {
            return;
        }
        let [which, u0, u1] = &self.numbers.light;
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
        let pdf_area = ctx.lights.pdf_area() as f32;
        // Light geometry, the Lambertian BSDF, the shadow ray and its contribution, all
        // in one pass over the lanes.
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
        // Glossy lanes again: their BSDF on the glossy lanes' own passes, then the
        // shadow ray with it.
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
            g.eval(&ctx.coatings);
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
        // Shadow rays where both cosines are positive and the BSDF is not zero, packed
        // in one pass: every lane is written at the next free place, which advances
        // only past the lanes that cast (no branch on their random pattern).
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

    /// BSDF sampling: cosine-weighted directions on Lambertian lanes, the scalar code
    /// on glossy lanes.
    #[inline(always)]
    fn sample_bsdf(&mut self, ctx: &Context) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        let [pick, u1, u2] = &self.numbers.bsdf;
        for v in [&mut self.wi, &mut self.weight] {
            resize3(v, padded(n));
        }
        self.pdf.resize(padded(n), 0.0);
        for b in 0..blocks {
            let (nn, color) = (load3(&self.normal, b), load3(&s.color, b));
            let (a, azimuth) = (load(u1, b), load(u2, b));
            let (mut wi, mut pdf) = ([[0.0; W]; 3], [0.0; W]);
            for j in 0..W {
                let nj = [nn[0][j], nn[1][j], nn[2][j]];
                let (t, bt) = frame(nj);
                let (r, (sin, cos)) = (a[j].sqrt(), bsdf::unit_circle_f32(azimuth[j]));
                let l = [r * cos, r * sin, (1.0 - a[j]).max(0.0).sqrt()];
                pdf[j] = l[2] * FRAC_1_PI;
                for k in 0..3 {
                    wi[k][j] = t[k] * l[0] + bt[k] * l[1] + nj[k] * l[2];
                }
            }
            store3(&mut self.wi, b, wi);
            store3(&mut self.weight, b, color);
            store(&mut self.pdf, b, pdf);
        }
        self.sampled.clear();
        self.sampled.extend(self.pdf[..n].iter().map(|p| *p > 0.0));
        let g = &mut self.glossy;
        if g.len() > 0 {
            let u = &mut self.glossy_numbers;
            for (u, from) in u.iter_mut().zip([pick, u1, u2]) {
                u.clear();
                u.extend(g.lane.iter().map(|&i| from[i as usize]));
                u.resize(padded(g.len()), 0.0);
            }
            g.sample([&u[0], &u[1], &u[2]], &ctx.coatings);
            let (mut wi, mut weight) = (lanes_mut(&mut self.wi), lanes_mut(&mut self.weight));
            for (gi, &i) in g.lane.iter().enumerate() {
                let i = i as usize;
                set(&mut wi, i, [g.wi[0][gi], g.wi[1][gi], g.wi[2][gi]]);
                set(&mut weight, i, [g.f[0][gi], g.f[1][gi], g.f[2][gi]]);
                self.pdf[i] = g.pdf[gi];
                self.sampled[i] = g.pdf[gi] > 0.0;
            }
        }
    }

    /// The throughput times the BSDF weight, Russian roulette (when `roulette`), and
    /// the next ray off the surface.
    #[inline(always)]
    fn advance(&mut self, roulette: bool) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        self.survives.resize(padded(n), 0.0);
        resize3(&mut self.origin_scratch, padded(n));
        for b in 0..blocks {
            let (p, ng, wi) = (
                load3(&s.position, b),
                load3(&s.geometric_normal, b),
                load3(&self.wi, b),
            );
            let (mut beta, weight, rr) = (
                load3(&self.beta, b),
                load3(&self.weight, b),
                load(&self.numbers.roulette, b),
            );
            let (mut o, mut survives) = ([[0.0; W]; 3], [0.0; W]);
            for j in 0..W {
                for k in 0..3 {
                    beta[k][j] *= weight[k][j];
                }
                let mut live = true;
                if roulette {
                    let q = 0.0f32
                        .max(beta[0][j])
                        .max(beta[1][j])
                        .max(beta[2][j])
                        .min(0.95);
                    live = rr[j] < q;
                    let inv_q = 1.0 / q;
                    for b in &mut beta {
                        b[j] *= inv_q;
                    }
                }
                live &= !(beta[0][j] == 0.0 && beta[1][j] == 0.0 && beta[2][j] == 0.0);
                survives[j] = if live { 1.0 } else { 0.0 };
                let pj = [p[0][j], p[1][j], p[2][j]];
                let ngj = [ng[0][j], ng[1][j], ng[2][j]];
                let wij = [wi[0][j], wi[1][j], wi[2][j]];
                let side = if dot(ngj, wij) < 0.0 {
                    ngj.map(|x| -x)
                } else {
                    ngj
                };
                let scale = offset_scale(pj);
                for k in 0..3 {
                    o[k][j] = pj[k] + side[k] * scale;
                }
            }
            store3(&mut self.beta, b, beta);
            store3(&mut self.origin_scratch, b, o);
            store(&mut self.survives, b, survives);
        }
        let (sampled, survives) = (&self.sampled[..n], &self.survives[..n]);
        for ((alive, &sampled), &survives) in self.alive[..n].iter_mut().zip(sampled).zip(survives)
        {
            *alive &= sampled && survives != 0.0;
        }
        // Every lane's next ray and its density, by swapping arrays: the lanes that
        // died keep theirs until `retire` drops them, unread.
        std::mem::swap(&mut self.origin, &mut self.origin_scratch);
        std::mem::swap(&mut self.dir, &mut self.wi);
        std::mem::swap(&mut self.prev_pdf, &mut self.pdf);
    }

    /// Tests the round's shadow rays in one batch and adds the contributions of the
    /// unblocked ones.
    #[inline(always)]
    fn test_shadows(&mut self, ctx: &Context) {
        self.occluded.clear();
        self.occluded.resize(self.shadow_lane.len(), false);
        let shadows = RayLanes {
            origin: lanes(&self.cast_origin),
            direction: lanes(&self.cast_dir),
            tmin: 0.0,
            tmax: 1.0 - 1e-4,
        };
        ctx.caster
            .occluded_lanes(shadows, &mut self.occluded, Traversal::Fast);
        let (sum, carried) = (lanes_mut(&mut self.sum), lanes(&self.carried));
        for (&i, blocked) in self.shadow_lane.iter().zip(&self.occluded) {
            if !blocked {
                let i = i as usize;
                for k in 0..3 {
                    sum[k][i] += carried[k][i];
                }
            }
        }
    }

    /// Writes the radiance of the paths that ended and compacts the live ones.
    #[inline(always)]
    fn retire(&mut self) {
        let n = self.slot.len();
        let sum = lanes(&self.sum);
        // The lanes before the first dead one stay where they are.
        let start = self.alive[..n].iter().position(|a| !a).unwrap_or(n);
        // Every lane from there on writes its radiance so far and its index at the
        // next place in `keep`, which advances past the live ones only: no branch on
        // the random pattern of deaths. A live lane's slot is written again when it
        // dies.
        let mut keep = std::mem::take(&mut self.keep);
        keep.resize(n - start, 0);
        let mut kept = 0;
        for i in start..n {
            let l = at(&sum, i);
            self.radiance[self.slot[i] as usize] = l.map(|x| if x.is_finite() { x } else { 0.0 });
            keep[kept] = i as u32;
            kept += usize::from(self.alive[i]);
        }
        keep.truncate(kept);
        for (to, &from) in keep.iter().enumerate() {
            self.samplers.move_lane(from as usize, start + to);
        }
        self.samplers.truncate(start + keep.len());
        compact(&mut self.slot, start, &keep);
        compact(&mut self.prev_pdf, start, &keep);
        for c in self.path_channels().into_iter().flatten() {
            compact(c, start, &keep);
        }
        self.alive.clear();
        self.alive.resize(start + keep.len(), true);
        self.keep = keep;
    }
}

/// [`Wavefront::trace_pixels`] (camera rays, then the rounds), compiled for AVX-512
/// and AVX2 besides the baseline; the best the CPU runs is picked at run time. The
/// SIMD passes use IEEE operations only (no fused multiply-adds), so every clone
/// computes the same numbers.
#[allow(unsafe_code)] // the macro's dispatch calls a clone only where the CPU has its features
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn trace(wave: &mut Wavefront, ctx: &Context, camera: &RayGenerator, row: u32, pixels: Range<u32>) {
    wave.clear();
    wave.push_pixels(camera, ctx.settings.seed, row, pixels, ctx.settings.spp);
    wave.trace_rounds(ctx);
}

/// The rays of `n` lanes from `origin` along `dir`.
fn rays<'a>(origin: &'a Lanes3, dir: &'a Lanes3, n: usize) -> RayLanes<'a> {
    RayLanes {
        origin: lanes(origin).map(|c| &c[..n]),
        direction: lanes(dir).map(|c| &c[..n]),
        tmin: 0.0,
        tmax: f32::INFINITY,
    }
}

/// A point on an emitter.
struct EmitterPoint {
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
struct LightGeometry {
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

/// Adds radiance `e` arriving along lane `i`'s ray, times the weight `w`.
fn gather(sum: &mut [&mut [f32]; 3], i: usize, beta: [f32; 3], e: [f32; 3], w: f32) {
    for k in 0..3 {
        sum[k][i] += beta[k] * e[k] * w;
    }
}
