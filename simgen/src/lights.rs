//! Area lights: the emissive triangles of a scene, sampled by area.

use nalgebra::Vector3;

use crate::scene::Scene;

/// A sampled point on a light.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    /// World position.
    pub point: Vector3<f64>,
    /// Unit geometric normal (the emitting side).
    pub normal: Vector3<f64>,
    /// Emitted radiance.
    pub radiance: [f32; 3],
    /// Density of having picked this point, per unit area.
    pub pdf_area: f64,
}

/// The emissive triangles with a cumulative area table.
pub struct Lights {
    triangles: Vec<u32>,
    /// Per emitter: first corner, the two edges, the unit normal.
    geometry: Vec<[Vector3<f64>; 4]>,
    cdf: Vec<f64>,
    total_area: f64,
}

/// Corners of triangle `i` in double precision.
pub fn corners(scene: &Scene, i: usize) -> [Vector3<f64>; 3] {
    scene
        .mesh
        .corners(i)
        .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
}

impl Lights {
    /// Collects the emitters of `scene` (zero-area ones are ignored).
    pub fn new(scene: &Scene) -> Self {
        let mut triangles = Vec::new();
        let mut geometry = Vec::new();
        let mut cdf = Vec::new();
        let mut total = 0.0;
        for (i, e) in scene.emission_of.iter().enumerate() {
            if e.iter().all(|c| *c == 0.0) {
                continue;
            }
            let [a, b, c] = corners(scene, i);
            let area = 0.5 * (b - a).cross(&(c - a)).norm();
            if area > 0.0 {
                total += area;
                triangles.push(i as u32);
                geometry.push([a, b - a, c - a, (b - a).cross(&(c - a)).normalize()]);
                cdf.push(total);
            }
        }
        Lights {
            triangles,
            geometry,
            cdf,
            total_area: total,
        }
    }

    /// True when the scene has area lights.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Area density of light sampling at any emitter point (uniform by area).
    pub fn pdf_area(&self) -> f64 {
        1.0 / self.total_area
    }

    /// A point uniform by area over all emitters, from three uniform numbers.
    pub fn sample(&self, scene: &Scene, u: f32, v: f32, w: f32) -> Option<LightSample> {
        if self.is_empty() {
            return None;
        }
        let target = f64::from(u) * self.total_area;
        let k = self
            .cdf
            .partition_point(|c| *c <= target)
            .min(self.triangles.len() - 1);
        let tri = self.triangles[k] as usize;
        let [a, e1, e2, normal] = self.geometry[k];
        let su = f64::from(v).sqrt();
        // Barycentrics (1 - su, w su, (1 - w) su) of (a, b, c), with b = a + e1, c = a + e2.
        let point = a + e1 * (f64::from(w) * su) + e2 * ((1.0 - f64::from(w)) * su);
        Some(LightSample {
            point,
            normal,
            radiance: scene.emission_of[tri],
            pdf_area: self.pdf_area(),
        })
    }
}
