//! Rigid (and similarity) alignment of corresponding points: weighted Kabsch/Umeyama,
//! the one implementation behind every pose fit of the toolkit (RANSAC hypotheses and
//! refits, the learned model's randomised weighted SVD, ICP-free evaluations).
//!
//! Every step is bounded, so no input can stall a caller (a RANSAC loop calls this
//! hundreds of thousands of times per pair): non-finite points or a covariance that
//! overflows are refused, the 3x3 SVD runs under an iteration limit, and the rotation's
//! quaternion comes in closed form from the orthonormal factor product. nalgebra's
//! `UnitQuaternion::from_matrix`, used here before, iterates without bound and never
//! returns on a non-finite matrix.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::pose::Pose;

/// The rigid transform `dst_from_src` minimising Σ wᵢ ‖R srcᵢ + t − dstᵢ‖².
///
/// `weights` default to 1. Returns `None` when there are fewer than 3 correspondences,
/// the lengths differ, a weight is negative or non-finite, the weights sum to 0, a
/// coordinate is not finite, the weighted covariance overflows, or its SVD does not
/// converge within [`SVD_MAX_ITERATIONS`].
/// Collinear or coincident points give *a* minimiser (the rotation about the degenerate
/// axis is then arbitrary but a proper rotation).
pub fn kabsch(src: &[Point3<f64>], dst: &[Point3<f64>], weights: Option<&[f64]>) -> Option<Pose> {
    align(src, dst, weights, Covariance::Weighted, false).map(|(pose, _)| pose)
}

/// How the cross-covariance weighs each centred pair; the centroids are always the
/// `w`-weighted means.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Covariance {
    /// `H = sum w_i (y_i - ȳ)(x_i - x̄)^T`: the weighted least-squares solution.
    Weighted,
    /// UR&R's `H = sum w_i^2 (y_i - ȳ)(x_i - x̄)^T` (both centred sets multiplied by the
    /// weights; METHOD-SOURCES.md §3.2, replicated on request).
    SquaredWeights,
}

/// [`kabsch`] with weights and a choice of covariance rule: the learned model's
/// weighted SVD. Same refusals as [`kabsch`].
pub fn kabsch_with(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
    covariance: Covariance,
) -> Option<Pose> {
    align(src, dst, Some(weights), covariance, false).map(|(pose, _)| pose)
}

/// Iteration limit of the covariance's 3x3 SVD (its symmetric eigensolver). Finite
/// covariances, degenerate ones included (coincident, duplicated or collinear points),
/// converge in far fewer.
pub const SVD_MAX_ITERATIONS: usize = 1000;

/// Umeyama's similarity alignment: `dst ≈ s R src + t`. With `with_scale == false` the
/// scale is fixed to 1 and this is weighted Kabsch. Returns the rigid part as a
/// [`Pose`] (translation included) and the scale.
pub fn umeyama(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Option<(Pose, f64)> {
    align(src, dst, weights, Covariance::Weighted, with_scale)
}

fn align(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
    covariance: Covariance,
    with_scale: bool,
) -> Option<(Pose, f64)> {
    let n = src.len();
    if n < 3 || dst.len() != n || weights.is_some_and(|w| w.len() != n) {
        return None;
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    if (0..n).any(|i| !(w(i) >= 0.0 && w(i).is_finite())) {
        return None;
    }
    let total: f64 = (0..n).map(w).sum();
    let finite = |p: &Point3<f64>| p.coords.iter().all(|c| c.is_finite());
    if !(total > 0.0 && total.is_finite() && src.iter().chain(dst).all(finite)) {
        return None;
    }
    let mut c_src = Vector3::zeros();
    let mut c_dst = Vector3::zeros();
    for i in 0..n {
        c_src += w(i) * src[i].coords;
        c_dst += w(i) * dst[i].coords;
    }
    c_src /= total;
    c_dst /= total;
    let mut h = Matrix3::zeros();
    let mut var_src = 0.0;
    let k = |i: usize| match covariance {
        Covariance::Weighted => w(i),
        Covariance::SquaredWeights => w(i) * w(i),
    };
    for i in 0..n {
        let a = src[i].coords - c_src;
        let b = dst[i].coords - c_dst;
        h += k(i) * b * a.transpose();
        var_src += k(i) * a.norm_squared();
    }
    h /= total;
    var_src /= total;
    if !(h.iter().all(|x| x.is_finite()) && var_src.is_finite()) {
        return None;
    }
    let svd = h.try_svd(true, true, f64::EPSILON * 5.0, SVD_MAX_ITERATIONS)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v_t;
    let scale = if with_scale && var_src > 0.0 {
        (svd.singular_values.component_mul(&d.diagonal())).sum() / var_src
    } else {
        1.0
    };
    let t = c_dst - scale * r * c_src;
    if !(r.iter().all(|x| x.is_finite()) && t.iter().all(|x| x.is_finite())) {
        return None;
    }
    // Closed form (Shepperd) on the orthonormal product of the SVD factors.
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Some((Pose::from_parts(rotation, t), scale))
}

/// [`kabsch`] on single-precision points (computed in double precision).
pub fn kabsch_f32(
    src: &[Point3<f32>],
    dst: &[Point3<f32>],
    weights: Option<&[f64]>,
) -> Option<Pose> {
    let s: Vec<Point3<f64>> = src.iter().map(|p| p.cast()).collect();
    let d: Vec<Point3<f64>> = dst.iter().map(|p| p.cast()).collect();
    kabsch(&s, &d, weights)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose_error::{rotation_error_deg, translation_error_m};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_pose(rng: &mut ChaCha8Rng) -> Pose {
        let axis = Vector3::new(rng.random(), rng.random(), rng.random::<f64>()) * 2.0
            - Vector3::repeat(1.0);
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        let t = Vector3::new(rng.random(), rng.random(), rng.random::<f64>()) * 4.0
            - Vector3::repeat(2.0);
        Pose::from_parts(
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle),
            t,
        )
    }

    #[test]
    fn recovers_random_rigid_transforms_to_1e9() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..100 {
            let gt = random_pose(&mut rng);
            let n = rng.random_range(3..200);
            let src: Vec<Point3<f64>> = (0..n)
                .map(|_| Point3::new(rng.random(), rng.random(), rng.random::<f64>()) * 3.0)
                .collect();
            let dst: Vec<Point3<f64>> = src.iter().map(|p| gt.transform_point(p)).collect();
            let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..2.0)).collect();
            for w in [None, Some(weights.as_slice())] {
                let est = kabsch(&src, &dst, w).unwrap();
                assert!((est.matrix() - gt.matrix()).abs().max() < 1e-9);
                assert!(rotation_error_deg(&est, &gt) < 1e-7);
                assert!(translation_error_m(&est, &gt) < 1e-9);
            }
        }
    }

    /// Noisy correspondences with uneven weights: each rule's rotation maximises its own
    /// objective `sum k_i (y_i - ȳ) . R (x_i - x̄)` (k = w or w²) against small rotations
    /// about every axis, the two rules give different answers, and both recover an
    /// exact transform.
    #[test]
    fn each_covariance_rule_maximises_its_own_objective() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let gt = random_pose(&mut rng);
        let n = 40;
        let src: Vec<Point3<f64>> = (0..n)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random::<f64>()))
            .collect();
        let noisy: Vec<Point3<f64>> = src
            .iter()
            .map(|p| {
                gt.transform_point(p)
                    + Vector3::new(rng.random(), rng.random(), rng.random::<f64>()) * 0.2
            })
            .collect();
        let w: Vec<f64> = (0..n).map(|_| rng.random_range(0.05..1.0)).collect();
        let mean = |pts: &[Point3<f64>]| {
            let t: f64 = w.iter().sum();
            pts.iter()
                .zip(&w)
                .fold(Vector3::zeros(), |a, (p, w)| a + p.coords * *w)
                / t
        };
        let (ms, md) = (mean(&src), mean(&noisy));
        let mut rotations = Vec::new();
        for rule in [Covariance::Weighted, Covariance::SquaredWeights] {
            let k = |i: usize| match rule {
                Covariance::Weighted => w[i],
                Covariance::SquaredWeights => w[i] * w[i],
            };
            let objective = |r: &Matrix3<f64>| -> f64 {
                (0..n)
                    .map(|i| k(i) * (noisy[i].coords - md).dot(&(r * (src[i].coords - ms))))
                    .sum()
            };
            let est = kabsch_with(&src, &noisy, &w, rule).unwrap();
            let r = est.rotation_matrix();
            let best = objective(&r);
            for axis in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()] {
                for angle in [-1e-3, 1e-3] {
                    let nudged = Rotation3::from_axis_angle(&axis, angle).matrix() * r;
                    assert!(objective(&nudged) < best, "{rule:?}: not a maximum");
                }
            }
            // The translation maps the weighted source centroid onto the reference's.
            assert!((r * ms + est.translation() - md).norm() < 1e-12);
            let exact: Vec<Point3<f64>> = src.iter().map(|p| gt.transform_point(p)).collect();
            let e = kabsch_with(&src, &exact, &w, rule).unwrap();
            assert!((e.matrix() - gt.matrix()).abs().max() < 1e-9);
            rotations.push(r);
        }
        let apart = (rotations[0] - rotations[1]).abs().max();
        assert!(
            apart > 1e-4,
            "the rules agree to {apart}: the rule is ignored"
        );
        // A mirrored target still gives a proper rotation under both rules.
        let mirrored: Vec<Point3<f64>> = src.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        for rule in [Covariance::Weighted, Covariance::SquaredWeights] {
            let r = kabsch_with(&src, &mirrored, &w, rule)
                .unwrap()
                .rotation_matrix();
            assert!((r.determinant() - 1.0).abs() < 1e-9, "{rule:?}");
        }
        // Vanishing weights are refused under both rules.
        for rule in [Covariance::Weighted, Covariance::SquaredWeights] {
            assert!(kabsch_with(&src, &noisy, &vec![0.0; n], rule).is_none());
        }
    }

    #[test]
    fn weights_select_the_consistent_subset() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let gt = random_pose(&mut rng);
        let src: Vec<Point3<f64>> = (0..50)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random::<f64>()))
            .collect();
        let mut dst: Vec<Point3<f64>> = src.iter().map(|p| gt.transform_point(p)).collect();
        let mut weights = vec![1.0; 50];
        for i in 0..10 {
            dst[i] += Vector3::new(5.0, -3.0, 1.0); // outliers
            weights[i] = 0.0;
        }
        let est = kabsch(&src, &dst, Some(&weights)).unwrap();
        assert!((est.matrix() - gt.matrix()).abs().max() < 1e-9);
    }

    #[test]
    fn umeyama_recovers_scale() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let gt = random_pose(&mut rng);
        let src: Vec<Point3<f64>> = (0..30)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random::<f64>()))
            .collect();
        let dst: Vec<Point3<f64>> = src
            .iter()
            .map(|p| gt.rotation() * (p.coords * 2.5) + gt.translation())
            .map(Point3::from)
            .collect();
        let (pose, s) = umeyama(&src, &dst, None, true).unwrap();
        assert!((s - 2.5).abs() < 1e-9);
        assert!((pose.rotation_matrix() - gt.rotation_matrix()).abs().max() < 1e-9);
    }

    /// Runs `f` on another thread and fails the test if it has not returned in 10 s.
    fn returns_within_10_s<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(f()));
        rx.recv_timeout(std::time::Duration::from_secs(10))
            .expect("kabsch did not return within 10 s (an unbounded solver stalled)")
    }

    /// Covariances that made the old rotation extraction (nalgebra's iterative
    /// `UnitQuaternion::from_matrix`) loop forever: a NaN or infinite coordinate, and
    /// coordinates whose covariance overflows to infinity. Each is refused at once.
    #[test]
    fn inputs_that_stalled_the_unbounded_solver_give_none_promptly() {
        let good = vec![
            Point3::new(0.1, 0.2, 1.3),
            Point3::new(-0.4, 0.1, 2.0),
            Point3::new(0.3, -0.5, 1.1),
            Point3::new(0.0, 0.4, 1.7),
        ];
        let cases: Vec<(&str, Vec<Point3<f64>>)> = vec![
            (
                "nan",
                vec![good[0], Point3::new(f64::NAN, 0.0, 1.0), good[2], good[3]],
            ),
            (
                "inf",
                vec![
                    good[0],
                    good[1],
                    Point3::new(0.0, f64::INFINITY, 1.0),
                    good[3],
                ],
            ),
            ("overflow", good.iter().map(|p| p * 1e200).collect()),
        ];
        for (name, src) in cases {
            let dst = good.clone();
            let (a, b) =
                returns_within_10_s(move || (kabsch(&src, &dst, None), kabsch(&dst, &src, None)));
            assert!(a.is_none() && b.is_none(), "{name}: expected None");
        }
        // A non-finite weight is refused too.
        let w = [1.0, f64::INFINITY, 1.0, 1.0];
        assert!(kabsch(&good, &good, Some(&w)).is_none());
    }

    /// Degenerate but finite samples, as RANSAC draws them with replacement (a
    /// duplicated index, one point three times, collinear triples), at Kinect-like
    /// coordinates: all give a proper rotation that maps the sample onto itself.
    #[test]
    fn degenerate_samples_give_proper_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for k in 0..3000 {
            let mut p = || {
                Point3::new(
                    rng.random_range(-2.0..2.0f32) as f64,
                    rng.random_range(-1.5..1.5f32) as f64,
                    rng.random_range(0.5..4.0f32) as f64,
                )
            };
            let (a, b) = (p(), p());
            let mid = Point3::from((a.coords + b.coords) * 0.5);
            let src = match k % 3 {
                0 => vec![a, a, b],
                1 => vec![a, a, a],
                _ => vec![a, b, mid],
            };
            let est = kabsch(&src, &src, None).expect("finite samples give a pose");
            let r = est.rotation_matrix();
            assert!((r.determinant() - 1.0).abs() < 1e-9);
            assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-9);
            for q in &src {
                assert!((est.transform_point(q) - q).norm() < 1e-9, "sample {k}");
            }
        }
    }

    #[test]
    fn degenerate_inputs_give_none() {
        let p = vec![Point3::origin(); 2];
        assert!(kabsch(&p, &p, None).is_none());
        let p = vec![Point3::new(1.0, 2.0, 3.0); 4];
        assert!(kabsch(&p, &p, Some(&[0.0; 4])).is_none());
        assert!(kabsch(&p, &p, Some(&[1.0, -1.0, 1.0, 1.0])).is_none());
        // Coincident points still give a proper rotation.
        let est = kabsch(&p, &p, None).unwrap();
        assert!((est.rotation_matrix().determinant() - 1.0).abs() < 1e-9);
    }
}
