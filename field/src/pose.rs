//! Learnable pose corrections (METHOD-SOURCES.md §5.4): per keyframe a quaternion
//! `(w, x, y, z)` and a translation, as Co-SLAM's ScanNet setting, composed on the right
//! of the current estimate: `world_from_camera = base * delta`, so the rotation turns
//! about the camera centre and the translation is in camera axes. The quaternion is
//! normalised inside the rotation formula (pytorch3d's `quaternion_to_matrix`, dividing by
//! `|q|^2`), so Adam may move it freely off the unit sphere.
//!
//! Rotation and translation are two parameters so that each gets its own learning rate.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rgbd::Pose;
use tch::{Device, Kind, Tensor};

use crate::tensor::{from_host, to_host};

/// Pose corrections of `k` keyframes, identity at creation.
#[derive(Debug)]
pub struct PoseDeltas {
    /// `[k, 4]` quaternions `(w, x, y, z)`.
    pub rotation: Tensor,
    /// `[k, 3]` translations, metres, camera axes.
    pub translation: Tensor,
}

impl PoseDeltas {
    /// `k` identity corrections, as parameters.
    pub fn identity(k: usize, device: Device) -> Self {
        let q: Vec<f32> = (0..k).flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
        PoseDeltas {
            rotation: from_host(&q, &[k, 4], device).set_requires_grad(true),
            translation: Tensor::zeros([k as i64, 3], (Kind::Float, device))
                .set_requires_grad(true),
        }
    }

    /// Corrections with the given rows, as parameters.
    pub fn from_rows(rotation: &[[f32; 4]], translation: &[[f32; 3]], device: Device) -> Self {
        let k = rotation.len();
        let q: Vec<f32> = rotation.iter().flatten().copied().collect();
        let t: Vec<f32> = translation.iter().flatten().copied().collect();
        PoseDeltas {
            rotation: from_host(&q, &[k, 4], device).set_requires_grad(true),
            translation: from_host(&t, &[k, 3], device).set_requires_grad(true),
        }
    }

    /// The same corrections sharing the tensors.
    pub fn shallow_clone(&self) -> Self {
        PoseDeltas {
            rotation: self.rotation.shallow_clone(),
            translation: self.translation.shallow_clone(),
        }
    }

    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.rotation.size()[0] as usize
    }

    /// True when there are no keyframes.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Rotation matrices `[k, 3, 3]` of the corrections, in the graph.
    pub fn rotation_matrices(&self) -> Tensor {
        quaternion_to_matrix(&self.rotation)
    }

    /// `(rotation [k, 3, 3], translation [k, 3])` of `world_from_camera = base * delta` for
    /// the given `bases`, in the graph.
    pub fn compose(&self, bases: &[Pose]) -> (Tensor, Tensor) {
        let k = self.len();
        assert_eq!(bases.len(), k, "one base pose per correction");
        let (r0, t0) = pose_tensors(bases, self.rotation.device());
        let rd = self.rotation_matrices();
        let rotation = r0.matmul(&rd);
        let td = self.translation.reshape([k as i64, 3, 1]);
        let translation = r0.matmul(&td).reshape([k as i64, 3]) + t0;
        (rotation, translation)
    }

    /// The corrected poses on the host: `base * delta` per keyframe.
    pub fn apply(&self, bases: &[Pose]) -> Vec<Pose> {
        let q = to_host(&self.rotation);
        let t = to_host(&self.translation);
        bases
            .iter()
            .enumerate()
            .map(|(i, base)| {
                let quat = Quaternion::new(
                    f64::from(q[4 * i]),
                    f64::from(q[4 * i + 1]),
                    f64::from(q[4 * i + 2]),
                    f64::from(q[4 * i + 3]),
                );
                let delta = Pose::from_parts(
                    UnitQuaternion::from_quaternion(quat),
                    Vector3::new(
                        f64::from(t[3 * i]),
                        f64::from(t[3 * i + 1]),
                        f64::from(t[3 * i + 2]),
                    ),
                );
                Pose(base.0 * delta.0)
            })
            .collect()
    }
}

/// Constant `(rotation [k, 3, 3], translation [k, 3])` tensors of host poses.
pub fn pose_tensors(poses: &[Pose], device: Device) -> (Tensor, Tensor) {
    let k = poses.len();
    let mut r = Vec::with_capacity(9 * k);
    let mut t = Vec::with_capacity(3 * k);
    for p in poses {
        let m = p.rotation_matrix();
        for row in 0..3 {
            for col in 0..3 {
                r.push(m[(row, col)] as f32);
            }
        }
        t.extend(p.translation().iter().map(|v| *v as f32));
    }
    (
        from_host(&r, &[k, 3, 3], device),
        from_host(&t, &[k, 3], device),
    )
}

/// pytorch3d's `quaternion_to_matrix` on `[k, 4]` `(w, x, y, z)` rows: `[k, 3, 3]`.
pub fn quaternion_to_matrix(q: &Tensor) -> Tensor {
    let k = q.size()[0];
    let c = |i: i64| q.narrow(1, i, 1);
    let (r, i, j, kk) = (c(0), c(1), c(2), c(3));
    let norm2 = (q * q).sum_dim_intlist(Some([1i64].as_slice()), true, Kind::Float);
    let s = norm2.reciprocal() * 2.0;
    let one = |t: Tensor| 1.0 - t;
    let entries = [
        one(&s * (&j * &j + &kk * &kk)),
        &s * (&i * &j - &kk * &r),
        &s * (&i * &kk + &j * &r),
        &s * (&i * &j + &kk * &r),
        one(&s * (&i * &i + &kk * &kk)),
        &s * (&j * &kk - &i * &r),
        &s * (&i * &kk - &j * &r),
        &s * (&j * &kk + &i * &r),
        one(&s * (&i * &i + &j * &j)),
    ];
    Tensor::cat(&entries, 1).reshape([k, 3, 3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::pose::rotation_about;

    #[test]
    fn quaternion_matrices_match_nalgebra_and_ignore_the_norm() {
        let device = Device::Cpu;
        let quats = [
            [1.0f32, 0.0, 0.0, 0.0],
            [0.9, 0.1, -0.3, 0.2],
            [-2.0, 0.4, 1.0, 0.5],
        ];
        let flat: Vec<f32> = quats.iter().flatten().copied().collect();
        let m = quaternion_to_matrix(&from_host(&flat, &[3, 4], device));
        let v = to_host(&m);
        for (n, q) in quats.iter().enumerate() {
            let u = UnitQuaternion::from_quaternion(Quaternion::new(
                f64::from(q[0]),
                f64::from(q[1]),
                f64::from(q[2]),
                f64::from(q[3]),
            ));
            let r = u.to_rotation_matrix();
            for a in 0..3 {
                for b in 0..3 {
                    assert!((f64::from(v[9 * n + 3 * a + b]) - r[(a, b)]).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn composition_is_base_times_delta_on_the_host_and_in_the_graph() {
        let device = Device::Cpu;
        let base = Pose::from_rotation_matrix(
            &rotation_about(Vector3::new(0.3, -1.0, 0.2), 0.7),
            Vector3::new(1.0, 2.0, -0.5),
        );
        let deltas =
            PoseDeltas::from_rows(&[[0.98, 0.05, 0.1, -0.02]], &[[0.1, -0.2, 0.05]], device);
        let host = deltas.apply(std::slice::from_ref(&base))[0];
        let (r, t) = deltas.compose(std::slice::from_ref(&base));
        let r = to_host(&r);
        let t = to_host(&t);
        let hr = host.rotation_matrix();
        for a in 0..3 {
            assert!((f64::from(t[a]) - host.translation()[a]).abs() < 1e-5);
            for b in 0..3 {
                assert!((f64::from(r[3 * a + b]) - hr[(a, b)]).abs() < 1e-5);
            }
        }
        // The camera centre moves by base.R * t_delta.
        let moved = host.translation() - base.translation();
        let expected = base.rotation_matrix() * Vector3::new(0.1, -0.2, 0.05);
        assert!((moved - expected).norm() < 1e-6);
    }
}
