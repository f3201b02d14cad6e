//! RANSAC over 3-D correspondences: the one hypothesise-and-verify loop behind every
//! method of the crate (FPFH, SIFT and the learned model's correspondence refinement).
//! Minimal samples of 3 correspondences drawn with replacement, a Kabsch fit
//! ([`rgbd::geometry::kabsch`]) per sample, a caller-chosen score, early termination at
//! the configured confidence, and optionally a Kabsch refit on the winner's inliers.
//!
//! The stage choices, per method:
//!
//! | method | checkers | score | refit |
//! |---|---|---|---|
//! | FPFH (Open3D's `registration_ransac_based_on_feature_matching`) | edge length 0.9, distance | fitness, then RMSE, of the spatial nearest neighbours ([`crate::classic::cloud::evaluate`]) | no (ICP follows) |
//! | SIFT (Open3D's `registration_ransac_based_on_correspondence`) | none | correspondence inliers (at least 3) | yes |
//! | learned (UR&R's test time) | none, seeded with the weighted-SVD pose, no early stop | correspondence inliers | yes |
//!
//! One deliberate difference from Open3D: the early-termination count uses the
//! fraction of the *correspondences* the best hypothesis explains (the quantity
//! RANSAC's bound is about), not the fraction of source points that overlap (Open3D's
//! `fitness`). With partial overlap and noisy features the latter is far larger and
//! stops the search after a few hundred samples on a wrong hypothesis; on ICL-NUIM
//! pairs 50 frames apart that cost 2 of 33 pairs.
//!
//! Conventions: correspondence `i` is `(src[i], reference[i])`; poses are
//! `ref_from_src`; an inlier lies within `max_distance_m` (inclusive) once moved.

use nalgebra::Point3;
use rand::Rng;
use rgbd::Pose;
use rgbd::geometry::kabsch::kabsch_f32;

/// RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RansacConfig {
    /// Inlier distance, metres (also the distance checker's).
    pub max_distance_m: f64,
    /// Edge-length similarity of the checker (0.9), when [`RansacOptions::checkers`].
    pub edge_length_ratio: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Confidence for early termination (1 never stops early).
    pub confidence: f64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            max_distance_m: 0.0375,
            edge_length_ratio: 0.9,
            max_iterations: 100_000,
            confidence: 0.999,
        }
    }
}

/// What a run checks and returns besides the score.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RansacOptions {
    /// Refuse a sample unless its edge lengths agree within
    /// [`RansacConfig::edge_length_ratio`] and its fit moves each of its 3 points within
    /// the inlier distance (Open3D's `CorrespondenceCheckerBasedOnEdgeLength` and
    /// `...OnDistance`).
    pub checkers: bool,
    /// Refit the winner by Kabsch on its inliers.
    pub refit_inliers: bool,
}

/// The winning hypothesis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacResult<S> {
    /// `ref_from_src` (after the refit, if asked).
    pub ref_from_src: Pose,
    /// The winner's score (before the refit).
    pub score: S,
    /// Correspondences within the inlier distance of the winner (before the refit).
    pub inliers: usize,
    /// Samples drawn.
    pub iterations: usize,
}

/// Runs RANSAC on the correspondences `(src[i], reference[i])`.
///
/// `score` rates a hypothesis (`None` rejects it); a hypothesis replaces the best when
/// its score is greater. `initial`, when given, is the best before any sample (it is
/// scored too, and kept if no sample beats it). Samples come from `rng`. Returns `None`
/// when there are fewer than 3 correspondences or no hypothesis was accepted.
pub fn ransac<S: PartialOrd + Copy>(
    src: &[Point3<f32>],
    reference: &[Point3<f32>],
    config: &RansacConfig,
    options: RansacOptions,
    rng: &mut impl Rng,
    initial: Option<Pose>,
    mut score: impl FnMut(&Pose) -> Option<S>,
) -> Option<RansacResult<S>> {
    assert_eq!(
        src.len(),
        reference.len(),
        "one reference point per source point"
    );
    let n = src.len();
    if n < 3 {
        return None;
    }
    let max = config.max_distance_m as f32;
    let mut best: Option<(Pose, S)> = None;
    let mut needed = config.max_iterations;
    let accept = |pose: Pose, s: S, best: &mut Option<(Pose, S)>, needed: &mut usize| {
        *best = Some((pose, s));
        let w = count_inliers(src, reference, &pose, config.max_distance_m) as f64 / n as f64;
        if w > 0.0 {
            let k = (1.0 - config.confidence).ln() / (1.0 - w.powi(3)).ln();
            if k.is_finite() {
                *needed = (k.ceil() as usize).max(1);
            }
        }
    };
    if let Some(pose) = initial
        && let Some(s) = score(&pose)
    {
        accept(pose, s, &mut best, &mut needed);
    }
    let mut it = 0;
    while it < needed.min(config.max_iterations) {
        it += 1;
        let sample: [usize; 3] = std::array::from_fn(|_| rng.random_range(0..n));
        let s = sample.map(|i| src[i]);
        let r = sample.map(|i| reference[i]);
        if options.checkers && !edge_lengths_agree(&s, &r, config.edge_length_ratio) {
            continue;
        }
        let Some(pose) = kabsch_f32(&s, &r, None) else {
            continue;
        };
        if options.checkers
            && s.iter()
                .zip(&r)
                .any(|(a, b)| (pose.transform_point_f32(a) - b).norm() > max)
        {
            continue;
        }
        let Some(value) = score(&pose) else {
            continue;
        };
        if best.as_ref().is_none_or(|(_, b)| value > *b) {
            accept(pose, value, &mut best, &mut needed);
        }
    }
    let (pose, value) = best?;
    let inliers = inlier_indices(src, reference, &pose, config.max_distance_m);
    let ref_from_src = if options.refit_inliers {
        let s: Vec<_> = inliers.iter().map(|&i| src[i]).collect();
        let r: Vec<_> = inliers.iter().map(|&i| reference[i]).collect();
        kabsch_f32(&s, &r, None).unwrap_or(pose)
    } else {
        pose
    };
    Some(RansacResult {
        ref_from_src,
        score: value,
        inliers: inliers.len(),
        iterations: it,
    })
}

/// Indices of the correspondences that `ref_from_src` moves within `max_distance_m`.
pub fn inlier_indices(
    src: &[Point3<f32>],
    reference: &[Point3<f32>],
    ref_from_src: &Pose,
    max_distance_m: f64,
) -> Vec<usize> {
    let max = max_distance_m as f32;
    (0..src.len())
        .filter(|&i| (ref_from_src.transform_point_f32(&src[i]) - reference[i]).norm() <= max)
        .collect()
}

/// How many correspondences `ref_from_src` moves within `max_distance_m`.
pub fn count_inliers(
    src: &[Point3<f32>],
    reference: &[Point3<f32>],
    ref_from_src: &Pose,
    max_distance_m: f64,
) -> usize {
    let max = max_distance_m as f32;
    src.iter()
        .zip(reference)
        .filter(|(s, r)| (ref_from_src.transform_point_f32(s) - *r).norm() <= max)
        .count()
}

fn edge_lengths_agree(s: &[Point3<f32>; 3], r: &[Point3<f32>; 3], ratio: f64) -> bool {
    let ratio = ratio as f32;
    for i in 0..3 {
        for j in i + 1..3 {
            let ds = (s[i] - s[j]).norm();
            let dr = (r[i] - r[j]).norm();
            if !(ds > dr * ratio && dr > ds * ratio) {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};

    fn truth() -> Pose {
        Pose::from_parts(
            UnitQuaternion::from_euler_angles(0.2, -0.4, 0.7),
            Vector3::new(0.3, -0.2, 0.5),
        )
    }

    /// `n` correspondences of a 2 m cloud under [`truth`], every `outlier_every`-th one
    /// replaced by a random point.
    fn correspondences(
        n: usize,
        outlier_every: usize,
        seed: u64,
    ) -> (Vec<Point3<f32>>, Vec<Point3<f32>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gt = truth();
        let mut p = || {
            Point3::new(
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-1.0..1.0),
                rng.random_range(1.0..3.0),
            )
        };
        let src: Vec<Point3<f32>> = (0..n).map(|_| p()).collect();
        let reference = src
            .iter()
            .enumerate()
            .map(|(i, s)| {
                if i % outlier_every == 0 {
                    p()
                } else {
                    gt.transform_point_f32(s)
                }
            })
            .collect();
        (src, reference)
    }

    fn inliers_score<'a>(
        src: &'a [Point3<f32>],
        reference: &'a [Point3<f32>],
        max: f64,
    ) -> impl FnMut(&Pose) -> Option<usize> + 'a {
        move |p| Some(count_inliers(src, reference, p, max))
    }

    #[test]
    fn every_stage_choice_recovers_the_pose_through_half_outliers() {
        let (src, reference) = correspondences(200, 2, 1);
        let config = RansacConfig {
            max_distance_m: 0.01,
            ..RansacConfig::default()
        };
        for checkers in [false, true] {
            for refit_inliers in [false, true] {
                let options = RansacOptions {
                    checkers,
                    refit_inliers,
                };
                let mut rng = ChaCha8Rng::seed_from_u64(5);
                let r = ransac(
                    &src,
                    &reference,
                    &config,
                    options,
                    &mut rng,
                    None,
                    inliers_score(&src, &reference, 0.01),
                )
                .unwrap();
                assert_eq!(r.inliers, 100, "{options:?}");
                assert_eq!(r.score, 100);
                assert!(
                    rotation_error_deg(&r.ref_from_src, &truth()) < 1e-3,
                    "{options:?}"
                );
                assert!(
                    translation_error_m(&r.ref_from_src, &truth()) < 1e-4,
                    "{options:?}"
                );
                // Half inliers at 0.999: ln(0.001) / ln(1 - 0.125) = 52 samples.
                assert!(
                    r.iterations <= 52 + 60,
                    "{options:?}: {} samples",
                    r.iterations
                );
            }
        }
    }

    /// Against brute force: on 9 correspondences with 4 outliers, enough samples find
    /// the inlier count of the best of all 165 triples (with repetition).
    #[test]
    fn finds_the_brute_force_best_triple() {
        for seed in 0..20 {
            let (src, mut reference) = correspondences(9, 3, seed);
            reference[4] += Vector3::new(0.3, 0.0, 0.0);
            let max = 0.05;
            let mut brute = 0;
            // Triples with a repeated index too, as the sampler draws with replacement.
            for a in 0..9 {
                for b in a..9 {
                    for c in b..9 {
                        let s = [src[a], src[b], src[c]];
                        let r = [reference[a], reference[b], reference[c]];
                        if let Some(p) = kabsch_f32(&s, &r, None) {
                            brute = brute.max(count_inliers(&src, &reference, &p, max));
                        }
                    }
                }
            }
            let config = RansacConfig {
                max_distance_m: max,
                max_iterations: 5000,
                confidence: 1.0,
                ..RansacConfig::default()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let r = ransac(
                &src,
                &reference,
                &config,
                RansacOptions::default(),
                &mut rng,
                None,
                inliers_score(&src, &reference, max),
            )
            .unwrap();
            assert_eq!(r.score, brute, "seed {seed}");
            assert_eq!(r.iterations, 5000, "confidence 1 never stops early");
        }
    }

    #[test]
    fn the_initial_pose_stands_until_a_sample_beats_it() {
        let (src, reference) = correspondences(60, 2, 3);
        let config = RansacConfig {
            max_distance_m: 0.01,
            max_iterations: 0,
            ..RansacConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let r = ransac(
            &src,
            &reference,
            &config,
            RansacOptions::default(),
            &mut rng,
            Some(truth()),
            inliers_score(&src, &reference, 0.01),
        )
        .unwrap();
        assert_eq!((r.ref_from_src, r.inliers, r.iterations), (truth(), 30, 0));
        // With samples: one beats a wrong initial pose (the identity scores no inlier)...
        let sampled = RansacConfig {
            max_iterations: 500,
            ..config
        };
        let identity_score = count_inliers(&src, &reference, &Pose::identity(), 0.01);
        assert_eq!(identity_score, 0);
        let r = ransac(
            &src,
            &reference,
            &sampled,
            RansacOptions::default(),
            &mut rng,
            Some(Pose::identity()),
            inliers_score(&src, &reference, 0.01),
        )
        .unwrap();
        assert_eq!(r.inliers, 30);
        assert!(rotation_error_deg(&r.ref_from_src, &truth()) < 0.01);
        assert_ne!(r.ref_from_src, Pose::identity());
        // ...while samples that only tie the exact truth's 30 inliers leave it standing.
        let r = ransac(
            &src,
            &reference,
            &sampled,
            RansacOptions::default(),
            &mut rng,
            Some(truth()),
            inliers_score(&src, &reference, 0.01),
        )
        .unwrap();
        assert_eq!((r.ref_from_src, r.inliers), (truth(), 30));
        // Without an initial pose and without samples there is no answer.
        assert!(
            ransac(
                &src,
                &reference,
                &config,
                RansacOptions::default(),
                &mut rng,
                None,
                inliers_score(&src, &reference, 0.01)
            )
            .is_none()
        );
        // A score that rejects everything gives none either.
        let config = RansacConfig {
            max_iterations: 100,
            ..config
        };
        assert!(
            ransac(
                &src,
                &reference,
                &config,
                RansacOptions::default(),
                &mut rng,
                None,
                |_| None::<usize>
            )
            .is_none()
        );
    }

    /// The checkers refuse a sample whose edge lengths disagree: with a reference
    /// scaled by 1.5 no rigid sample passes, while without checkers the loop still
    /// returns its best (wrong) hypothesis.
    #[test]
    fn checkers_refuse_inconsistent_samples() {
        let (src, _) = correspondences(30, usize::MAX, 4);
        let scaled: Vec<Point3<f32>> = src.iter().map(|p| Point3::from(p.coords * 1.5)).collect();
        let config = RansacConfig {
            max_iterations: 200,
            ..RansacConfig::default()
        };
        let on = RansacOptions {
            checkers: true,
            refit_inliers: false,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut scored = 0;
        assert!(
            ransac(&src, &scaled, &config, on, &mut rng, None, |_| {
                scored += 1;
                Some(0)
            })
            .is_none()
        );
        assert_eq!(scored, 0);
        let off = RansacOptions::default();
        assert!(ransac(&src, &scaled, &config, off, &mut rng, None, |_| Some(0)).is_some());
    }

    #[test]
    fn fewer_than_three_correspondences_give_none() {
        let p = vec![Point3::origin(); 2];
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(
            ransac(
                &p,
                &p,
                &RansacConfig::default(),
                RansacOptions::default(),
                &mut rng,
                None,
                |_| Some(1)
            )
            .is_none()
        );
    }
}
