//! Scene-aware ray queries: alpha cut-outs on top of any [`RayCaster`], and the surface
//! point (position, geometric and shading normals, UV) of a hit.
//!
//! Cut-outs are deterministic: a hit whose material's alpha map is below 0.5 at the
//! hit's UV is skipped and the ray continues, for camera, bounce and shadow rays and for
//! ground-truth depth alike, so colour and depth always see the same surfaces.

use nalgebra::Vector3;

use crate::accel::{Hit, Ray, RayCaster, Traversal};
use crate::scene::Scene;

/// Cut-outs skipped along one ray before giving up (a stack of this many transparent
/// layers counts as a miss).
const MAX_CUTOUT_LAYERS: usize = 64;

/// A [`RayCaster`] that honours a scene's alpha cut-outs.
pub struct SceneCaster<'a> {
    scene: &'a Scene,
    inner: &'a dyn RayCaster,
    cutouts: bool,
}

impl<'a> SceneCaster<'a> {
    /// Wraps `inner`, which must have been built over `scene.mesh`.
    pub fn new(scene: &'a Scene, inner: &'a dyn RayCaster) -> Self {
        SceneCaster {
            scene,
            inner,
            cutouts: scene.has_cutouts(),
        }
    }

    /// The first hit along `ray`, from its first inner hit `first`, that is not cut out.
    fn past_cutouts(&self, ray: &Ray, first: Option<Hit>) -> Option<Hit> {
        let mut hit = first;
        let mut r = *ray;
        for layer in 0..MAX_CUTOUT_LAYERS {
            let h = hit?;
            if !self.cutouts || !self.is_cut_out(&h) {
                return Some(h);
            }
            if layer + 1 < MAX_CUTOUT_LAYERS {
                r.tmin = h.t + h.t.abs().max(1e-3) * 1e-6;
                hit = self.inner.intersect(&r);
            }
        }
        None
    }

    fn is_cut_out(&self, hit: &Hit) -> bool {
        let m = &self.scene.materials[self.scene.material_of[hit.primitive as usize] as usize];
        m.alpha_map.is_some()
            && !m.is_opaque_at(&self.scene.textures, interpolate_uv(self.scene, hit))
    }
}

impl RayCaster for SceneCaster<'_> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        self.past_cutouts(ray, self.inner.intersect(ray))
    }

    fn occluded(&self, ray: &Ray) -> bool {
        if self.cutouts {
            self.intersect(ray).is_some()
        } else {
            self.inner.occluded(ray)
        }
    }

    /// The inner batch, then single queries onwards from any cut-out hit.
    fn intersect_batch(&self, rays: &[Ray], hits: &mut [Option<Hit>], traversal: Traversal) {
        self.inner.intersect_batch(rays, hits, traversal);
        if self.cutouts {
            for (ray, hit) in rays.iter().zip(hits.iter_mut()) {
                *hit = self.past_cutouts(ray, *hit);
            }
        }
    }

    fn occluded_batch(&self, rays: &[Ray], occluded: &mut [bool], traversal: Traversal) {
        if self.cutouts {
            let mut hits = vec![None; rays.len()];
            self.intersect_batch(rays, &mut hits, traversal);
            for (o, h) in occluded.iter_mut().zip(hits) {
                *o = h.is_some();
            }
        } else {
            self.inner.occluded_batch(rays, occluded, traversal);
        }
    }
}

fn interpolate_uv(scene: &Scene, hit: &Hit) -> [f32; 2] {
    let [a, b, c] = scene.mesh.triangles[hit.primitive as usize].map(|k| scene.uvs[k as usize]);
    let w0 = 1.0 - hit.u - hit.v;
    [
        w0 * a[0] + hit.u * b[0] + hit.v * c[0],
        w0 * a[1] + hit.u * b[1] + hit.v * c[1],
    ]
}

/// What the integrator needs of a hit.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// World position.
    pub position: Vector3<f64>,
    /// Unit geometric normal `(v1 - v0) x (v2 - v0)` (not oriented to the ray).
    pub geometric_normal: Vector3<f64>,
    /// Unit shading normal (the interpolated vertex normal, or the geometric one),
    /// on the same side as `geometric_normal`.
    pub shading_normal: Vector3<f64>,
    /// Texture coordinates.
    pub uv: [f32; 2],
}

fn v3(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Per-scene tables that make [`SurfacePoint::from_hit`] cheap: unit geometric normals
/// per triangle, and whether any vertex has a shading normal or UVs matter.
pub struct SurfaceTables {
    normals: Vec<[f32; 3]>,
    smooth: bool,
    textured: bool,
}

impl SurfaceTables {
    /// Computes the tables of `scene` (in parallel).
    pub fn new(scene: &Scene) -> Self {
        use rayon::prelude::*;
        let normals = (0..scene.mesh.triangles.len())
            .into_par_iter()
            .map(|i| {
                let [a, b, c] = scene.mesh.corners(i).map(v3);
                let n = (b - a).cross(&(c - a));
                let len = n.norm();
                if len > 0.0 {
                    let n = n / len;
                    [n.x as f32, n.y as f32, n.z as f32]
                } else {
                    [0.0, 0.0, 1.0]
                }
            })
            .collect();
        SurfaceTables {
            normals,
            smooth: scene.normals.iter().any(|n| *n != [0.0; 3]),
            textured: scene
                .materials
                .iter()
                .any(|m| m.color_map.is_some() || m.alpha_map.is_some()),
        }
    }
}

impl SurfacePoint {
    /// The surface point of `hit` on `ray`.
    pub fn new(scene: &Scene, ray: &Ray, hit: &Hit) -> Self {
        Self::compute(scene, None, ray, hit)
    }

    /// [`SurfacePoint::new`] with precomputed tables.
    #[inline]
    pub fn from_hit(scene: &Scene, tables: &SurfaceTables, ray: &Ray, hit: &Hit) -> Self {
        Self::compute(scene, Some(tables), ray, hit)
    }

    #[inline]
    fn compute(scene: &Scene, tables: Option<&SurfaceTables>, ray: &Ray, hit: &Hit) -> Self {
        let tri = scene.mesh.triangles[hit.primitive as usize];
        let ng = match tables {
            Some(t) => v3(t.normals[hit.primitive as usize]),
            None => {
                let [a, b, c] = tri.map(|k| v3(scene.mesh.positions[k as usize]));
                (b - a).cross(&(c - a)).normalize()
            }
        };
        let (u, v) = (f64::from(hit.u), f64::from(hit.v));
        let shading = if tables.is_some_and(|t| !t.smooth) {
            ng
        } else {
            let [na, nb, nc] = tri.map(|k| v3(scene.normals[k as usize]));
            if na == Vector3::zeros() || nb == Vector3::zeros() || nc == Vector3::zeros() {
                ng
            } else {
                let n = na * (1.0 - u - v) + nb * u + nc * v;
                let len = n.norm();
                if len > 1e-9 && n.iter().all(|x| x.is_finite()) {
                    let n = n / len;
                    if n.dot(&ng) < 0.0 { -n } else { n }
                } else {
                    ng
                }
            }
        };
        let uv = if tables.is_some_and(|t| !t.textured) {
            [0.0; 2]
        } else {
            interpolate_uv(scene, hit)
        };
        SurfacePoint {
            position: v3(ray.origin) + v3(ray.direction) * f64::from(hit.t),
            geometric_normal: ng,
            shading_normal: shading,
            uv,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::{Backend, TriangleMesh, build};
    use crate::scene::Material;
    use crate::texture::Texture;

    #[test]
    fn cut_outs_let_rays_through_where_alpha_is_low() {
        // A front quad at z = 1 with a 2x2 alpha checker (holes top-left and bottom-right),
        // a back wall at z = 2.
        let mut s = Scene::default();
        let quad = |z: f32, size: f32| crate::scene::ShadedMesh {
            mesh: TriangleMesh {
                positions: vec![
                    [-size, -size, z],
                    [size, -size, z],
                    [size, size, z],
                    [-size, size, z],
                ],
                triangles: vec![[0, 1, 2], [0, 2, 3]],
            },
            normals: vec![],
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        };
        let checker = Texture::from_srgb8(
            2,
            2,
            &[
                255, 255, 255, 0, 255, 255, 255, 255, 255, 255, 255, 255, 255, 255, 255, 0,
            ],
            "checker",
        )
        .unwrap();
        let t = s.add_texture(checker);
        let id = nalgebra::Matrix4::identity();
        s.add_instance(
            &quad(1.0, 1.0),
            &id,
            Material::diffuse([0.5; 3]).with_alpha_map(t),
            1,
        );
        s.add_instance(&quad(2.0, 10.0), &id, Material::diffuse([0.5; 3]), 2);
        let inner = build(Backend::BruteForce, &s.mesh).unwrap();
        let caster = SceneCaster::new(&s, inner.as_ref());
        let depth_at = |x: f32, y: f32| {
            caster
                .intersect(&Ray::new([x, y, 0.0], [0.0, 0.0, 1.0]))
                .map(|h| h.t)
        };
        // uv = ((x + 1) / 2, (y + 1) / 2): texel (0, 0) is x, y < 0.
        assert_eq!(depth_at(-0.5, -0.5), Some(2.0));
        assert_eq!(depth_at(0.5, -0.5), Some(1.0));
        assert_eq!(depth_at(-0.5, 0.5), Some(1.0));
        assert_eq!(depth_at(0.5, 0.5), Some(2.0));
        assert!(caster.occluded(&Ray::new([0.5, -0.5, 0.0], [0.0, 0.0, 1.0])));
        let mut short = Ray::new([-0.5, -0.5, 0.0], [0.0, 0.0, 1.0]);
        short.tmax = 1.5;
        assert!(!caster.occluded(&short), "the shadow ray passes the hole");
        assert!(
            inner.occluded(&short),
            "the raw caster does not know about alpha"
        );
    }
}
