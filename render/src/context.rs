//! What every path of a render shares: the settings, the scene with its ray caster,
//! surface and light tables, and each material's precomputed BSDF data; and the
//! environment's radiance. The integrator builds it once per render, and the
//! wavefront reads it in every pass.

use std::sync::Arc;

use nalgebra::Vector3;

use crate::accel::RayCaster;
use crate::bsdf::{Coating, CoatingCache};
use crate::glossy_lanes::GlossyMaterial;
use crate::lights::Lights;
use crate::scene::{Bsdf, Scene};
use crate::trace::{SceneCaster, SurfaceTables};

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
    pub(crate) fn new<'a>(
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
