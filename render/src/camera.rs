//! The OpenCV pinhole camera, built from `rgbd::Intrinsics` and `world_from_camera`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rgbd::{Intrinsics, Pose};

use crate::accel::Ray;

/// A pinhole camera: x right, y down, z forward; pixel `(u, v)` centred at `(u, v)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Intrinsics of the image.
    pub intrinsics: Intrinsics,
    /// Camera-to-world pose.
    pub world_from_camera: Pose,
}

impl PinholeCamera {
    /// The world-space ray through image point `(u, v)` (pixel coordinates). Its
    /// direction has camera-frame z component 1, so the hit's `t` is its z-depth.
    pub fn ray(&self, u: f64, v: f64) -> Ray {
        let k = &self.intrinsics;
        let d_cam = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let d = self.world_from_camera.rotation() * d_cam;
        let o = self.world_from_camera.translation();
        Ray::new(
            [o.x as f32, o.y as f32, o.z as f32],
            [d.x as f32, d.y as f32, d.z as f32],
        )
    }

    /// The ray through the centre of pixel `(u, v)`.
    pub fn pixel_ray(&self, u: u32, v: u32) -> Ray {
        self.ray(f64::from(u), f64::from(v))
    }
}

/// The camera rays of image points in plain arithmetic, for the wavefront's SIMD lanes:
/// the same bits as [`PinholeCamera::ray`] with its direction normalised
/// (nalgebra's quaternion rotation and normalisation written out operation for
/// operation).
#[derive(Clone, Copy, Debug)]
pub struct RayGenerator {
    /// The rotation's quaternion: scalar, then vector part.
    w: f64,
    q: [f64; 3],
    /// `cx, cy, fx, fy`.
    k: [f64; 4],
    /// The camera centre.
    pub origin: [f32; 3],
}

impl RayGenerator {
    /// The generator of `camera`'s rays.
    pub fn new(camera: &PinholeCamera) -> Self {
        let r = camera.world_from_camera.rotation();
        let o = camera.world_from_camera.translation();
        let k = &camera.intrinsics;
        RayGenerator {
            w: r.w,
            q: [r.i, r.j, r.k],
            k: [k.cx, k.cy, k.fx, k.fy],
            origin: [o.x as f32, o.y as f32, o.z as f32],
        }
    }

    /// The unit world direction of the ray through image point `(u, v)`.
    #[inline(always)]
    pub fn unit_direction(&self, u: f64, v: f64) -> [f32; 3] {
        let [cx, cy, fx, fy] = self.k;
        let r = [(u - cx) / fx, (v - cy) / fy, 1.0];
        let t = cross(self.q, r).map(|x| x * 2.0);
        let c = cross(self.q, t);
        let d = [0, 1, 2].map(|i| (t[i] * self.w + c[i] + r[i]) as f32);
        let d = d.map(f64::from);
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d.map(|x| (x / norm) as f32)
    }
}

#[inline(always)]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// An OpenCV camera at `eye` looking at `target`, world z up (camera y points down).
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Pose {
    let forward = (target - eye).normalize();
    let up = if forward.z.abs() > 0.999 {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let right = forward.cross(&up).normalize();
    let down = forward.cross(&right);
    let m = Matrix3::from_columns(&[right, down, forward]);
    Pose::from_parts(UnitQuaternion::from_matrix(&m), eye)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_gives_the_camera_rays_bit_for_bit() {
        let camera = PinholeCamera {
            intrinsics: Intrinsics::PRIMESENSE_640X480,
            world_from_camera: look_at(Vector3::new(0.3, -1.2, 2.5), Vector3::new(0.1, 0.2, -0.4)),
        };
        let g = RayGenerator::new(&camera);
        for i in 0..5000 {
            let (u, v) = (f64::from(i % 640) + 0.37, f64::from(i / 11) * 0.93);
            let ray = camera.ray(u, v);
            let d = Vector3::new(ray.direction[0], ray.direction[1], ray.direction[2])
                .map(f64::from)
                .normalize();
            let expected = [d.x as f32, d.y as f32, d.z as f32];
            assert_eq!(
                g.unit_direction(u, v).map(f32::to_bits),
                expected.map(f32::to_bits)
            );
            assert_eq!(g.origin, ray.origin);
        }
    }

    #[test]
    fn look_at_is_opencv() {
        let p = look_at(Vector3::new(0.0, -2.0, 0.0), Vector3::zeros());
        // Camera z looks along +y (towards the target), camera y points down (-z world).
        let r = p.rotation_matrix();
        assert!((r.column(2) - Vector3::y()).norm() < 1e-12);
        assert!((r.column(1) + Vector3::z()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }
}
