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

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::accel::RayCaster;
use crate::camera::{PinholeCamera, RayGenerator};
use crate::context::Context;
pub use crate::context::{RenderSettings, environment_radiance};
use crate::scene::Scene;
use crate::trace::SurfacePoint;
use crate::wavefront::{PATHS_PER_WAVEFRONT, Wavefront};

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
