//! Classic registration baselines, usable outside the bench: point-to-plane ICP,
//! FPFH + RANSAC (+ ICP refinement), FPFH through the learned model's pose estimator,
//! and SIFT keypoints (OpenCV's, the paper's classic row) lifted to 3-D + RANSAC, each a
//! [`crate::pipeline::Pipeline`] ([`icp`], [`fpfh`], [`fpfh_svd`], [`sift`]); and ICP
//! refinement of any method's estimate ([`refine`]). The stages live here ([`cloud`],
//! [`fpfh`](mod@fpfh), [`icp`](mod@icp), [`sift`](mod@sift)) and are put together by the pipeline.
//! Their defaults are the well-tuned settings of METHOD-SOURCES.md §11 (2.5 cm voxels,
//! 12.5 cm FPFH radius, 3.75 cm RANSAC distance, edge checker 0.9, 100k iterations at
//! 0.999, ICP at 0.10 then 0.05 m).
//!
//! Randomness is seeded per pair from the configuration's seed and the two frame ids
//! ([`crate::pipeline::Seed::PerPair`]), so a result never depends on thread order or on
//! which other pairs ran.

pub mod cloud;
pub mod fpfh;
pub mod icp;
pub mod keypoints;
pub mod refine;
pub mod sift;

use serde::{Deserialize, Serialize};

use crate::matching::MatchConfig;
use crate::pipeline::{
    CloudSettings, Describer, Estimator, Matcher, Pipeline, RansacScore, Refiner, Seed,
};
use crate::ransac::{RansacConfig, RansacOptions};
use icp::IcpStage;
use keypoints::SiftMatchConfig;

/// Shared cloud preparation and ICP settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassicConfig {
    /// Voxel size for down-sampling, metres.
    pub voxel_m: f64,
    /// Normal estimation radius, metres (at most 30 neighbours).
    pub normal_radius_m: f64,
    /// FPFH radius, metres (at most 100 neighbours).
    pub fpfh_radius_m: f64,
    /// RANSAC settings.
    pub ransac: RansacConfig,
    /// ICP stages.
    pub icp: Vec<IcpStage>,
    /// SIFT front end.
    pub sift: SiftMatchConfig,
    /// Base seed.
    pub seed: u64,
}

impl Default for ClassicConfig {
    fn default() -> Self {
        ClassicConfig {
            voxel_m: 0.025,
            normal_radius_m: 0.05,
            fpfh_radius_m: 0.125,
            ransac: RansacConfig::default(),
            icp: vec![
                IcpStage {
                    max_distance_m: 0.10,
                    max_iterations: 30,
                },
                IcpStage {
                    max_distance_m: 0.05,
                    max_iterations: 30,
                },
            ],
            sift: SiftMatchConfig::default(),
            seed: 77,
        }
    }
}

impl ClassicConfig {
    /// The prepare stage's clouds: voxel centroids with normals from at most 30
    /// neighbours; fewer than 10 points in either cloud is a failure.
    pub fn clouds(&self) -> CloudSettings {
        CloudSettings {
            voxel_m: self.voxel_m,
            normal_radius_m: self.normal_radius_m,
            normal_max_nn: 30,
            min_points: 10,
        }
    }

    fn pipeline(&self, name: &str, describe: Describer, matcher: Matcher) -> Pipeline {
        Pipeline {
            name: name.into(),
            clouds: self.clouds(),
            describe,
            matcher,
            estimate: Estimator::Icp(self.icp.clone()),
            refine: Refiner::None,
            seed: Seed::PerPair(self.seed),
        }
    }

    fn fpfh_describer(&self, normalise: bool) -> Describer {
        Describer::Fpfh {
            radius_m: self.fpfh_radius_m,
            max_nn: 100,
            normalise,
        }
    }
}

/// `icp`: point-to-plane ICP from the identity.
pub fn icp(config: &ClassicConfig) -> Pipeline {
    config.pipeline("icp", Describer::None, Matcher::None)
}

/// `fpfh`: FPFH features, nearest-neighbour matches, RANSAC with Open3D's checkers
/// scored by cloud fitness, then ICP.
pub fn fpfh(config: &ClassicConfig) -> Pipeline {
    Pipeline {
        estimate: Estimator::Ransac {
            config: config.ransac,
            options: RansacOptions {
                checkers: true,
                refit_inliers: false,
            },
            score: RansacScore::CloudFitness,
        },
        refine: Refiner::Icp(config.icp.clone()),
        ..config.pipeline("fpfh", config.fpfh_describer(false), Matcher::Nearest)
    }
}

/// The matching of `fpfh-svd`: UR&R's test-time matching with correspondence RANSAC at
/// the RANSAC distance.
pub fn fpfh_svd_matching(config: &ClassicConfig) -> MatchConfig {
    MatchConfig {
        ransac_inlier_m: Some(config.ransac.max_distance_m),
        ..MatchConfig::test_time()
    }
}

/// `fpfh-svd`: L2-normalised FPFH through the learned model's pose estimator
/// ([`crate::matching`]: top-k mutual matches, randomised weighted SVD, correspondence
/// RANSAC), then ICP: the F2M pose pipeline on a classic descriptor, so the two can be
/// told apart by their features alone.
pub fn fpfh_svd(config: &ClassicConfig, matching: &MatchConfig) -> Pipeline {
    Pipeline {
        estimate: Estimator::WeightedSvd(*matching),
        refine: Refiner::Icp(config.icp.clone()),
        ..config.pipeline(
            "fpfh-svd",
            config.fpfh_describer(true),
            Matcher::MutualTopK(*matching),
        )
    }
}

/// `sift`: SIFT keypoints with depth (OpenCV's SIFT, [`sift`]), Lowe's ratio test,
/// RANSAC on the 3-D matches scored by their inliers, Kabsch on the inliers: the paper's
/// classic SIFT baseline.
pub fn sift(config: &ClassicConfig) -> Pipeline {
    Pipeline {
        estimate: Estimator::Ransac {
            config: config.ransac,
            options: RansacOptions {
                checkers: false,
                refit_inliers: true,
            },
            score: RansacScore::Inliers { min: 3 },
        },
        ..config.pipeline(
            "sift",
            Describer::Sift(config.sift.sift),
            Matcher::Ratio {
                ratio: config.sift.ratio,
                min_matches: config.sift.min_matches,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
    use rgbd::synthetic::room_frame;
    use rgbd::{FramePair, Intrinsics, MethodError, RegistrationMethod};

    fn pair(gap: usize) -> FramePair {
        let k = Intrinsics::PRIMESENSE_640X480.resized(128, 96);
        FramePair::new(room_frame(10, &k, 2.0), room_frame(10 + gap, &k, 2.0))
    }

    fn errors(m: &mut dyn RegistrationMethod, p: &FramePair) -> (f64, f64) {
        let est = m
            .register(p)
            .unwrap_or_else(|e| panic!("{}: {e}", m.name()));
        let gt = p.gt_ref_from_src.unwrap();
        (
            rotation_error_deg(&est.est_ref_from_src, &gt),
            translation_error_m(&est.est_ref_from_src, &gt),
        )
    }

    #[test]
    fn fpfh_ransac_recovers_a_large_motion_icp_alone_cannot() {
        // 10 frames at 2 degrees: 20 degrees of yaw.
        let p = pair(10);
        let (rre, rte) = errors(&mut fpfh(&ClassicConfig::default()), &p);
        assert!(rre < 1.0 && rte < 0.03, "fpfh: {rre} deg {rte} m");
        let (rre_icp, _) = errors(&mut icp(&ClassicConfig::default()), &p);
        assert!(rre_icp > rre, "icp {rre_icp} vs fpfh {rre}");
    }

    #[test]
    fn sift_registers_a_textured_pair() {
        let p = pair(4);
        let (rre, rte) = errors(&mut sift(&ClassicConfig::default()), &p);
        assert!(rre < 2.0 && rte < 0.05, "sift: {rre} deg {rte} m");
    }

    #[test]
    fn the_same_pair_gives_the_same_estimate() {
        let p = pair(10);
        let a = fpfh(&ClassicConfig::default())
            .register(&p)
            .unwrap()
            .est_ref_from_src;
        let b = fpfh(&ClassicConfig::default())
            .register(&p)
            .unwrap()
            .est_ref_from_src;
        assert_eq!(a, b);
    }

    #[test]
    fn a_frame_without_depth_is_a_recorded_failure() {
        let mut p = pair(2);
        p.src_frame.depth.data.fill(0.0);
        for m in [
            &mut icp(&ClassicConfig::default()) as &mut dyn RegistrationMethod,
            &mut fpfh(&ClassicConfig::default()),
            &mut sift(&ClassicConfig::default()),
        ] {
            assert!(
                matches!(m.register(&p), Err(MethodError::InsufficientData(_))),
                "{}",
                m.name()
            );
        }
    }
}
