//! Scene-aware ray queries: alpha cut-outs on top of any [`RayCaster`], and the surface
//! point (position, geometric and shading normals, UV) of a hit.
//!
//! Cut-outs are deterministic: a hit whose material's alpha map is below 0.5 at the
//! hit's UV is skipped and the ray continues, for camera, bounce and shadow rays and for
//! ground-truth depth alike, so colour and depth always see the same surfaces.

use nalgebra::Vector3;

use crate::accel::{Hit, Ray, RayCaster, RayLanes, Traversal};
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

    fn intersect_lanes(&self, rays: RayLanes<'_>, hits: &mut [Option<Hit>], traversal: Traversal) {
        self.inner.intersect_lanes(rays, hits, traversal);
        if self.cutouts {
            for (i, hit) in hits.iter_mut().enumerate() {
                *hit = self.past_cutouts(&rays.ray(i), *hit);
            }
        }
    }

    /// With cut-outs, [`RayCaster::occluded_batch`] on the lanes as [`Ray`]s.
    fn occluded_lanes(&self, rays: RayLanes<'_>, occluded: &mut [bool], traversal: Traversal) {
        if self.cutouts {
            self.occluded_batch(&rays.to_rays(), occluded, traversal);
        } else {
            self.inner.occluded_lanes(rays, occluded, traversal);
        }
    }
}

fn interpolate_uv(scene: &Scene, hit: &Hit) -> [f32; 2] {
    let corners = scene.mesh.triangles[hit.primitive as usize].map(|k| scene.uvs[k as usize]);
    barycentric_uv(corners, hit)
}

/// The UV at the hit's barycentrics between the corners' UVs.
#[inline]
fn barycentric_uv([a, b, c]: [[f32; 2]; 3], hit: &Hit) -> [f32; 2] {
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
    /// Index of the triangle's material.
    pub material: u32,
    /// Whether the triangle is an area light (non-zero emission and area).
    pub emissive: bool,
}

fn v3(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// A double-precision vector rounded to single precision.
pub(crate) fn single(v: Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Everything [`SurfacePoint::from_hit`] reads of one triangle, in one cache line: a
/// hit costs one memory access instead of one per array (index, normals, UVs,
/// material, emission), which matters on scenes far larger than the caches.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct ShadingTriangle {
    /// Unit geometric normal (`[0, 0, 1]` for a degenerate triangle).
    normal: [f32; 3],
    /// Material index, with [`EMISSIVE`] and [`SMOOTH`] flags.
    material: u32,
    uv: [[f32; 2]; 3],
    /// Vertex normals in signed 16-bit fixed point (a step of 1 / 32767, about 3e-5).
    vertex_normals: [[i16; 3]; 3],
}

/// [`ShadingTriangle::material`] flag: the triangle emits and has area.
const EMISSIVE: u32 = 1 << 31;
/// [`ShadingTriangle::material`] flag: all three vertices have shading normals.
const SMOOTH: u32 = 1 << 30;
const MATERIAL_MASK: u32 = SMOOTH - 1;

/// A unit-vector component in 16-bit fixed point.
fn snorm16(x: f32) -> i16 {
    (x.clamp(-1.0, 1.0) * 32767.0).round() as i16
}

/// Per-scene tables that make [`SurfacePoint::from_hit`] cheap: the shading data of
/// every triangle packed together.
pub struct SurfaceTables {
    triangles: Vec<ShadingTriangle>,
}

impl SurfaceTables {
    /// Computes the tables of `scene` (in parallel). Panics if the scene has 2^30
    /// materials or more.
    pub fn new(scene: &Scene) -> Self {
        use rayon::prelude::*;
        assert!(
            scene.materials.len() <= MATERIAL_MASK as usize,
            "too many materials"
        );
        let triangles = scene
            .mesh
            .triangles
            .par_iter()
            .enumerate()
            .map(|(i, tri)| {
                let [a, b, c] = scene.mesh.corners(i).map(v3);
                let n = (b - a).cross(&(c - a));
                let len = n.norm();
                let normal = if len > 0.0 {
                    let n = n / len;
                    [n.x as f32, n.y as f32, n.z as f32]
                } else {
                    [0.0, 0.0, 1.0]
                };
                let mut material = scene.material_of[i];
                if len > 0.0 && scene.emission_of[i].iter().any(|e| *e != 0.0) {
                    material |= EMISSIVE;
                }
                let normals = tri.map(|k| scene.normals.get(k as usize).copied());
                let usable = |n: &Option<[f32; 3]>| {
                    n.is_some_and(|n| n != [0.0; 3] && n.iter().all(|x| x.is_finite()))
                };
                if normals.iter().all(usable) {
                    material |= SMOOTH;
                }
                ShadingTriangle {
                    normal,
                    material,
                    uv: tri.map(|k| scene.uvs.get(k as usize).copied().unwrap_or([0.0; 2])),
                    vertex_normals: normals.map(|n| n.unwrap_or([0.0; 3]).map(snorm16)),
                }
            })
            .collect();
        SurfaceTables { triangles }
    }
}

impl SurfaceTables {
    /// Hints the CPU to fetch what [`SurfacePoint::from_hit`] reads of triangle
    /// `primitive`.
    #[inline]
    pub fn prefetch(&self, primitive: u32) {
        crate::prefetch::prefetch(&self.triangles[primitive as usize]);
    }
}

impl SurfacePoint {
    /// The surface point of `hit` on `ray`, from the scene's arrays in full precision
    /// (the reference for [`SurfacePoint::from_hit`]).
    pub fn new(scene: &Scene, ray: &Ray, hit: &Hit) -> Self {
        let i = hit.primitive as usize;
        let tri = scene.mesh.triangles[i];
        let [a, b, c] = tri.map(|k| v3(scene.mesh.positions[k as usize]));
        let n = (b - a).cross(&(c - a));
        let area = n.norm();
        let ng = if area > 0.0 { n / area } else { Vector3::z() };
        let normals = tri.map(|k| v3(scene.normals[k as usize]));
        let shading = if normals.iter().any(|n| *n == Vector3::zeros()) {
            ng
        } else {
            interpolate_normal(normals, hit, &ng)
        };
        SurfacePoint {
            position: v3(ray.origin) + v3(ray.direction) * f64::from(hit.t),
            geometric_normal: ng,
            shading_normal: shading,
            uv: interpolate_uv(scene, hit),
            material: scene.material_of[i],
            emissive: area > 0.0 && scene.emission_of[i].iter().any(|e| *e != 0.0),
        }
    }

    /// [`SurfacePoint::new`] from the packed tables (vertex normals rounded to 16 bits).
    #[inline]
    pub fn from_hit(tables: &SurfaceTables, ray: &Ray, hit: &Hit) -> Self {
        let s = TriangleShading::of_hit(tables, hit);
        SurfacePoint {
            position: v3(ray.origin) + v3(ray.direction) * f64::from(hit.t),
            geometric_normal: s.geometric_normal,
            shading_normal: s.shading_normal,
            uv: s.uv,
            material: s.material,
            emissive: s.emissive,
        }
    }
}

/// A [`SurfacePoint`] but its position: what a hit's triangle alone gives (for the
/// wavefront, which computes positions on lanes, [`ray_point`]).
#[derive(Clone, Copy, Debug)]
pub struct TriangleShading {
    /// As [`SurfacePoint::geometric_normal`].
    pub geometric_normal: Vector3<f64>,
    /// As [`SurfacePoint::shading_normal`].
    pub shading_normal: Vector3<f64>,
    /// Texture coordinates.
    pub uv: [f32; 2],
    /// Index of the triangle's material.
    pub material: u32,
    /// Whether the triangle is an area light.
    pub emissive: bool,
}

impl TriangleShading {
    /// The shading of `hit` from the packed tables (inlined, so that the
    /// wavefront's SIMD clones compile it for their CPU too).
    #[inline(always)]
    pub fn of_hit(tables: &SurfaceTables, hit: &Hit) -> Self {
        let t = &tables.triangles[hit.primitive as usize];
        let ng = v3(t.normal);
        let shading = if t.material & SMOOTH == 0 {
            ng
        } else {
            let n = t
                .vertex_normals
                .map(|n| Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2])) / 32767.0);
            interpolate_normal(n, hit, &ng)
        };
        TriangleShading {
            geometric_normal: ng,
            shading_normal: shading,
            uv: barycentric_uv(t.uv, hit),
            material: t.material & MATERIAL_MASK,
            emissive: t.material & EMISSIVE != 0,
        }
    }
}

/// One coordinate of [`SurfacePoint::position`] rounded to single precision: `origin +
/// t direction` in double precision.
#[inline(always)]
pub(crate) fn ray_point(origin: f32, direction: f32, t: f32) -> f32 {
    (f64::from(origin) + f64::from(direction) * f64::from(t)) as f32
}

/// The unit interpolation of vertex normals `n` at the hit's barycentrics, turned to
/// the side of `ng` (`ng` itself where the interpolation vanishes or is not finite).
#[inline]
fn interpolate_normal(n: [Vector3<f64>; 3], hit: &Hit, ng: &Vector3<f64>) -> Vector3<f64> {
    let (u, v) = (f64::from(hit.u), f64::from(hit.v));
    let s = n[0] * (1.0 - u - v) + n[1] * u + n[2] * v;
    let len = s.norm();
    if len > 1e-9 && s.iter().all(|x| x.is_finite()) {
        let s = s / len;
        if s.dot(ng) < 0.0 { -s } else { s }
    } else {
        *ng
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
        // The same rays on lanes: the four quadrants, whole and as shadow segments.
        let (x, y) = ([-0.5, 0.5, -0.5, 0.5], [-0.5, -0.5, 0.5, 0.5]);
        let (z, dz) = ([0.0; 4], [1.0; 4]);
        let mut hits = [None; 4];
        let whole = RayLanes {
            origin: [&x, &y, &z],
            direction: [&z, &z, &dz],
            tmin: 0.0,
            tmax: f32::INFINITY,
        };
        caster.intersect_lanes(whole, &mut hits, Traversal::Fast);
        let depths = hits.map(|h| h.map(|h| h.t));
        assert_eq!(depths, [Some(2.0), Some(1.0), Some(1.0), Some(2.0)]);
        let mut occluded = [false; 4];
        let segments = RayLanes { tmax: 1.5, ..whole };
        caster.occluded_lanes(segments, &mut occluded, Traversal::Fast);
        assert_eq!(occluded, [false, true, true, false]);
    }

    #[test]
    fn packed_surface_points_match_the_full_precision_ones() {
        // Textured instances, a smooth sphere and a sphere light: every field matters.
        let scene = crate::fixtures::scenes::cornell_textured();
        let inner = build(Backend::BruteForce, &scene.mesh).unwrap();
        let tables = SurfaceTables::new(&scene);
        // From inside the room: towards the smooth sphere, the sphere light, anywhere.
        let targets = [[0.7, -0.3, -1.05], [-1.2, -0.8, 1.1], [0.0, 0.5, -1.0]];
        let (mut smooth, mut emissive, mut hits) = (0, 0, 0);
        for i in 0..3000u32 {
            let mut s = crate::sampler::PixelSampler::new(11, i, 0, 0);
            let (a, b, c) = (s.next_1d(), s.next_1d(), s.next_1d());
            let t = targets[i as usize % 3];
            let spread = [0.45, 0.12, 2.0][i as usize % 3];
            let d = [a, b, c].map(|x| spread * (2.0 * x - 1.0));
            let ray = Ray::new([0.0; 3], [t[0] + d[0], t[1] + d[1], t[2] + d[2]]);
            let Some(hit) = inner.intersect(&ray) else {
                continue;
            };
            hits += 1;
            let (full, packed) = (
                SurfacePoint::new(&scene, &ray, &hit),
                SurfacePoint::from_hit(&tables, &ray, &hit),
            );
            assert_eq!(full.position, packed.position);
            let on_lanes = [0, 1, 2].map(|k| ray_point(ray.origin[k], ray.direction[k], hit.t));
            assert_eq!(single(packed.position), on_lanes);
            assert!((full.geometric_normal - packed.geometric_normal).norm() < 1e-6);
            let dn = (full.shading_normal - packed.shading_normal).norm();
            assert!(dn < 1e-4, "shading normals differ by {dn}");
            assert!((full.uv[0] - packed.uv[0]).abs() < 1e-6);
            assert!((full.uv[1] - packed.uv[1]).abs() < 1e-6);
            assert_eq!(
                (full.material, full.emissive),
                (packed.material, packed.emissive)
            );
            assert_eq!(full.material, scene.material_of[hit.primitive as usize]);
            smooth += usize::from((full.shading_normal - full.geometric_normal).norm() > 1e-3);
            emissive += usize::from(full.emissive);
        }
        assert!(
            hits > 2900 && smooth > 500 && emissive > 0,
            "{hits} hits, {smooth} smooth, {emissive} emissive"
        );
    }
}
