//! Ray casting behind one trait, [`RayCaster`], with interchangeable backends: Embree 3
//! ([`embree`], feature `embree`), obvhs ([`obvhs_bvh`], pure Rust) and a brute-force
//! reference ([`brute::BruteForce`]) that the conformance tests compare both against.
//!
//! A scene is flattened into one world-space [`TriangleMesh`]; every backend is built
//! once from it and is `Send + Sync`, shared by reference across rayon threads.
//! Directions need not be unit length: `t` is in units of the direction, so a camera
//! ray whose camera-frame z component is 1 has `t` = z-depth.
//!
//! Batches come as [`Ray`]s or as [`RayLanes`] (structure-of-arrays rays over one
//! interval, the path tracer's layout), with the same answers either way.

pub mod brute;
#[cfg(test)]
mod conformance;
#[cfg(feature = "embree")]
pub mod embree;
pub mod obvhs_bvh;

use std::fmt;

/// A ray `origin + t * direction`, `t` in `[tmin, tmax]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// World-space origin.
    pub origin: [f32; 3],
    /// World-space direction (any non-zero length).
    pub direction: [f32; 3],
    /// Nearest accepted `t`.
    pub tmin: f32,
    /// Farthest accepted `t`.
    pub tmax: f32,
}

impl Ray {
    /// A ray over `[0, inf)`.
    pub fn new(origin: [f32; 3], direction: [f32; 3]) -> Self {
        Ray {
            origin,
            direction,
            tmin: 0.0,
            tmax: f32::INFINITY,
        }
    }
}

/// Rays in structure-of-arrays form over one interval `[tmin, tmax]`: the layout of a
/// wavefront's lanes and of Embree's packets, which a backend can then fill by copying
/// whole blocks instead of transposing [`Ray`]s.
#[derive(Clone, Copy, Debug)]
pub struct RayLanes<'a> {
    /// Origins' x, y and z, one element per ray (all of one length).
    pub origin: [&'a [f32]; 3],
    /// Directions' x, y and z, as long as `origin`.
    pub direction: [&'a [f32]; 3],
    /// Nearest accepted `t` of every ray.
    pub tmin: f32,
    /// Farthest accepted `t` of every ray.
    pub tmax: f32,
}

impl RayLanes<'_> {
    /// Number of rays.
    pub fn len(&self) -> usize {
        self.origin[0].len()
    }

    /// True without rays.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Ray `i`.
    #[inline]
    pub fn ray(&self, i: usize) -> Ray {
        Ray {
            origin: self.origin.map(|c| c[i]),
            direction: self.direction.map(|c| c[i]),
            tmin: self.tmin,
            tmax: self.tmax,
        }
    }

    /// The rays as [`Ray`]s.
    pub fn to_rays(&self) -> Vec<Ray> {
        (0..self.len()).map(|i| self.ray(i)).collect()
    }
}

/// The closest intersection of a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Index of the triangle in the mesh.
    pub primitive: u32,
    /// Barycentric coordinates (Embree's convention): the hit is
    /// `(1 - u - v) v0 + u v1 + v v2`.
    pub u: f32,
    /// See `u`.
    pub v: f32,
}

/// Indexed triangles in world space.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices, three per triangle.
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// The three corners of triangle `i`.
    #[inline]
    pub fn corners(&self, i: usize) -> [[f32; 3]; 3] {
        let [a, b, c] = self.triangles[i];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Appends another mesh.
    pub fn append(&mut self, other: &TriangleMesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// Checks indices and finiteness; degenerate (zero-area) triangles are allowed,
    /// since every backend simply never hits them.
    pub fn validate(&self) -> Result<(), MeshError> {
        let n = self.positions.len() as u32;
        if let Some((i, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&k| k >= n))
        {
            return Err(MeshError::Index {
                triangle: i,
                indices: *t,
                vertices: n,
            });
        }
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| p.iter().any(|c| !c.is_finite()))
        {
            return Err(MeshError::NotFinite {
                vertex: i,
                position: self.positions[i],
            });
        }
        Ok(())
    }
}

/// What [`TriangleMesh::validate`] found wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// A triangle names a vertex that does not exist.
    #[error("triangle {triangle} indexes {indices:?} but there are {vertices} vertices")]
    Index {
        /// The triangle.
        triangle: usize,
        /// Its vertex indices.
        indices: [u32; 3],
        /// How many vertices the mesh has.
        vertices: u32,
    },
    /// A vertex with a NaN or infinite coordinate.
    #[error("vertex {vertex} is not finite: {position:?}")]
    NotFinite {
        /// The vertex.
        vertex: usize,
        /// Its position.
        position: [f32; 3],
    },
}

/// Closest-hit and occlusion queries over a built scene.
pub trait RayCaster: Send + Sync {
    /// Backend name (`embree`, `obvhs`, `brute-force`).
    fn name(&self) -> &'static str;

    /// The closest hit within `[tmin, tmax]`, if any.
    fn intersect(&self, ray: &Ray) -> Option<Hit>;

    /// True when anything is hit within `[tmin, tmax]`.
    fn occluded(&self, ray: &Ray) -> bool;

    /// [`RayCaster::intersect`] for many rays. With [`Traversal::Watertight`] every
    /// answer equals the single query's; with [`Traversal::Fast`] a backend may use a
    /// faster, non-watertight traversal (Embree: 16-wide packets without the robust
    /// flag), whose answers differ only on rays that graze an edge within f32 rounding
    /// (the conformance suite holds both modes to the same brute-force tolerances).
    fn intersect_batch(&self, rays: &[Ray], hits: &mut [Option<Hit>], traversal: Traversal) {
        let _ = traversal;
        for (r, h) in rays.iter().zip(hits.iter_mut()) {
            *h = self.intersect(r);
        }
    }

    /// [`RayCaster::occluded`] for many rays, under the same contract as
    /// [`RayCaster::intersect_batch`].
    fn occluded_batch(&self, rays: &[Ray], occluded: &mut [bool], traversal: Traversal) {
        let _ = traversal;
        for (r, o) in rays.iter().zip(occluded.iter_mut()) {
            *o = self.occluded(r);
        }
    }

    /// [`RayCaster::intersect_batch`] on rays in lanes, with the same answers (the
    /// default converts the lanes to [`Ray`]s).
    fn intersect_lanes(&self, rays: RayLanes<'_>, hits: &mut [Option<Hit>], traversal: Traversal) {
        self.intersect_batch(&rays.to_rays(), hits, traversal);
    }

    /// [`RayCaster::occluded_batch`] on rays in lanes, with the same answers.
    fn occluded_lanes(&self, rays: RayLanes<'_>, occluded: &mut [bool], traversal: Traversal) {
        self.occluded_batch(&rays.to_rays(), occluded, traversal);
    }
}

/// What a batch query may trade for speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Traversal {
    /// Exactly the single queries' answers (Embree's robust mode): for ground-truth
    /// depth, which must have no cracks on shared edges.
    Watertight,
    /// The backend's fastest traversal: for path-tracing rays, where a grazing ray
    /// slipping through an edge once in millions changes nothing visible.
    Fast,
    /// [`Traversal::Fast`] for rays that run close together, such as one pixel's
    /// camera rays in a row of the batch (Embree then traces each packet's rays of
    /// one direction octant through one frustum).
    FastCoherent,
}

/// Two casters as one: `base` over a scene's first triangles and a small `overlay`
/// (per-frame lights) whose primitive `i` is the scene's triangle `overlay_offset + i`.
/// The closest hit of either wins; rebuilding only the overlay lets frames of one
/// scene move their lights without rebuilding the scene's BVH.
pub struct Layered<'a> {
    /// The scene's static triangles.
    pub base: &'a dyn RayCaster,
    /// The per-frame triangles.
    pub overlay: Box<dyn RayCaster>,
    /// Index of the overlay's first triangle in the scene.
    pub overlay_offset: u32,
}

impl RayCaster for Layered<'_> {
    fn name(&self) -> &'static str {
        self.base.name()
    }

    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let first = self.base.intersect(ray);
        let mut r = *ray;
        if let Some(h) = &first {
            r.tmax = h.t;
        }
        match self.overlay.intersect(&r) {
            Some(mut h) if first.is_none_or(|f| h.t < f.t) => {
                h.primitive += self.overlay_offset;
                Some(h)
            }
            _ => first,
        }
    }

    fn occluded(&self, ray: &Ray) -> bool {
        self.base.occluded(ray) || self.overlay.occluded(ray)
    }

    fn intersect_batch(&self, rays: &[Ray], hits: &mut [Option<Hit>], traversal: Traversal) {
        self.base.intersect_batch(rays, hits, traversal);
        self.overlay_hits(|i| rays[i], hits);
    }

    fn occluded_batch(&self, rays: &[Ray], occluded: &mut [bool], traversal: Traversal) {
        self.base.occluded_batch(rays, occluded, traversal);
        self.overlay_occluded(|i| rays[i], occluded);
    }

    fn intersect_lanes(&self, rays: RayLanes<'_>, hits: &mut [Option<Hit>], traversal: Traversal) {
        self.base.intersect_lanes(rays, hits, traversal);
        self.overlay_hits(|i| rays.ray(i), hits);
    }

    fn occluded_lanes(&self, rays: RayLanes<'_>, occluded: &mut [bool], traversal: Traversal) {
        self.base.occluded_lanes(rays, occluded, traversal);
        self.overlay_occluded(|i| rays.ray(i), occluded);
    }
}

impl Layered<'_> {
    /// Replaces the base's closest hits `hits` of the rays `ray(i)` by the overlay's
    /// where those are closer.
    fn overlay_hits(&self, ray: impl Fn(usize) -> Ray, hits: &mut [Option<Hit>]) {
        for (i, hit) in hits.iter_mut().enumerate() {
            let mut r = ray(i);
            if let Some(h) = hit {
                r.tmax = h.t;
            }
            if let Some(mut h) = self.overlay.intersect(&r)
                && hit.is_none_or(|f| h.t < f.t)
            {
                h.primitive += self.overlay_offset;
                *hit = Some(h);
            }
        }
    }

    /// Adds the overlay's occlusion of the rays `ray(i)` to the base's, `occluded`.
    fn overlay_occluded(&self, ray: impl Fn(usize) -> Ray, occluded: &mut [bool]) {
        for (i, o) in occluded.iter_mut().enumerate() {
            *o = *o || self.overlay.occluded(&ray(i));
        }
    }
}

/// The backends a run can choose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// Embree 3 (robust mode, medium build quality).
    Embree,
    /// obvhs CWBVH (medium build).
    Obvhs,
    /// Every triangle for every ray (tests only: O(n) per ray).
    BruteForce,
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Backend::Embree => "embree",
            Backend::Obvhs => "obvhs",
            Backend::BruteForce => "brute-force",
        })
    }
}

/// Why a scene could not be built.
#[derive(Debug, thiserror::Error)]
pub enum AccelError {
    /// The mesh is malformed.
    #[error("invalid mesh: {0}")]
    InvalidMesh(MeshError),
    /// The backend is not compiled in.
    #[error("backend {0} is not available in this build (enable the `embree` feature)")]
    Unavailable(Backend),
    /// The backend failed.
    #[error("{backend}: {message}")]
    Backend {
        /// Which backend.
        backend: Backend,
        /// What it said.
        message: String,
    },
}

/// Builds `backend` over `mesh`.
pub fn build(backend: Backend, mesh: &TriangleMesh) -> Result<Box<dyn RayCaster>, AccelError> {
    mesh.validate().map_err(AccelError::InvalidMesh)?;
    Ok(match backend {
        Backend::BruteForce => Box::new(brute::BruteForce::new(mesh.clone())),
        Backend::Obvhs => Box::new(obvhs_bvh::ObvhsCaster::new(mesh)),
        #[cfg(feature = "embree")]
        Backend::Embree => Box::new(embree::EmbreeCaster::new(mesh)?),
        #[cfg(not(feature = "embree"))]
        Backend::Embree => return Err(AccelError::Unavailable(backend)),
    })
}

/// Möller–Trumbore in double precision: `(t, u, v)` of a ray and a triangle, or `None`
/// (also for hits outside `[tmin, tmax]` and for zero-area triangles, which no
/// backend hits).
#[inline]
pub fn intersect_triangle(ray: &Ray, tri: &[[f32; 3]; 3]) -> Option<(f64, f64, f64)> {
    let p = |a: [f32; 3]| nalgebra::Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
    let (o, d) = (p(ray.origin), p(ray.direction));
    let (v0, v1, v2) = (p(tri[0]), p(tri[1]), p(tri[2]));
    let e1 = v1 - v0;
    let e2 = v2 - v0;
    if e1.cross(&e2) == nalgebra::Vector3::zeros() {
        return None;
    }
    let pv = d.cross(&e2);
    let det = e1.dot(&pv);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let tv = o - v0;
    let u = tv.dot(&pv) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = tv.cross(&e1);
    let v = d.dot(&qv) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(&qv) * inv;
    (t >= f64::from(ray.tmin) && t <= f64::from(ray.tmax)).then_some((t, u, v))
}
