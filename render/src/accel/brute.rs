//! The reference: every triangle for every ray, in double precision.

use super::{Hit, Ray, RayCaster, TriangleMesh, intersect_triangle};

/// Brute-force intersection (O(triangles) per ray; for tests and for a few per-frame
/// light quads), with one bounding-box test in front so rays that pass far away cost
/// little.
pub struct BruteForce {
    mesh: TriangleMesh,
    lo: [f64; 3],
    hi: [f64; 3],
}

impl BruteForce {
    /// Wraps a mesh.
    pub fn new(mesh: TriangleMesh) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in &mesh.triangles {
            for &k in t {
                let p = mesh.positions[k as usize];
                for a in 0..3 {
                    lo[a] = lo[a].min(f64::from(p[a]));
                    hi[a] = hi[a].max(f64::from(p[a]));
                }
            }
        }
        BruteForce { mesh, lo, hi }
    }

    /// Whether the ray's segment may touch the bounding box (slab test, padded so that
    /// rounding never rejects a hit the exact test would accept).
    fn may_hit(&self, ray: &Ray) -> bool {
        if self.mesh.triangles.is_empty() {
            return false;
        }
        let (mut t0, mut t1) = (f64::from(ray.tmin), f64::from(ray.tmax));
        for a in 0..3 {
            let pad = 1e-6 * (1.0 + self.lo[a].abs().max(self.hi[a].abs()));
            let (o, d) = (f64::from(ray.origin[a]), f64::from(ray.direction[a]));
            if d == 0.0 {
                if o < self.lo[a] - pad || o > self.hi[a] + pad {
                    return false;
                }
                continue;
            }
            let (mut near, mut far) = ((self.lo[a] - pad - o) / d, (self.hi[a] + pad - o) / d);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            t0 = t0.max(near);
            t1 = t1.min(far);
            if t0 > t1 {
                return false;
            }
        }
        true
    }
}

impl RayCaster for BruteForce {
    fn name(&self) -> &'static str {
        "brute-force"
    }

    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        if !self.may_hit(ray) {
            return None;
        }
        let mut best: Option<(f64, usize, f64, f64)> = None;
        for i in 0..self.mesh.triangles.len() {
            if let Some((t, u, v)) = intersect_triangle(ray, &self.mesh.corners(i))
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, i, u, v));
            }
        }
        best.map(|(t, i, u, v)| Hit {
            t: t as f32,
            primitive: i as u32,
            u: u as f32,
            v: v as f32,
        })
    }

    fn occluded(&self, ray: &Ray) -> bool {
        self.may_hit(ray)
            && (0..self.mesh.triangles.len())
                .any(|i| intersect_triangle(ray, &self.mesh.corners(i)).is_some())
    }
}
