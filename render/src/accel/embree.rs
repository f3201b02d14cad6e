//! The Embree 3 backend (the `embree3` crate over Debian's `libembree-dev`): one
//! triangle geometry. Single queries and [`Traversal::Watertight`] batches use a
//! robust (watertight) scene of medium build quality, so that ground-truth depth has
//! no cracks on shared edges; fast batches go through ray packets over a second,
//! non-robust scene of high build quality that shares the geometry and is built on
//! first use (path tracing casts tens of rays per pixel, so the slower build pays;
//! figures in `cargo bench -p render --bench raycast`). [`Traversal::Fast`] packets
//! have the CPU's vector width ([`PacketWidth`]); [`Traversal::FastCoherent`] ones
//! always 16 lanes, since a frustum of more rays that go the same way saves more
//! traversal steps (`cargo bench -p simgen --bench packet_width`).

mod packets;

use std::sync::OnceLock;

use embree3::{
    BufferUsage, BuildQuality, Device, Format, Geometry, GeometryKind, IntersectContext,
    Ray as EmRay, RayHit as EmRayHit, Scene, SceneFlags,
};

pub use packets::{PACKET_WIDTH_VARIABLE, PacketWidth};

use super::{AccelError, Backend, Hit, Ray, RayCaster, RayLanes, Traversal, TriangleMesh};

/// Embree over one mesh.
pub struct EmbreeCaster {
    robust: Scene<'static>,
    /// The non-robust scene of fast batches, over the same geometry (None when it
    /// could not be created: fast batches then use the robust scene).
    fast: OnceLock<Option<Scene<'static>>>,
    geometry: Option<Geometry<'static>>,
    device: Device,
    packet_width: PacketWidth,
}

fn backend_error(message: String) -> AccelError {
    AccelError::Backend {
        backend: Backend::Embree,
        message,
    }
}

impl EmbreeCaster {
    /// Builds the robust scene (medium quality); [`Traversal::Fast`] batches use
    /// packets of [`PacketWidth::from_environment`].
    pub fn new(mesh: &TriangleMesh) -> Result<Self, AccelError> {
        Self::with_packet_width(mesh, PacketWidth::from_environment())
    }

    /// [`EmbreeCaster::new`] with [`Traversal::Fast`] batches in packets of
    /// `packet_width`.
    pub fn with_packet_width(
        mesh: &TriangleMesh,
        packet_width: PacketWidth,
    ) -> Result<Self, AccelError> {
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
            packet_width,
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

    /// The packet width of a fast batch.
    fn width_for(&self, traversal: Traversal) -> PacketWidth {
        if traversal == Traversal::FastCoherent {
            PacketWidth::Sixteen
        } else {
            self.packet_width
        }
    }

    /// The lanes of the packets of [`Traversal::Fast`] batches.
    pub fn packet_width(&self) -> PacketWidth {
        self.packet_width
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
        let (scene, mut ctx) = (self.fast_scene(), Self::context(traversal));
        match self.width_for(traversal) {
            PacketWidth::Eight => packets::eight::intersect_batch(scene, &mut ctx, rays, hits),
            PacketWidth::Sixteen => packets::sixteen::intersect_batch(scene, &mut ctx, rays, hits),
        }
    }

    fn occluded_batch(&self, rays: &[Ray], occluded: &mut [bool], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            for (r, o) in rays.iter().zip(occluded.iter_mut()) {
                *o = self.occluded(r);
            }
            return;
        }
        let (scene, mut ctx) = (self.fast_scene(), Self::context(traversal));
        match self.width_for(traversal) {
            PacketWidth::Eight => packets::eight::occluded_batch(scene, &mut ctx, rays, occluded),
            PacketWidth::Sixteen => {
                packets::sixteen::occluded_batch(scene, &mut ctx, rays, occluded)
            }
        }
    }

    fn intersect_lanes(&self, rays: RayLanes<'_>, hits: &mut [Option<Hit>], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            return self.intersect_batch(&rays.to_rays(), hits, traversal);
        }
        let (scene, mut ctx) = (self.fast_scene(), Self::context(traversal));
        match self.width_for(traversal) {
            PacketWidth::Eight => packets::eight::intersect_lanes(scene, &mut ctx, &rays, hits),
            PacketWidth::Sixteen => packets::sixteen::intersect_lanes(scene, &mut ctx, &rays, hits),
        }
    }

    fn occluded_lanes(&self, rays: RayLanes<'_>, occluded: &mut [bool], traversal: Traversal) {
        if traversal == Traversal::Watertight || self.geometry.is_none() {
            return self.occluded_batch(&rays.to_rays(), occluded, traversal);
        }
        let (scene, mut ctx) = (self.fast_scene(), Self::context(traversal));
        match self.width_for(traversal) {
            PacketWidth::Eight => packets::eight::occluded_lanes(scene, &mut ctx, &rays, occluded),
            PacketWidth::Sixteen => {
                packets::sixteen::occluded_lanes(scene, &mut ctx, &rays, occluded)
            }
        }
    }
}
