//! The estimate and refine stages: a pose from the matches (or from the clouds alone),
//! then its refinement on the clouds.

use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rgbd::{MethodError, Pose};

use super::Prepared;
use super::describe::Described;
use crate::classic::cloud::evaluate;
use crate::classic::icp::{IcpStage, icp_point_to_plane};
use crate::matching::{Match, MatchConfig, estimate_pose};
use crate::ransac::{RansacConfig, RansacOptions, count_inliers, ransac};

/// How RANSAC rates a hypothesis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RansacScore {
    /// Fitness, then the lower RMSE, of the spatial nearest neighbours of the prepared
    /// clouds ([`crate::classic::cloud::evaluate`]; Open3D's feature-matching RANSAC).
    CloudFitness,
    /// Matches within the inlier distance, at least `min` (Open3D's correspondence RANSAC).
    Inliers {
        /// Fewest inliers of an accepted hypothesis.
        min: usize,
    },
}

/// The estimate stage's choices.
#[derive(Clone, Debug, PartialEq)]
pub enum Estimator {
    /// Point-to-plane ICP from the identity on the prepared clouds; no source point within
    /// reach of the reference is a failure.
    Icp(Vec<IcpStage>),
    /// RANSAC over the matches ([`crate::ransac`]), seeded by the pair.
    Ransac {
        /// Distance, iterations, confidence, checker ratio.
        config: RansacConfig,
        /// Checkers and refit.
        options: RansacOptions,
        /// How a hypothesis is rated.
        score: RansacScore,
    },
    /// Randomised weighted SVD, optionally refined by correspondence RANSAC
    /// ([`crate::matching::estimate_pose`]), its seed replaced by the pair's.
    WeightedSvd(MatchConfig),
}

impl Estimator {
    /// The pose of the source onto the reference.
    pub fn estimate(
        &self,
        prepared: &Prepared,
        views: &Described,
        matches: &[Match],
        seed: u64,
    ) -> Result<Pose, MethodError> {
        match self {
            Estimator::Icp(stages) => {
                let (s, r) = prepared.clouds()?;
                let result = icp_point_to_plane(s, r, &Pose::identity(), stages);
                if result.fitness == 0.0 {
                    return Err(MethodError::NotConverged(
                        "no correspondences within range".into(),
                    ));
                }
                Ok(result.ref_from_src)
            }
            Estimator::Ransac {
                config,
                options,
                score,
            } => {
                let (src_pts, ref_pts): (Vec<Point3<f32>>, Vec<Point3<f32>>) = matches
                    .iter()
                    .map(|m| (views.src.points[m.src], views.reference.points[m.reference]))
                    .unzip();
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let best = match *score {
                    RansacScore::CloudFitness => {
                        let (s, r) = prepared.clouds()?;
                        // Fitness first, then the lower RMSE.
                        let rate = |p: &Pose| {
                            let (fitness, rmse) = evaluate(s, r, p, config.max_distance_m);
                            Some((fitness, -rmse))
                        };
                        ransac(&src_pts, &ref_pts, config, *options, &mut rng, None, rate)
                            .map(|r| r.ref_from_src)
                    }
                    RansacScore::Inliers { min } => {
                        let rate = |p: &Pose| {
                            let n = count_inliers(&src_pts, &ref_pts, p, config.max_distance_m);
                            (n >= min).then_some(n)
                        };
                        ransac(&src_pts, &ref_pts, config, *options, &mut rng, None, rate)
                            .map(|r| r.ref_from_src)
                    }
                };
                best.ok_or_else(|| {
                    MethodError::NotConverged("no RANSAC hypothesis passed the checkers".into())
                })
            }
            Estimator::WeightedSvd(config) => {
                let config = MatchConfig { seed, ..*config };
                estimate_pose(&views.src.points, &views.reference.points, matches, &config)
                    .map(|p| p.ref_from_src)
                    .ok_or_else(|| MethodError::InsufficientData("fewer than 3 matches".into()))
            }
        }
    }
}

/// The refine stage's choices.
#[derive(Clone, Debug, PartialEq)]
pub enum Refiner {
    /// The estimate as it is.
    None,
    /// Point-to-plane ICP on the prepared clouds, stage after stage.
    Icp(Vec<IcpStage>),
}

impl Refiner {
    /// The refined pose, or `None` when this stage does nothing.
    pub fn refine(&self, prepared: &Prepared, pose: &Pose) -> Result<Option<Pose>, MethodError> {
        match self {
            Refiner::None => Ok(None),
            Refiner::Icp(stages) => {
                let (s, r) = prepared.clouds()?;
                Ok(Some(icp_point_to_plane(s, r, pose, stages).ref_from_src))
            }
        }
    }
}
