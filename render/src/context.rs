//! What every path of a render shares: the settings, the scene with its ray caster,
//! surface and light tables, and the table of prepared materials; and the
//! environment's radiance. The integrator builds it once per render, and the
//! wavefront reads it in every pass.

use nalgebra::Vector3;

use crate::accel::RayCaster;
use crate::lights::Lights;
use crate::materials::table::Table;
use crate::scene::Scene;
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
    /// Each material prepared for this render.
    pub(crate) materials: Table,
    pub(crate) settings: RenderSettings,
}

impl Context<'_> {
    pub(crate) fn new<'a>(
        scene: &'a Scene,
        caster: &'a dyn RayCaster,
        settings: &RenderSettings,
    ) -> Context<'a> {
        Context {
            scene,
            caster: SceneCaster::new(scene, caster),
            surfaces: SurfaceTables::new(scene),
            lights: Lights::new(scene),
            materials: Table::new(scene),
            settings: RenderSettings {
                max_depth: settings.max_depth.max(1),
                spp: settings.spp.max(1),
                ..*settings
            },
        }
    }
}
