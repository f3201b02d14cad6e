//! `f2m optimize-poses` as a library: keyframe selection, initial poses and the
//! evaluation of refined poses, the glue between a registry sequence, the
//! frame-to-frame baselines (chained registration) and `field::optimize_poses`. The
//! run itself, with its typed configuration, is [`run`]; its report is `report`.
//!
//! Relative keyframe poses are `prev_from_this = world_from_prev^-1 world_from_this`;
//! errors compare them with the ground truth's (METHOD.md §8, pose quality).

use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
use rgbd::{FramePair, Pose, RegistrationMethod, RgbdFrame};

mod report;
pub mod run;

pub use run::{InitialPoses, RefineConfig, RefineError, Refined, open_sequence, run};

/// Ground-truth poses perturbed like a registration model's errors: every relative
/// keyframe pose is multiplied by a rotation of exactly `rotation_deg` about a uniformly
/// random axis and a translation of exactly `translation_m` in a uniformly random
/// direction, then the perturbed relative poses are chained from the first ground-truth
/// pose (so errors accumulate as they do when registrations are chained).
pub fn perturbed_chain(gt: &[Pose], rotation_deg: f64, translation_m: f64, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let unit = |rng: &mut ChaCha8Rng| loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    };
    let mut out = Vec::with_capacity(gt.len());
    for (i, pose) in gt.iter().enumerate() {
        if i == 0 {
            out.push(*pose);
            continue;
        }
        let rel = gt[i - 1].inverse().0 * pose.0;
        let axis = Unit::new_normalize(unit(&mut rng));
        let noise = Pose::from_parts(
            UnitQuaternion::from_axis_angle(&axis, rotation_deg.to_radians()),
            unit(&mut rng) * translation_m,
        );
        out.push(Pose(out[i - 1].0 * rel * noise.0));
    }
    out
}

/// Frame-to-frame poses: `method` registers each keyframe (source) onto the previous
/// one (reference) and the estimates are chained from `first`. A failed registration
/// keeps the previous pose (identity motion) and is reported in the second vector as
/// `(keyframe index, reason)`.
pub fn chained_registration(
    keyframes: &[RgbdFrame],
    first: &Pose,
    method: &mut dyn RegistrationMethod,
) -> (Vec<Pose>, Vec<(usize, String)>) {
    let mut poses = vec![*first];
    let mut failures = Vec::new();
    for i in 1..keyframes.len() {
        let pair = FramePair::new(keyframes[i - 1].clone(), keyframes[i].clone());
        let step = match method.register(&pair) {
            Ok(e) => e.est_ref_from_src,
            Err(e) => {
                failures.push((i, e.to_string()));
                Pose::identity()
            }
        };
        let next = Pose(poses[i - 1].0 * step.0);
        poses.push(next);
    }
    (poses, failures)
}

/// Errors of consecutive relative poses against the ground truth.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RelativeErrors {
    /// Per consecutive pair: rotation error, degrees.
    pub rre_deg: Vec<f64>,
    /// Per consecutive pair: translation error, metres.
    pub rte_m: Vec<f64>,
}

impl RelativeErrors {
    /// Errors of `est` against `gt` (same length, in keyframe order).
    pub fn of(est: &[Pose], gt: &[Pose]) -> Self {
        assert_eq!(est.len(), gt.len(), "one estimate per ground-truth pose");
        let mut rre_deg = Vec::new();
        let mut rte_m = Vec::new();
        for i in 1..est.len() {
            let e = Pose(est[i - 1].inverse().0 * est[i].0);
            let g = Pose(gt[i - 1].inverse().0 * gt[i].0);
            rre_deg.push(rotation_error_deg(&e, &g));
            rte_m.push(translation_error_m(&e, &g));
        }
        RelativeErrors { rre_deg, rte_m }
    }

    /// (mean, median) rotation error, degrees.
    pub fn rotation_deg(&self) -> (f64, f64) {
        mean_median(&self.rre_deg)
    }

    /// (mean, median) translation error, centimetres.
    pub fn translation_cm(&self) -> (f64, f64) {
        let (a, b) = mean_median(&self.rte_m);
        (100.0 * a, 100.0 * b)
    }
}

/// Mean and median (the mean of the two middle values for an even count); NaN when
/// empty.
pub fn mean_median(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    };
    (mean, median)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::synthetic::room_pose;

    #[test]
    fn perturbed_chains_have_exactly_the_stated_relative_errors() {
        let gt: Vec<Pose> = (0..8).map(|i| room_pose(i, 10.0)).collect();
        let noisy = perturbed_chain(&gt, 3.0, 0.05, 4);
        assert_eq!(noisy[0], gt[0]);
        let e = RelativeErrors::of(&noisy, &gt);
        for (r, t) in e.rre_deg.iter().zip(&e.rte_m) {
            assert!((r - 3.0).abs() < 1e-9, "{r}");
            assert!((t - 0.05).abs() < 1e-9, "{t}");
        }
        let (mean, median) = e.rotation_deg();
        assert!((mean - 3.0).abs() < 1e-9 && (median - 3.0).abs() < 1e-9);
        let clean = RelativeErrors::of(&gt, &gt);
        assert!(clean.rre_deg.iter().chain(&clean.rte_m).all(|v| *v < 1e-9));
        assert_ne!(
            perturbed_chain(&gt, 3.0, 0.05, 5),
            noisy,
            "the seed matters"
        );
    }

    #[test]
    fn mean_and_median() {
        assert_eq!(mean_median(&[3.0, 1.0, 2.0]), (2.0, 2.0));
        assert_eq!(mean_median(&[4.0, 1.0, 2.0, 9.0]), (4.0, 3.0));
        assert!(mean_median(&[]).0.is_nan());
    }
}
