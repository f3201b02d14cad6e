//! The materials of one scene prepared for a render: built once per render by the
//! path tracer's context and read by the wavefront's passes.

use std::sync::Arc;

use rayon::prelude::*;

use super::Coating;
use super::lanes::GlossyMaterial;
use crate::scene::{Material, Scene};

/// Each material's prepared data, by material index.
pub(crate) struct Table {
    /// The coating of each material (plastics only).
    pub(crate) coatings: Vec<Option<Arc<Coating>>>,
    /// Each material's glossy lanes' parameters (None: sampled as Lambertian).
    pub(crate) lanes: Vec<Option<GlossyMaterial>>,
}

impl Table {
    /// Prepares every material of `scene` (in parallel: a plastic's first render
    /// computes its coating's tables).
    pub(crate) fn new(scene: &Scene) -> Table {
        let prepared: Vec<_> = scene
            .materials
            .par_iter()
            .map(|m| m.bsdf.model().prepare(color_mean(scene, m)))
            .collect();
        let (coatings, lanes) = prepared.into_iter().map(|p| (p.coating, p.lanes)).unzip();
        Table { coatings, lanes }
    }
}

/// The mean of a material's base colour over its texture and channels.
pub(crate) fn color_mean(scene: &Scene, m: &Material) -> f64 {
    let tex = m
        .color_map
        .map_or([1.0; 3], |t| scene.textures[t as usize].mean_rgb());
    (0..3).map(|k| f64::from(m.color[k] * tex[k])).sum::<f64>() / 3.0
}
