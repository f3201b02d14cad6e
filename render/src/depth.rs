//! Exact pixel-centre z-depth: one ray per pixel centre, `0` where nothing is hit.

use rayon::prelude::*;
use rgbd::DepthImage;

use crate::accel::RayCaster;
use crate::camera::PinholeCamera;

/// Renders the z-depth image of `camera` (rows in parallel; the result does not
/// depend on the thread count).
pub fn render_depth(caster: &dyn RayCaster, camera: &PinholeCamera) -> DepthImage {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let mut depth = DepthImage::zeros(w, h);
    depth
        .data
        .par_chunks_mut(w as usize)
        .enumerate()
        .for_each(|(v, row)| {
            for (u, d) in row.iter_mut().enumerate() {
                let ray = camera.pixel_ray(u as u32, v as u32);
                *d = caster.intersect(&ray).map_or(0.0, |hit| hit.t);
            }
        });
    depth
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::{Backend, TriangleMesh, build};
    use rgbd::{Intrinsics, Pose};

    /// A large square at z = `d` in front of a camera at the origin looking along +z.
    fn wall(d: f32) -> TriangleMesh {
        TriangleMesh {
            positions: vec![
                [-50.0, -50.0, d],
                [50.0, -50.0, d],
                [50.0, 50.0, d],
                [-50.0, 50.0, d],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn a_fronto_parallel_plane_has_its_distance_in_every_pixel() {
        let camera = PinholeCamera {
            intrinsics: Intrinsics::PRIMESENSE_640X480.resized(160, 120),
            world_from_camera: Pose::identity(),
        };
        let mut backends = vec![Backend::Obvhs, Backend::BruteForce];
        if cfg!(feature = "embree") {
            backends.push(Backend::Embree);
        }
        for backend in backends {
            let caster = build(backend, &wall(2.5)).unwrap();
            let depth = render_depth(caster.as_ref(), &camera);
            let worst = depth
                .data
                .iter()
                .map(|d| (d - 2.5).abs())
                .fold(0.0f32, f32::max);
            eprintln!(
                "{backend}: {} misses",
                depth.data.iter().filter(|d| **d == 0.0).count()
            );
            assert!(worst < 1e-6, "{backend}: max |depth - 2.5| = {worst}");
        }
    }

    #[test]
    fn nothing_hit_is_zero_depth() {
        let camera = PinholeCamera {
            intrinsics: Intrinsics::PRIMESENSE_640X480.resized(16, 12),
            world_from_camera: Pose::identity(),
        };
        let caster = build(Backend::Obvhs, &wall(-2.0)).unwrap();
        assert!(
            render_depth(caster.as_ref(), &camera)
                .data
                .iter()
                .all(|d| *d == 0.0)
        );
    }
}
