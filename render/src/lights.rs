//! Area lights: the emissive triangles of a scene, sampled by area.

use nalgebra::Vector3;

use crate::scene::Scene;
use crate::trace::single;

/// The emissive triangles with a cumulative area table.
pub struct Lights {
    /// Per emitter: first corner, the two edges, the unit normal, the radiance.
    records: Vec<EmitterRecord>,
    cdf: Vec<f64>,
    total_area: f64,
}

/// An emitter's geometry and radiance, indexed by [`Lights::pick`], in single
/// precision (the wavefront's lanes; computed in double precision).
#[derive(Clone, Copy, Debug)]
pub struct EmitterRecord {
    /// First corner.
    pub corner: [f32; 3],
    /// Edge from the first to the second corner.
    pub edge1: [f32; 3],
    /// Edge from the first to the third corner.
    pub edge2: [f32; 3],
    /// Unit normal (the emitting side).
    pub normal: [f32; 3],
    /// Emitted radiance.
    pub radiance: [f32; 3],
}

/// The point of barycentrics `(1 - su, w su, (1 - w) su)`, `su = sqrt(v)`, on the
/// triangle of first corner `a` and edges `e1`, `e2`: uniform by area for uniform `v`,
/// `w`.
#[inline(always)]
pub fn point_on(a: [f32; 3], e1: [f32; 3], e2: [f32; 3], v: f32, w: f32) -> [f32; 3] {
    let su = v.sqrt();
    let (s1, s2) = (w * su, (1.0 - w) * su);
    [0, 1, 2].map(|k| a[k] + e1[k] * s1 + e2[k] * s2)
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
        let mut records = Vec::new();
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
                records.push(EmitterRecord {
                    corner: single(a),
                    edge1: single(b - a),
                    edge2: single(c - a),
                    normal: single((b - a).cross(&(c - a)).normalize()),
                    radiance: *e,
                });
                cdf.push(total);
            }
        }
        Lights {
            records,
            cdf,
            total_area: total,
        }
    }

    /// True when the scene has area lights.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Area density of light sampling at any emitter point (uniform by area).
    pub fn pdf_area(&self) -> f64 {
        1.0 / self.total_area
    }

    /// Number of emitters.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// The emitters' geometry and radiance by [`Lights::pick`]'s index.
    pub fn records(&self) -> &[EmitterRecord] {
        &self.records
    }

    /// The emitter that uniform `u` picks, with probability proportional to its area
    /// (the lights must not be empty).
    #[inline]
    pub fn pick(&self, u: f32) -> usize {
        let target = f64::from(u) * self.total_area;
        self.cdf
            .partition_point(|c| *c <= target)
            .min(self.records.len() - 1)
    }

    /// [`Lights::pick`] of `N` numbers at once, without branches: each emitter is the
    /// count of cumulative areas up to its target, a loop over the emitters that SIMD
    /// lanes run side by side (the binary search's branches are coin flips). For a few
    /// dozen emitters at most; the result is not clamped to the last emitter.
    #[inline(always)]
    pub fn pick_by_count<const N: usize>(&self, u: [f32; N]) -> [u32; N] {
        let target = u.map(|u| f64::from(u) * self.total_area);
        let mut k = [0u32; N];
        for c in &self.cdf {
            for (k, t) in k.iter_mut().zip(&target) {
                *k += u32::from(*c <= *t);
            }
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counting_picks_the_emitters_the_binary_search_picks() {
        // A sphere light: 2304 triangles of unequal areas.
        let mut scene = Scene::default();
        scene.add_sphere_light([0.0, 1.0, 0.0], 0.3, [5.0; 3], 1);
        let lights = Lights::new(&scene);
        assert!(lights.len() > 2000);
        for b in 0..2000u32 {
            let u: [f32; 8] =
                std::array::from_fn(|j| ((b * 8 + j as u32) as f32 * 0.618_034).fract());
            let counted = lights.pick_by_count(u);
            for (u, k) in u.iter().zip(counted) {
                assert_eq!((k as usize).min(lights.len() - 1), lights.pick(*u), "u {u}");
            }
        }
        // The ends of the unit interval.
        let k = lights.pick_by_count([0.0, 0.999_999_94]);
        assert_eq!(
            k.map(|k| (k as usize).min(lights.len() - 1)),
            [0, lights.pick(0.999_999_94)]
        );
    }
}
