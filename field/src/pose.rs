//! Learnable pose corrections (METHOD-SOURCES.md §5.4): per keyframe a quaternion
//! `(w, x, y, z)` and a translation, as Co-SLAM's ScanNet setting, composed on the right
//! of the current estimate: `world_from_camera = base * delta`, so the rotation turns
//! about the camera centre and the translation is in camera axes. The quaternion is
//! normalised inside the rotation formula (pytorch3d's `quaternion_to_matrix`, dividing by
//! `|q|^2`), so Adam may move it freely off the unit sphere.
//!
//! Rotation and translation are two parameters so that each gets its own learning rate.

use burn::module::{Module, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rgbd::Pose;

/// Pose corrections of `k` keyframes, identity at creation.
#[derive(Module, Debug)]
pub struct PoseDeltas {
    /// `[k, 4]` quaternions `(w, x, y, z)`.
    pub rotation: Param<Tensor<2>>,
    /// `[k, 3]` translations, metres, camera axes.
    pub translation: Param<Tensor<2>>,
}

impl PoseDeltas {
    /// `k` identity corrections.
    pub fn identity(k: usize, device: &Device) -> Self {
        let q: Vec<f32> = (0..k).flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
        PoseDeltas {
            rotation: Param::from_tensor(Tensor::from_data(TensorData::new(q, [k, 4]), device)),
            translation: Param::from_tensor(Tensor::zeros([k, 3], device)),
        }
    }

    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.rotation.val().dims()[0]
    }

    /// True when there are no keyframes.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Parameter ids of (rotation, translation), to split gradients between optimisers.
    pub fn ids(&self) -> (ParamId, ParamId) {
        (self.rotation.id, self.translation.id)
    }

    /// Rotation matrices `[k, 3, 3]` of the corrections, in the graph.
    pub fn rotation_matrices(&self) -> Tensor<3> {
        quaternion_to_matrix(self.rotation.val())
    }

    /// `(rotation [k, 3, 3], translation [k, 3])` of `world_from_camera = base * delta` for
    /// the given `bases`, in the graph.
    pub fn compose(&self, bases: &[Pose]) -> (Tensor<3>, Tensor<2>) {
        let k = self.len();
        assert_eq!(bases.len(), k, "one base pose per correction");
        let device = self.rotation.val().device();
        let (r0, t0) = pose_tensors(bases, &device);
        let rd = self.rotation_matrices();
        let rotation = r0.clone().matmul(rd);
        let td = self.translation.val().reshape([k, 3, 1]);
        let translation = r0.matmul(td).reshape([k, 3]) + t0;
        (rotation, translation)
    }

    /// The corrected poses on the host: `base * delta` per keyframe.
    pub fn apply(&self, bases: &[Pose]) -> Vec<Pose> {
        let q: Vec<f32> = self.rotation.val().to_data().try_to_vec().expect("float");
        let t: Vec<f32> = self
            .translation
            .val()
            .to_data()
            .try_to_vec()
            .expect("float");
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
pub fn pose_tensors(poses: &[Pose], device: &Device) -> (Tensor<3>, Tensor<2>) {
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
        Tensor::from_data(TensorData::new(r, [k, 3, 3]), device),
        Tensor::from_data(TensorData::new(t, [k, 3]), device),
    )
}

/// pytorch3d's `quaternion_to_matrix` on `[k, 4]` `(w, x, y, z)` rows: `[k, 3, 3]`.
pub fn quaternion_to_matrix(q: Tensor<2>) -> Tensor<3> {
    let k = q.dims()[0];
    let c = |i: usize| q.clone().narrow(1, i, 1);
    let (r, i, j, kk) = (c(0), c(1), c(2), c(3));
    let norm2 = (q.clone() * q.clone()).sum_dim(1);
    let s = norm2.recip().mul_scalar(2.0);
    let one = |t: Tensor<2>| t.neg().add_scalar(1.0);
    let entries = vec![
        one(s.clone() * (j.clone() * j.clone() + kk.clone() * kk.clone())),
        s.clone() * (i.clone() * j.clone() - kk.clone() * r.clone()),
        s.clone() * (i.clone() * kk.clone() + j.clone() * r.clone()),
        s.clone() * (i.clone() * j.clone() + kk.clone() * r.clone()),
        one(s.clone() * (i.clone() * i.clone() + kk.clone() * kk.clone())),
        s.clone() * (j.clone() * kk.clone() - i.clone() * r.clone()),
        s.clone() * (i.clone() * kk.clone() - j.clone() * r.clone()),
        s.clone() * (j.clone() * kk.clone() + i.clone() * r),
        one(s * (i.clone() * i + j.clone() * j)),
    ];
    Tensor::cat(entries, 1).reshape([k, 3, 3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::pose::rotation_about;

    #[test]
    fn quaternion_matrices_match_nalgebra_and_ignore_the_norm() {
        let device = Device::flex();
        let quats = [
            [1.0f32, 0.0, 0.0, 0.0],
            [0.9, 0.1, -0.3, 0.2],
            [-2.0, 0.4, 1.0, 0.5],
        ];
        let flat: Vec<f32> = quats.iter().flatten().copied().collect();
        let m = quaternion_to_matrix(Tensor::from_data(TensorData::new(flat, [3, 4]), &device));
        let v: Vec<f32> = m.to_data().try_to_vec().unwrap();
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
        let device = Device::flex();
        let base = Pose::from_rotation_matrix(
            &rotation_about(Vector3::new(0.3, -1.0, 0.2), 0.7),
            Vector3::new(1.0, 2.0, -0.5),
        );
        let deltas = PoseDeltas {
            rotation: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![0.98f32, 0.05, 0.1, -0.02], [1, 4]),
                &device,
            )),
            translation: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![0.1f32, -0.2, 0.05], [1, 3]),
                &device,
            )),
        };
        let host = deltas.apply(std::slice::from_ref(&base))[0];
        let (r, t) = deltas.compose(std::slice::from_ref(&base));
        let r: Vec<f32> = r.to_data().try_to_vec().unwrap();
        let t: Vec<f32> = t.to_data().try_to_vec().unwrap();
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
