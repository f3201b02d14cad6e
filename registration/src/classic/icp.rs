//! Point-to-plane ICP (Open3D's `registration_icp` with
//! `TransformationEstimationPointToPlane`, the same convergence criteria).

use nalgebra::{Matrix6, Point3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use rgbd::Pose;

use crate::classic::cloud::PreparedCloud;

/// One ICP stage.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IcpStage {
    /// Correspondences farther than this are ignored, metres.
    pub max_distance_m: f64,
    /// Iteration cap.
    pub max_iterations: usize,
}

/// Result of an ICP run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpResult {
    /// The refined `ref_from_src`.
    pub ref_from_src: Pose,
    /// Fraction of source points with a correspondence in the last stage.
    pub fitness: f64,
    /// RMS correspondence distance in the last stage, metres.
    pub inlier_rmse_m: f64,
}

const RELATIVE_FITNESS: f64 = 1e-6;
const RELATIVE_RMSE: f64 = 1e-6;

/// Correspondences of the transformed source within `max_distance_m`: pairs of (source
/// index, reference index, distance).
fn correspondences(
    src: &PreparedCloud,
    reference: &PreparedCloud,
    ref_from_src: &Pose,
    max_distance_m: f64,
) -> Vec<(usize, usize, f32)> {
    let max = max_distance_m as f32;
    src.points
        .par_iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let q = ref_from_src.transform_point_f32(p);
            let nn = reference.tree.nearest_within(&q, max)?;
            (nn.distance <= max).then_some((i, nn.index, nn.distance))
        })
        .collect()
}

/// Refines `initial` by point-to-plane ICP, stage after stage (Open3D's semantics per
/// stage: stop when fitness and RMSE change by less than 1e-6, or at the cap).
pub fn icp_point_to_plane(
    src: &PreparedCloud,
    reference: &PreparedCloud,
    initial: &Pose,
    stages: &[IcpStage],
) -> IcpResult {
    let mut pose = *initial;
    let mut result = IcpResult {
        ref_from_src: pose,
        fitness: 0.0,
        inlier_rmse_m: 0.0,
    };
    for stage in stages {
        let (mut prev_fitness, mut prev_rmse) = (0.0, 0.0);
        for iteration in 0..=stage.max_iterations {
            let corr = correspondences(src, reference, &pose, stage.max_distance_m);
            let fitness = corr.len() as f64 / src.len().max(1) as f64;
            let rmse = if corr.is_empty() {
                0.0
            } else {
                (corr.iter().map(|c| f64::from(c.2).powi(2)).sum::<f64>() / corr.len() as f64)
                    .sqrt()
            };
            result = IcpResult {
                ref_from_src: pose,
                fitness,
                inlier_rmse_m: rmse,
            };
            let converged = iteration > 0
                && (fitness - prev_fitness).abs() < RELATIVE_FITNESS
                && (rmse - prev_rmse).abs() < RELATIVE_RMSE;
            if converged || iteration == stage.max_iterations || corr.len() < 6 {
                break;
            }
            prev_fitness = fitness;
            prev_rmse = rmse;
            let Some(update) = point_to_plane_step(src, reference, &pose, &corr) else {
                break;
            };
            pose = update * pose;
        }
    }
    result
}

/// One Gauss-Newton step: the small motion `delta` (applied after `pose`) minimising
/// Σ ((delta · T p − q) · n_q)².
fn point_to_plane_step(
    src: &PreparedCloud,
    reference: &PreparedCloud,
    pose: &Pose,
    corr: &[(usize, usize, f32)],
) -> Option<Pose> {
    // Fixed chunks summed in order: the result does not depend on thread scheduling.
    let partial: Vec<(Matrix6<f64>, Vector6<f64>)> = corr
        .par_chunks(1024)
        .map(|chunk| {
            let mut a = Matrix6::<f64>::zeros();
            let mut b = Vector6::<f64>::zeros();
            for &(i, j, _) in chunk {
                let p = pose.transform_point(&src.points[i].cast::<f64>());
                let q: Point3<f64> = reference.points[j].cast();
                let n: Vector3<f64> = reference.normals[j].cast();
                let r = (p - q).dot(&n);
                let c = p.coords.cross(&n);
                let jac = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
                a += jac * jac.transpose();
                b += jac * r;
            }
            (a, b)
        })
        .collect();
    let (jtj, jtr) = partial.into_iter().fold(
        (Matrix6::zeros(), Vector6::zeros()),
        |(a1, b1), (a2, b2)| (a1 + a2, b1 + b2),
    );
    let x = jtj.cholesky()?.solve(&(-jtr));
    if x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let omega = Vector3::new(x[0], x[1], x[2]);
    Some(Pose::from_parts(
        UnitQuaternion::from_scaled_axis(omega),
        Vector3::new(x[3], x[4], x[5]),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::Intrinsics;
    use rgbd::synthetic::room_frame;

    #[test]
    fn recovers_a_small_motion_on_synthetic_frames() {
        let k = Intrinsics::PRIMESENSE_640X480.resized(160, 120);
        let a = room_frame(0, &k, 2.0);
        let b = room_frame(3, &k, 2.0);
        let gt =
            rgbd::pair::relative_pose(&a.world_from_camera.unwrap(), &b.world_from_camera.unwrap());
        let reference = PreparedCloud::new(&a.point_cloud(), 0.025, 0.05, 30);
        let src = PreparedCloud::new(&b.point_cloud(), 0.025, 0.05, 30);
        let stages = [
            IcpStage {
                max_distance_m: 0.1,
                max_iterations: 30,
            },
            IcpStage {
                max_distance_m: 0.05,
                max_iterations: 30,
            },
        ];
        let r = icp_point_to_plane(&src, &reference, &Pose::identity(), &stages);
        let rre = rgbd::geometry::pose_error::rotation_error_deg(&r.ref_from_src, &gt);
        let rte = rgbd::geometry::pose_error::translation_error_m(&r.ref_from_src, &gt);
        assert!(
            rre < 0.5 && rte < 0.01,
            "rre {rre} deg, rte {rte} m, gt angle {}",
            gt.angle_deg()
        );
        assert!(r.fitness > 0.8);
    }
}
