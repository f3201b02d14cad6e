//! Unidirectional path tracing with next-event estimation and multiple importance
//! sampling (power heuristic) between light and BSDF sampling, Russian roulette, and
//! Mitsuba's `max_depth` semantics (the number of path vertices: 1 shows only emitters,
//! 2 is direct lighting). Renders in parallel over rows; every random number comes from
//! (seed, pixel, sample, dimension), so the image is the same for any thread
//! count, and a pixel's samples are stratified against each other in the dimensions of
//! the pixel position and the first two bounces ([`crate::sampler`]).
//!
//! Paths are traced as wavefronts of up to 2048 (a group of pixels of one row, all
//! their samples) in structure-of-arrays form, shaded in passes over SIMD lanes
//! ([`crate::wavefront`]): each round intersects the live paths' rays in one batch
//! and their next-event shadow rays in another, with [`Traversal::Fast`] (Embree's
//! 16-wide packets; the first round's camera rays with [`Traversal::FastCoherent`]).
//! Each worker reuses one wavefront. Auxiliary buffers (depth, normals, ids, albedo)
//! come from a watertight single query through each pixel centre.
//!
//! [`Traversal::Fast`]: crate::accel::Traversal::Fast
//! [`Traversal::FastCoherent`]: crate::accel::Traversal::FastCoherent

use std::sync::Arc;

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::accel::RayCaster;
use crate::bsdf::{Coating, CoatingCache};
use crate::camera::{PinholeCamera, RayGenerator};
use crate::glossy_lanes::GlossyMaterial;
use crate::lights::Lights;
use crate::scene::{Bsdf, Scene};
use crate::trace::{SceneCaster, SurfacePoint, SurfaceTables};
use crate::wavefront::{PATHS_PER_WAVEFRONT, Wavefront};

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

/// What every path of a render shares: the scene, its ray caster and tables.
pub(crate) struct Context<'a> {
    pub(crate) scene: &'a Scene,
    pub(crate) caster: SceneCaster<'a>,
    pub(crate) surfaces: SurfaceTables,
    pub(crate) lights: Lights,
    /// The coating of each material (plastics only), looked up once per render.
    pub(crate) coatings: Vec<Option<Arc<Coating>>>,
    /// Each material's BSDF as the glossy lanes read it (None: Lambertian).
    pub(crate) glossy_materials: Vec<Option<GlossyMaterial>>,
    pub(crate) settings: RenderSettings,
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
        let coatings: Vec<Option<Arc<Coating>>> = scene
            .materials
            .iter()
            .map(|m| match m.bsdf {
                Bsdf::RoughPlastic { alpha, ior } => {
                    Some(Arc::clone(coatings.computed(alpha, ior)))
                }
                _ => None,
            })
            .collect();
        let mut color_means = Vec::with_capacity(scene.materials.len());
        for m in &scene.materials {
            let tex = m
                .color_map
                .map_or([1.0; 3], |t| scene.textures[t as usize].mean_rgb());
            color_means.push((0..3).map(|k| f64::from(m.color[k] * tex[k])).sum::<f64>() / 3.0);
        }
        let glossy_materials = scene
            .materials
            .iter()
            .zip(&coatings)
            .zip(&color_means)
            .map(|((m, c), mean)| GlossyMaterial::new(&m.bsdf, *mean, c.as_deref()))
            .collect();
        Context {
            scene,
            caster: SceneCaster::new(scene, caster),
            surfaces: SurfaceTables::new(scene),
            lights: Lights::new(scene),
            coatings,
            glossy_materials,
            settings: RenderSettings {
                max_depth: settings.max_depth.max(1),
                spp: settings.spp.max(1),
                ..*settings
            },
        }
    }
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
    let rays = RayGenerator::new(camera);
    let rows: Vec<Vec<PixelResult>> = (0..h)
        .into_par_iter()
        .map_init(Wavefront::default, |wave, v| {
            let mut colors = Vec::with_capacity(w as usize);
            for first in (0..w).step_by(group as usize) {
                let pixels = first..(first + group).min(w);
                wave.trace_pixels(&ctx, &rays, v, pixels);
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
