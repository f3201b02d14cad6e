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

use std::ops::Range;

use crate::accel::{Hit, RayCaster, RayLanes, Traversal};
use crate::camera::RayGenerator;
use crate::context::{Context, environment_radiance};
use crate::lanes::{
    Lanes3, W, at, dot, lanes, lanes_mut, load, load3, padded, resize3, set, store3, sub,
};
use crate::lights::EmitterRecord;
use crate::materials::lanes::GlossyLanes;
use crate::sampler::SamplerLanes;
use crate::trace::{TriangleShading, ray_point, single};

mod bounce;
mod next_event;

use next_event::{EmitterPoint, LightGeometry};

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
            let m = s.material[i] as usize;
            set(
                &mut color,
                i,
                ctx.scene.materials[m].color_at(&ctx.scene.textures, *uv),
            );
            if ctx.materials.lanes[m].is_some() {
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

/// Adds radiance `e` arriving along lane `i`'s ray, times the weight `w`.
fn gather(sum: &mut [&mut [f32]; 3], i: usize, beta: [f32; 3], e: [f32; 3], w: f32) {
    for k in 0..3 {
        sum[k][i] += beta[k] * e[k] * w;
    }
}
