//! The pure-Rust backend: an obvhs CWBVH (8-wide, medium build) with a watertight
//! triangle test; triangles are stored in BVH order so traversal needs no indirection.

use std::time::Duration;

use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::cwbvh::CwBvh;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::ray::{Ray as ObRay, RayHit};
use obvhs::triangle::Triangle;

use super::{Hit, Ray, RayCaster, TriangleMesh, intersect_triangle};

/// obvhs over one mesh.
pub struct ObvhsCaster {
    bvh: CwBvh,
    /// Original corners in BVH leaf order (for exact barycentrics).
    corners: Vec<[[f32; 3]; 3]>,
    /// Mesh index of each BVH-ordered triangle.
    original: Vec<u32>,
}

impl ObvhsCaster {
    /// Builds the BVH.
    pub fn new(mesh: &TriangleMesh) -> Self {
        let v = |p: [f32; 3]| Vec3A::new(p[0], p[1], p[2]);
        let tris: Vec<Triangle> = (0..mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = mesh.corners(i);
                Triangle {
                    v0: v(a),
                    v1: v(b),
                    v2: v(c),
                }
            })
            .collect();
        let bvh = build_cwbvh_from_tris(
            &tris,
            BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        let original: Vec<u32> = bvh.primitive_indices.clone();
        let corners = original.iter().map(|&i| mesh.corners(i as usize)).collect();
        ObvhsCaster {
            bvh,
            corners,
            original,
        }
    }

    fn ob_ray(ray: &Ray) -> ObRay {
        let v = |p: [f32; 3]| Vec3A::new(p[0], p[1], p[2]);
        ObRay::new(v(ray.origin), v(ray.direction), ray.tmin, ray.tmax)
    }
}

/// Watertight ray/triangle intersection (Woop, Benthin and Wald, JCGT 2013), the
/// test Embree's robust mode uses: per ray, a shear that maps the ray to +z; per
/// triangle, three edge functions whose signs agree on shared edges, so no ray slips
/// between two triangles. obvhs's own tests (Möller–Trumbore and its edge-function
/// variant) missed 15 % of rays aimed at a shared diagonal in the conformance suite.
struct Watertight {
    k: [usize; 3],
    shear: [f32; 3],
    origin: [f32; 3],
}

impl Watertight {
    fn new(ray: &Ray) -> Self {
        let d = ray.direction;
        let kz = (0..3)
            .max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()))
            .expect("three axes");
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        Watertight {
            k: [kx, ky, kz],
            shear: [d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]],
            origin: ray.origin,
        }
    }

    /// `t` of the hit within `[tmin, tmax]`, or infinity.
    #[inline(always)]
    fn t(&self, tri: &[[f32; 3]; 3], tmin: f32, tmax: f32) -> f32 {
        let [kx, ky, kz] = self.k;
        let [sx, sy, sz] = self.shear;
        let rel = |p: [f32; 3]| {
            [
                p[0] - self.origin[0],
                p[1] - self.origin[1],
                p[2] - self.origin[2],
            ]
        };
        let (a, b, c) = (rel(tri[0]), rel(tri[1]), rel(tri[2]));
        let (ax, ay) = (a[kx] - sx * a[kz], a[ky] - sy * a[kz]);
        let (bx, by) = (b[kx] - sx * b[kz], b[ky] - sy * b[kz]);
        let (cx, cy) = (c[kx] - sx * c[kz], c[ky] - sy * c[kz]);
        let (mut u, mut v, mut w) = (cx * by - cy * bx, ax * cy - ay * cx, bx * ay - by * ax);
        if u == 0.0 || v == 0.0 || w == 0.0 {
            let f = f64::from;
            u = (f(cx) * f(by) - f(cy) * f(bx)) as f32;
            v = (f(ax) * f(cy) - f(ay) * f(cx)) as f32;
            w = (f(bx) * f(ay) - f(by) * f(ax)) as f32;
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return f32::INFINITY;
        }
        let det = u + v + w;
        if det == 0.0 {
            return f32::INFINITY;
        }
        let t = (u * sz * a[kz] + v * sz * b[kz] + w * sz * c[kz]) / det;
        if t >= tmin && t <= tmax {
            t
        } else {
            f32::INFINITY
        }
    }
}

impl RayCaster for ObvhsCaster {
    fn name(&self) -> &'static str {
        "obvhs"
    }

    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let mut hit = RayHit::none();
        let test = Watertight::new(ray);
        let found = self.bvh.ray_traverse(Self::ob_ray(ray), &mut hit, |r, id| {
            test.t(&self.corners[id], r.tmin, r.tmax)
        });
        if !found {
            return None;
        }
        let id = hit.primitive_id as usize;
        // Barycentrics from the double-precision test on the hit triangle (obvhs's own
        // are single precision and in another convention).
        let (u, v) = intersect_triangle(
            &Ray {
                tmin: f32::NEG_INFINITY,
                tmax: f32::INFINITY,
                ..*ray
            },
            &self.corners[id],
        )
        .map_or((0.0, 0.0), |(_, u, v)| (u as f32, v as f32));
        Some(Hit {
            t: hit.t,
            primitive: self.original[id],
            u,
            v,
        })
    }

    fn occluded(&self, ray: &Ray) -> bool {
        let test = Watertight::new(ray);
        !self.bvh.ray_traverse_miss(Self::ob_ray(ray), |r, id| {
            test.t(&self.corners[id], r.tmin, r.tmax)
        })
    }
}
