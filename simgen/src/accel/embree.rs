//! The Embree 3 backend (the `embree3` crate over Debian's `libembree-dev`): one
//! triangle geometry. Single queries and [`Traversal::Watertight`] batches use a
//! robust (watertight) scene of medium build quality, so that ground-truth depth has
//! no cracks on shared edges; [`Traversal::Fast`] batches go through 16-wide packets
//! over a second, non-robust scene of high build quality that shares the geometry
//! and is built on first use (path tracing casts tens of rays per pixel, so the
//! slower build pays; figures in `cargo bench -p simgen --bench raycast`).

use std::sync::OnceLock;

use embree3::{
    BufferUsage, BuildQuality, Device, Format, Geometry, GeometryKind, Hit16, IntersectContext,
    Ray as EmRay, Ray16, RayHit as EmRayHit, RayHit16, Scene, SceneFlags, ValidMask, ValidMaskN,
};

use super::{AccelError, Backend, Hit, Ray, RayCaster, RayLanes, Traversal, TriangleMesh};

/// The packet width of fast batches.
const LANES: usize = 16;

/// A packet's lane mask, 64-byte aligned as `rtcIntersect16` requires (the crate's
/// `ValidMaskN` is only 16-byte aligned).
#[repr(C, align(64))]
struct Lanes(ValidMaskN<LANES>);

/// Embree over one mesh.
pub struct EmbreeCaster {
    robust: Scene<'static>,
    /// The non-robust scene of fast batches, over the same geometry (None when it
    /// could not be created: fast batches then use the robust scene).
    fast: OnceLock<Option<Scene<'static>>>,
    geometry: Option<Geometry<'static>>,
    device: Device,
}

fn backend_error(message: String) -> AccelError {
    AccelError::Backend {
        backend: Backend::Embree,
        message,
    }
}

impl EmbreeCaster {
    /// Builds the robust scene (medium quality).
    pub fn new(mesh: &TriangleMesh) -> Result<Self, AccelError> {
        let device =
            Device::new().map_err(|e| backend_error(format!("device creation failed: {e:?}")))?;
        let geometry = if mesh.triangles.is_empty() {
            None
        } else {
            let mut geom = device
                .create_geometry(GeometryKind::TRIANGLE)
                .map_err(|e| backend_error(format!("geometry creation failed: {e:?}")))?;
            geom.set_new_buffer::<[f32; 3]>(
                BufferUsage::VERTEX,
                0,
                Format::FLOAT3,
                12,
                mesh.positions.len(),
            )
            .map_err(|e| backend_error(format!("vertex buffer: {e:?}")))?
            .copy_from_slice(&mesh.positions);
            geom.set_new_buffer::<[u32; 3]>(
                BufferUsage::INDEX,
                0,
                Format::UINT3,
                12,
                mesh.triangles.len(),
            )
            .map_err(|e| backend_error(format!("index buffer: {e:?}")))?
            .copy_from_slice(&mesh.triangles);
            Some(geom.commit())
        };
        let robust = Self::scene(
            &device,
            geometry.as_ref(),
            SceneFlags::ROBUST,
            BuildQuality::MEDIUM,
        )?;
        Ok(EmbreeCaster {
            robust,
            fast: OnceLock::new(),
            geometry,
            device,
        })
    }

    fn scene(
        device: &Device,
        geometry: Option<&Geometry<'static>>,
        flags: SceneFlags,
        quality: BuildQuality,
    ) -> Result<Scene<'static>, AccelError> {
        let mut scene = device
            .create_scene()
            .map_err(|e| backend_error(format!("scene creation failed: {e:?}")))?;
        if let Some(g) = geometry {
            scene.attach_geometry(g);
        }
        scene.set_flags(flags);
        scene.set_build_quality(quality);
        scene.commit();
        Ok(scene)
    }

    fn fast_scene(&self) -> &Scene<'static> {
        self.fast
            .get_or_init(|| {
                Self::scene(
                    &self.device,
                    self.geometry.as_ref(),
                    SceneFlags::NONE,
                    BuildQuality::HIGH,
                )
                .map_err(|e| log::warn!("{e}; fast batches use the robust scene"))
                .ok()
            })
            .as_ref()
            .unwrap_or(&self.robust)
    }

    /// Embree's traversal hint for a fast batch.
    fn context(traversal: Traversal) -> IntersectContext {
        if traversal == Traversal::FastCoherent {
            IntersectContext::coherent()
        } else {
            IntersectContext::incoherent()
        }
    }

    #[inline]
    fn em_ray(ray: &Ray) -> EmRay {
        EmRay::segment(ray.origin, ray.direction, ray.tmin, ray.tmax)
    }

    /// Up to 16 rays as an Embree packet, with the mask of the lanes in use.
    fn packet(rays: &[Ray]) -> (Ray16, Lanes) {
        let mut p = Ray16::empty();
        let mut valid = [ValidMask::Invalid; LANES];
        for (i, r) in rays.iter().enumerate() {
            [p.org_x[i], p.org_y[i], p.org_z[i]] = r.origin;
            [p.dir_x[i], p.dir_y[i], p.dir_z[i]] = r.direction;
            p.tnear[i] = r.tmin;
            p.tfar[i] = r.tmax;
            valid[i] = ValidMask::Valid;
        }
        (p, Lanes(ValidMaskN::new(valid)))
    }

    /// Loads rays `start..start + m` of `rays` (`m` at most 16) into packet `p` by
    /// copying whole lanes, with the mask of the lanes in use. The lanes past `m` keep
    /// what they held and are masked off.
    #[inline]
    fn load_lanes(p: &mut Ray16, rays: &RayLanes<'_>, start: usize, m: usize) -> Lanes {
        let [ox, oy, oz] = rays.origin.map(|c| &c[start..start + m]);
        let [dx, dy, dz] = rays.direction.map(|c| &c[start..start + m]);
        p.org_x[..m].copy_from_slice(ox);
        p.org_y[..m].copy_from_slice(oy);
        p.org_z[..m].copy_from_slice(oz);
        p.dir_x[..m].copy_from_slice(dx);
        p.dir_y[..m].copy_from_slice(dy);
        p.dir_z[..m].copy_from_slice(dz);
        p.tnear = [rays.tmin; LANES];
        p.tfar = [rays.tmax; LANES];
        Lanes(ValidMaskN::new(std::array::from_fn(|i| {
            if i < m {
                ValidMask::Valid
            } else {
                ValidMask::Invalid
            }
        })))
    }

    /// The packet's closest hits, into `hits` (one per lane in use).
    #[inline]
    fn unload_hits(p: &RayHit16, hits: &mut [Option<Hit>]) {
        for (i, h) in hits.iter_mut().enumerate() {
            *h = (p.hit.geomID[i] != u32::MAX).then(|| Hit {
                t: p.ray.tfar[i],
                primitive: p.hit.primID[i],
                u: p.hit.u[i],
                v: p.hit.v[i],
            });
        }
    }
}

impl RayCaster for EmbreeCaster {
    fn name(&self) -> &'static str {
        "embree"
    }

    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let mut ctx = IntersectContext::incoherent();
        let mut rh = EmRayHit::from(Self::em_ray(ray));
        self.robust.intersect(&mut ctx, &mut rh);
        rh.hit.is_valid().then_some(Hit {
            t: rh.ray.tfar,
            primitive: rh.hit.primID,
            u: rh.hit.u,
            v: rh.hit.v,
        })
    }

    fn occluded(&self, ray: &Ray) -> bool {
        let mut ctx = IntersectContext::incoherent();
        let mut r = Self::em_ray(ray);
        self.robust.occluded(&mut ctx, &mut r)
    }

    fn intersect_batch(&self, rays: &[Ray], hits: &mut [Option<Hit>], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            for (r, h) in rays.iter().zip(hits.iter_mut()) {
                *h = self.intersect(r);
            }
            return;
        }
        let scene = self.fast_scene();
        let mut ctx = Self::context(traversal);
        for (rays, hits) in rays.chunks(LANES).zip(hits.chunks_mut(LANES)) {
            let (ray, valid) = Self::packet(rays);
            let mut p = RayHit16 {
                ray,
                hit: Hit16::new(),
            };
            scene.intersect16(&mut ctx, &mut p, &valid.0);
            Self::unload_hits(&p, hits);
        }
    }

    fn occluded_batch(&self, rays: &[Ray], occluded: &mut [bool], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            for (r, o) in rays.iter().zip(occluded.iter_mut()) {
                *o = self.occluded(r);
            }
            return;
        }
        let scene = self.fast_scene();
        let mut ctx = Self::context(traversal);
        for (rays, occluded) in rays.chunks(LANES).zip(occluded.chunks_mut(LANES)) {
            let (mut p, valid) = Self::packet(rays);
            scene.occluded16(&mut ctx, &mut p, &valid.0);
            for (i, o) in occluded.iter_mut().enumerate() {
                *o = p.tfar[i] == f32::NEG_INFINITY;
            }
        }
    }

    /// Packets filled lane by lane from the arrays, one packet reused throughout.
    fn intersect_lanes(&self, rays: RayLanes<'_>, hits: &mut [Option<Hit>], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            return self.intersect_batch(&rays.to_rays(), hits, traversal);
        }
        let scene = self.fast_scene();
        let mut ctx = Self::context(traversal);
        let mut p = RayHit16 {
            ray: Ray16::empty(),
            hit: Hit16::new(),
        };
        for (k, hits) in hits[..rays.len()].chunks_mut(LANES).enumerate() {
            let valid = Self::load_lanes(&mut p.ray, &rays, k * LANES, hits.len());
            p.hit.geomID = [u32::MAX; LANES];
            scene.intersect16(&mut ctx, &mut p, &valid.0);
            Self::unload_hits(&p, hits);
        }
    }

    fn occluded_lanes(&self, rays: RayLanes<'_>, occluded: &mut [bool], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            return self.occluded_batch(&rays.to_rays(), occluded, traversal);
        }
        let scene = self.fast_scene();
        let mut ctx = Self::context(traversal);
        let mut p = Ray16::empty();
        for (k, occluded) in occluded[..rays.len()].chunks_mut(LANES).enumerate() {
            let valid = Self::load_lanes(&mut p, &rays, k * LANES, occluded.len());
            scene.occluded16(&mut ctx, &mut p, &valid.0);
            for (o, tfar) in occluded.iter_mut().zip(p.tfar) {
                *o = tfar == f32::NEG_INFINITY;
            }
        }
    }
}
