//! Unidirectional path tracing with next-event estimation and multiple importance
//! sampling (power heuristic) between light and BSDF sampling, Russian roulette, and
//! Mitsuba's `max_depth` semantics (the number of path vertices: 1 shows only emitters,
//! 2 is direct lighting). Renders in parallel over rows; every random number comes from
//! (seed, pixel, sample, dimension), so the image is the same for any thread
//! count, and a pixel's samples are stratified against each other in the dimensions of
//! the pixel position and the first two bounces ([`crate::sampler`]).
//!
//! Paths are traced as wavefronts of up to 2048 (a group of pixels of one row, all
//! their samples): each round intersects the live paths' rays in one batch and their
//! next-event shadow rays in another, with [`Traversal::Fast`] (Embree's 16-wide
//! packets; the first round's camera rays with [`Traversal::FastCoherent`]); shading
//! stays one path at a time. Each worker reuses one set of wavefront buffers.
//! Auxiliary buffers (depth, normals, ids, albedo) come from a watertight single
//! query through each pixel centre.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::accel::{Hit, Ray, RayCaster, Traversal};
use crate::bsdf;
use crate::bsdf::CoatingCache;
use crate::camera::PinholeCamera;
use crate::lights::Lights;
use crate::sampler::PixelSampler;
use crate::scene::{Bsdf, Scene};
use crate::trace::{SceneCaster, SurfacePoint, SurfaceTables};

/// Integrator settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Samples per pixel.
    pub spp: u32,
    /// Maximum path vertices (Mitsuba's `max_depth`); at least 1.
    pub max_depth: u32,
    /// Russian roulette starts after this many vertices (Mitsuba's `rr_depth`, 5).
    pub rr_depth: u32,
    /// The seed every random number derives from.
    pub seed: u64,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            spp: 16,
            max_depth: 6,
            rr_depth: 5,
            seed: 0,
        }
    }
}

/// Everything one render produces, per pixel, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOutput {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Linear RGB radiance (box filter: the mean of the pixel's samples).
    pub color: Vec<[f32; 3]>,
    /// Albedo of the surface seen through the pixel centre (0 where nothing is hit).
    pub albedo: Vec<[f32; 3]>,
    /// Unit camera-frame normal facing the camera at the pixel centre (0 on misses).
    pub normal: Vec<[f32; 3]>,
    /// Instance id seen through the pixel centre (0 on misses).
    pub instance: Vec<u32>,
    /// Exact pixel-centre z-depth, metres (0 on misses).
    pub depth: Vec<f32>,
}

fn f3(a: Vector3<f64>) -> [f32; 3] {
    [a.x as f32, a.y as f32, a.z as f32]
}

fn v3(a: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]))
}

fn power_heuristic(a: f64, b: f64) -> f64 {
    let (a2, b2) = (a * a, b * b);
    if a2 + b2 == 0.0 { 0.0 } else { a2 / (a2 + b2) }
}

/// A ray origin just off the surface at `p`, on the side of `n`.
fn offset_origin(p: &Vector3<f64>, n: &Vector3<f64>) -> Vector3<f64> {
    p + n * (1e-4 * (1.0 + p.abs().max()))
}

/// Radiance from the environment along unit world direction `d`.
pub fn environment_radiance(scene: &Scene, d: &Vector3<f64>) -> [f32; 3] {
    let Some(env) = &scene.environment_map else {
        return scene.environment;
    };
    let l = env.env_from_world * d;
    let u = l.x.atan2(-l.z) / (2.0 * std::f64::consts::PI);
    let v = l.y.clamp(-1.0, 1.0).acos() / std::f64::consts::PI;
    let uv = [(u - u.floor()) as f32, v as f32];
    let t = scene.textures[env.texture as usize].sample(uv);
    [0, 1, 2].map(|k| scene.environment[k] * t[k])
}

struct Context<'a> {
    scene: &'a Scene,
    caster: SceneCaster<'a>,
    surfaces: SurfaceTables,
    lights: Lights,
    coatings: CoatingCache,
    /// Mean base colour of each material (over its texture).
    color_means: Vec<f64>,
    settings: RenderSettings,
}

impl Context<'_> {
    fn new<'a>(
        scene: &'a Scene,
        caster: &'a dyn RayCaster,
        settings: &RenderSettings,
    ) -> Context<'a> {
        let mut coatings = CoatingCache::default();
        let plastics: Vec<(f32, f32)> = scene
            .materials
            .iter()
            .filter_map(|m| match m.bsdf {
                Bsdf::RoughPlastic { alpha, ior } => Some((alpha, ior)),
                _ => None,
            })
            .collect();
        coatings.prepare(&plastics);
        let mut color_means = Vec::with_capacity(scene.materials.len());
        for m in &scene.materials {
            let tex = m
                .color_map
                .map_or([1.0; 3], |t| scene.textures[t as usize].mean_rgb());
            color_means.push((0..3).map(|k| f64::from(m.color[k] * tex[k])).sum::<f64>() / 3.0);
        }
        Context {
            scene,
            caster: SceneCaster::new(scene, caster),
            surfaces: SurfaceTables::new(scene),
            lights: Lights::new(scene),
            coatings,
            color_means,
            settings: RenderSettings {
                max_depth: settings.max_depth.max(1),
                spp: settings.spp.max(1),
                ..*settings
            },
        }
    }

    /// Advances `path` by the vertex its ray found (`hit`): adds emission or the
    /// environment, samples the BSDF for the next ray, and returns the next-event
    /// shadow ray with the contribution it carries if unoccluded. The path is done
    /// when `path.alive` is false afterwards (its shadow ray still counts).
    fn shade(&self, path: &mut Path, hit: Option<&Found>) -> Option<(Ray, [f64; 3])> {
        let ray = path.ray;
        let dir = v3(ray.direction); // unit: see `unit` and the BSDF samples
        let Some(&Found { hit, sp, color }) = hit else {
            let env = environment_radiance(self.scene, &dir);
            path.gather(env, 1.0);
            path.alive = false;
            return None;
        };
        let origin = v3(ray.origin);
        let (p, ng) = (sp.position, sp.geometric_normal);
        let tri = hit.primitive as usize;
        let wo = -dir;
        // Emission, weighted against light sampling when a BSDF sample found it.
        if sp.emissive && ng.dot(&wo) > 0.0 {
            let w = match path.prev_bsdf_pdf {
                None => 1.0,
                Some(pdf_bsdf) => {
                    let d2 = (p - origin).norm_squared();
                    let pdf_light = self.lights.pdf_area() * d2 / ng.dot(&wo);
                    power_heuristic(pdf_bsdf, pdf_light)
                }
            };
            path.gather(self.scene.emission_of[tri], w);
        }
        if path.vertex >= self.settings.max_depth {
            path.alive = false;
            return None;
        }
        // Two-sided shading: the shading normal turned towards the viewer; rays
        // leave on the geometric side of the direction they take.
        let n = if sp.shading_normal.dot(&wo) < 0.0 {
            -sp.shading_normal
        } else {
            sp.shading_normal
        };
        let side = |d: &Vector3<f64>| if ng.dot(d) < 0.0 { -ng } else { ng };
        let m = sp.material as usize;
        let material = &self.scene.materials[m];
        let lobe = bsdf::lobe(&material.bsdf, color, self.color_means[m], &self.coatings);
        // Next-event estimation.
        let sampler = &mut path.sampler;
        let which = sampler.next_1d();
        let (u0, u1) = sampler.next_2d();
        let mut shadow = None;
        if let Some(ls) = self.lights.sample(self.scene, which, u0, u1) {
            let to = ls.point - p;
            let dist = to.norm();
            let wi = to / dist;
            let (cos_p, cos_l) = (n.dot(&wi), ls.normal.dot(&-wi));
            if cos_p > 0.0 && cos_l > 0.0 {
                let (f, pdf_bsdf) = bsdf::eval(&lobe, &n, &wo, &wi);
                if f.iter().any(|x| *x > 0.0) {
                    let o = offset_origin(&p, &side(&wi));
                    let ray = Ray {
                        origin: f3(o),
                        direction: f3(ls.point - o),
                        tmin: 0.0,
                        tmax: 1.0 - 1e-4,
                    };
                    let pdf_light = ls.pdf_area * dist * dist / cos_l;
                    let w = power_heuristic(pdf_light, pdf_bsdf);
                    let c = [0, 1, 2].map(|k| {
                        path.beta[k] * f[k] * f64::from(ls.radiance[k]) * cos_p / pdf_light * w
                    });
                    shadow = Some((ray, c));
                }
            }
        }
        // BSDF sampling.
        let pick = sampler.next_1d();
        let (s0, s1) = sampler.next_2d();
        let Some(bs) = bsdf::sample(&lobe, &n, &wo, [pick, s0, s1]) else {
            path.alive = false;
            return shadow;
        };
        let (wi, pdf) = (bs.wi, bs.pdf);
        for (b, w) in path.beta.iter_mut().zip(bs.weight) {
            *b *= w;
        }
        path.vertex += 1;
        if path.vertex > self.settings.rr_depth {
            let q = path.beta.iter().copied().fold(0.0, f64::max).min(0.95);
            if f64::from(sampler.next_1d()) >= q {
                path.alive = false;
                return shadow;
            }
            for b in &mut path.beta {
                *b /= q;
            }
        }
        if path.beta.iter().all(|b| *b == 0.0) {
            path.alive = false;
            return shadow;
        }
        path.prev_bsdf_pdf = Some(pdf);
        path.ray = Ray::new(f3(offset_origin(&p, &side(&wi))), f3(wi));
        shadow
    }

    /// Traces `paths` to the end as a wavefront: each round intersects every live
    /// path's ray in one batch, shades them, and tests all their shadow rays in a
    /// second batch. Writes each path's radiance to `wave.radiance[path.slot]`.
    fn trace(&self, wave: &mut Wavefront) {
        let Wavefront {
            paths,
            radiance,
            rays,
            hits,
            found,
            shadows,
            carried,
            occluded,
        } = wave;
        radiance.clear();
        radiance.resize(paths.len(), [0.0f32; 3]);
        // The first round's rays are camera rays, a pixel's samples side by side.
        let mut traversal = Traversal::FastCoherent;
        while !paths.is_empty() {
            rays.clear();
            rays.extend(paths.iter().map(|p| p.ray));
            hits.clear();
            hits.resize(rays.len(), None);
            self.caster.intersect_batch(rays, hits, traversal);
            traversal = Traversal::Fast;
            // The surface data of all hits first, as a software pipeline: on large
            // scenes the triangle records and texels are mostly cache misses, so each
            // hit's triangle is prefetched `AHEAD` hits before its surface point is
            // computed, and its texels when the surface point is known, one pass
            // before its colour is read.
            const AHEAD: usize = 16;
            for hit in hits.iter().take(AHEAD).flatten() {
                self.surfaces.prefetch(hit.primitive);
            }
            found.clear();
            for (i, (path, hit)) in paths.iter().zip(hits.iter()).enumerate() {
                if let Some(Some(ahead)) = hits.get(i + AHEAD) {
                    self.surfaces.prefetch(ahead.primitive);
                }
                found.push(hit.map(|hit| {
                    let sp = SurfacePoint::from_hit(&self.surfaces, &path.ray, &hit);
                    if path.vertex < self.settings.max_depth {
                        self.scene.materials[sp.material as usize]
                            .prefetch_color(&self.scene.textures, sp.uv);
                    }
                    Found {
                        hit,
                        sp,
                        color: [0.0; 3],
                    }
                }));
            }
            for (path, f) in paths.iter().zip(found.iter_mut()) {
                // A path's last vertex only adds emission: its colour (a texture
                // lookup) is never used.
                if let Some(f) = f
                    && path.vertex < self.settings.max_depth
                {
                    let material = &self.scene.materials[f.sp.material as usize];
                    f.color = material.color_at(&self.scene.textures, f.sp.uv);
                }
            }
            shadows.clear();
            carried.clear();
            for (i, (path, hit)) in paths.iter_mut().zip(found.iter()).enumerate() {
                if let Some((ray, c)) = self.shade(path, hit.as_ref()) {
                    shadows.push(ray);
                    carried.push((i, c));
                }
            }
            occluded.clear();
            occluded.resize(shadows.len(), false);
            self.caster
                .occluded_batch(shadows, occluded, Traversal::Fast);
            for ((i, c), blocked) in carried.iter().zip(occluded.iter()) {
                if !blocked {
                    for (l, c) in paths[*i].l.iter_mut().zip(c) {
                        *l += c;
                    }
                }
            }
            paths.retain(|p| {
                if !p.alive {
                    radiance[p.slot as usize] =
                        p.l.map(|x| if x.is_finite() { x as f32 } else { 0.0 });
                }
                p.alive
            });
        }
    }
}

/// `ray` with a unit direction (path rays are unit, so shading needs no normalisation).
fn unit(mut ray: Ray) -> Ray {
    let d = v3(ray.direction).normalize();
    ray.direction = f3(d);
    ray
}

/// What a path's ray found: the hit, its surface point and base colour.
struct Found {
    hit: Hit,
    sp: SurfacePoint,
    color: [f32; 3],
}

/// One camera path in flight.
struct Path {
    /// Where its radiance goes in the batch's output.
    slot: u32,
    sampler: PixelSampler,
    /// Radiance gathered so far.
    l: [f64; 3],
    /// Throughput.
    beta: [f64; 3],
    /// Solid-angle density of the BSDF sample that made `ray` (None: a camera ray).
    prev_bsdf_pdf: Option<f64>,
    /// Path vertices so far (Mitsuba's depth + 1 of the vertex `ray` will find).
    vertex: u32,
    /// The ray to trace next.
    ray: Ray,
    alive: bool,
}

impl Path {
    /// Adds radiance `e` arriving along the path's ray, times the weight `w`.
    fn gather(&mut self, e: [f32; 3], w: f64) {
        for ((l, b), e) in self.l.iter_mut().zip(self.beta).zip(e) {
            *l += b * f64::from(e) * w;
        }
    }
}

/// Paths traced together in one wavefront (about 0.3 MB of path state).
const PATHS_PER_WAVEFRONT: u32 = 2048;

/// A wavefront's paths, their radiance and the per-round batches, kept per worker
/// and reused for every wavefront: allocating these (about 1 MB) per wavefront went to
/// the kernel's page faults (6 % of a Cornell render).
#[derive(Default)]
struct Wavefront {
    /// The paths to trace; empty after [`Context::trace`].
    paths: Vec<Path>,
    /// Each path's radiance, by [`Path::slot`].
    radiance: Vec<[f32; 3]>,
    rays: Vec<Ray>,
    hits: Vec<Option<Hit>>,
    found: Vec<Option<Found>>,
    shadows: Vec<Ray>,
    /// The path and contribution of each shadow ray.
    carried: Vec<(usize, [f64; 3])>,
    occluded: Vec<bool>,
}

/// One pixel: colour, albedo, normal, instance id, depth.
type PixelResult = ([f32; 3], [f32; 3], [f32; 3], u32, f32);

/// Renders `scene` from `camera`.
pub fn render(
    scene: &Scene,
    caster: &dyn RayCaster,
    camera: &PinholeCamera,
    settings: &RenderSettings,
) -> RenderOutput {
    let ctx = Context::new(scene, caster, settings);
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let spp = ctx.settings.spp;
    let camera_from_world = camera.world_from_camera.inverse();
    // Pixels of a row traced in one wavefront.
    let group = (PATHS_PER_WAVEFRONT / spp).max(1);
    let rows: Vec<Vec<PixelResult>> = (0..h)
        .into_par_iter()
        .map_init(Wavefront::default, |wave, v| {
            let mut colors = Vec::with_capacity(w as usize);
            for first in (0..w).step_by(group as usize) {
                let pixels = first..(first + group).min(w);
                let paths = &mut wave.paths;
                for u in pixels.clone() {
                    for s in 0..spp {
                        let mut sampler = PixelSampler::new(ctx.settings.seed, u, v, s);
                        let (dx, dy) = sampler.next_2d();
                        paths.push(Path {
                            slot: (u - first) * spp + s,
                            sampler,
                            l: [0.0; 3],
                            beta: [1.0; 3],
                            prev_bsdf_pdf: None,
                            vertex: 1,
                            ray: unit(camera.ray(
                                f64::from(u) - 0.5 + f64::from(dx),
                                f64::from(v) - 0.5 + f64::from(dy),
                            )),
                            alive: true,
                        });
                    }
                }
                ctx.trace(wave);
                // The box filter, summing each pixel's samples in sample order.
                for samples in wave.radiance.chunks(spp as usize) {
                    let mut sum = [0.0f64; 3];
                    for c in samples {
                        for k in 0..3 {
                            sum[k] += f64::from(c[k]);
                        }
                    }
                    colors.push(sum.map(|x| (x / f64::from(spp)) as f32));
                }
            }
            (0..w)
                .map(|u| {
                    let color = colors[u as usize];
                    // Auxiliary buffers from the exact pixel-centre ray.
                    let centre = camera.pixel_ray(u, v);
                    match ctx.caster.intersect(&centre) {
                        None => (color, [0.0; 3], [0.0; 3], 0, 0.0),
                        Some(hit) => {
                            let sp = SurfacePoint::from_hit(&ctx.surfaces, &centre, &hit);
                            let tri = hit.primitive as usize;
                            let mut n = sp.shading_normal;
                            if n.dot(&v3(centre.direction)) > 0.0 {
                                n = -n;
                            }
                            let n_cam = camera_from_world.rotation() * n;
                            let albedo = scene.materials[sp.material as usize]
                                .color_at(&scene.textures, sp.uv);
                            (color, albedo, f3(n_cam), scene.instance_of[tri], hit.t)
                        }
                    }
                })
                .collect()
        })
        .collect();
    let mut out = RenderOutput {
        width: w,
        height: h,
        color: Vec::with_capacity((w * h) as usize),
        albedo: Vec::with_capacity((w * h) as usize),
        normal: Vec::with_capacity((w * h) as usize),
        instance: Vec::with_capacity((w * h) as usize),
        depth: Vec::with_capacity((w * h) as usize),
    };
    for (c, a, n, i, d) in rows.into_iter().flatten() {
        out.color.push(c);
        out.albedo.push(a);
        out.normal.push(n);
        out.instance.push(i);
        out.depth.push(d);
    }
    out
}

/// 8-bit sRGB of linear radiance: clamp to [0, 1], then the sRGB transfer curve.
pub fn to_srgb8(linear: [f32; 3]) -> [u8; 3] {
    linear.map(crate::texture::linear_to_srgb8)
}

#[cfg(test)]
#[path = "integrator_tests.rs"]
mod tests;
