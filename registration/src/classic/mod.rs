//! Classic registration baselines, usable outside the bench: point-to-plane ICP,
//! FPFH + RANSAC (+ ICP refinement), SIFT keypoints (OpenCV's, the paper's classic row)
//! lifted to 3-D + RANSAC, and ICP
//! refinement of any method's estimate ([`refine`]).
//! Each is a [`rgbd::RegistrationMethod`]. Their defaults are the well-tuned settings
//! of METHOD-SOURCES.md §11 (2.5 cm voxels, 12.5 cm FPFH radius, 3.75 cm RANSAC
//! distance, edge checker 0.9, 100k iterations at 0.999, ICP at 0.10 then 0.05 m).
//!
//! Randomness is seeded per pair from the method's seed and the two frame ids, so a
//! result never depends on thread order or on which other pairs ran.

pub mod cloud;
pub mod fpfh;
pub mod icp;
pub mod keypoints;
pub mod ransac;
pub mod refine;
pub mod sift;

use std::time::Instant;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rgbd::{Correspondence, Estimate, FramePair, MethodError, Pose, RegistrationMethod};
use serde::{Deserialize, Serialize};

use cloud::PreparedCloud;
use fpfh::{FPFH_DIM, compute_fpfh};
use icp::{IcpStage, icp_point_to_plane};
use keypoints::{SiftMatchConfig, match_sift};
use ransac::{RansacConfig, ransac};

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
    fn prepare(&self, pair: &FramePair) -> Result<(PreparedCloud, PreparedCloud), MethodError> {
        let r = PreparedCloud::new(
            &pair.ref_frame.point_cloud(),
            self.voxel_m,
            self.normal_radius_m,
            30,
        );
        let s = PreparedCloud::new(
            &pair.src_frame.point_cloud(),
            self.voxel_m,
            self.normal_radius_m,
            30,
        );
        if r.len() < 10 || s.len() < 10 {
            return Err(MethodError::InsufficientData(format!(
                "{} reference and {} source points after down-sampling",
                r.len(),
                s.len()
            )));
        }
        Ok((r, s))
    }

    fn pair_seed(&self, pair: &FramePair) -> u64 {
        // FNV-1a over both ids: stable across runs and platforms.
        let mut h: u64 = 0xcbf29ce484222325 ^ self.seed;
        for b in pair
            .ref_frame
            .id
            .bytes()
            .chain([0u8])
            .chain(pair.src_frame.id.bytes())
        {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x100000001b3);
        }
        h
    }
}

/// Point-to-plane ICP from the identity.
#[derive(Clone, Debug, Default)]
pub struct IcpMethod {
    /// Settings.
    pub config: ClassicConfig,
}

impl RegistrationMethod for IcpMethod {
    fn name(&self) -> &str {
        "icp"
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let t0 = Instant::now();
        let (r, s) = self.config.prepare(pair)?;
        let t1 = Instant::now();
        let result = icp_point_to_plane(&s, &r, &Pose::identity(), &self.config.icp);
        if result.fitness == 0.0 {
            return Err(MethodError::NotConverged(
                "no correspondences within range".into(),
            ));
        }
        let mut e = Estimate::new(result.ref_from_src);
        e.timings = vec![("prepare".into(), t1 - t0), ("icp".into(), t1.elapsed())];
        Ok(e)
    }
}

/// FPFH features, RANSAC on feature matches, then ICP refinement.
#[derive(Clone, Debug, Default)]
pub struct FpfhMethod {
    /// Settings.
    pub config: ClassicConfig,
}

impl RegistrationMethod for FpfhMethod {
    fn name(&self) -> &str {
        "fpfh"
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let t0 = Instant::now();
        let (r, s) = self.config.prepare(pair)?;
        let fr = compute_fpfh(&r, self.config.fpfh_radius_m, 100);
        let fs = compute_fpfh(&s, self.config.fpfh_radius_m, 100);
        let t1 = Instant::now();
        let tree: ImmutableKdTree<f32, FPFH_DIM> = ImmutableKdTree::new_from_slice(&fr)
            .map_err(|e| MethodError::Other(format!("feature index: {e:?}")))?;
        let matches: Vec<(usize, usize)> = fs
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let nn = tree
                    .query(f)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                (i, nn.item as usize)
            })
            .collect();
        let t2 = Instant::now();
        let coarse = ransac(
            &s,
            &r,
            &matches,
            &self.config.ransac,
            self.config.pair_seed(pair),
        )
        .ok_or_else(|| {
            MethodError::NotConverged("no RANSAC hypothesis passed the checkers".into())
        })?;
        let t3 = Instant::now();
        let refined = icp_point_to_plane(&s, &r, &coarse.ref_from_src, &self.config.icp);
        let mut e = Estimate::new(refined.ref_from_src);
        e.correspondences = Some(
            matches
                .iter()
                .map(|&(i, j)| Correspondence {
                    src: s.points[i],
                    reference: r.points[j],
                    weight: 1.0,
                })
                .collect(),
        );
        e.timings = vec![
            ("features".into(), t1 - t0),
            ("matching".into(), t2 - t1),
            ("ransac".into(), t3 - t2),
            ("icp".into(), t3.elapsed()),
        ];
        Ok(e)
    }
}

/// FPFH descriptors (L2-normalised) through the learned model's pose estimator
/// ([`crate::matching`]: top-k mutual matches, randomised weighted SVD, correspondence
/// RANSAC at the RANSAC distance), then ICP: the F2M pose pipeline on a classic
/// descriptor, so the two can be told apart by their features alone.
#[derive(Clone, Debug)]
pub struct FpfhSvdMethod {
    /// Settings of the clouds, FPFH and ICP.
    pub config: ClassicConfig,
    /// Matching and pose settings.
    pub matching: crate::matching::MatchConfig,
}

impl Default for FpfhSvdMethod {
    fn default() -> Self {
        let config = ClassicConfig::default();
        FpfhSvdMethod {
            matching: crate::matching::MatchConfig {
                ransac_inlier_m: Some(config.ransac.max_distance_m),
                ..crate::matching::MatchConfig::test_time()
            },
            config,
        }
    }
}

impl RegistrationMethod for FpfhSvdMethod {
    fn name(&self) -> &str {
        "fpfh-svd"
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        use crate::matching::{Descriptors, register};
        let t0 = Instant::now();
        let (r, s) = self.config.prepare(pair)?;
        let normalised = |f: Vec<[f32; FPFH_DIM]>| -> Vec<f32> {
            f.iter()
                .flat_map(|h| {
                    let n = h.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-9);
                    h.map(|x| x / n)
                })
                .collect()
        };
        let fr = normalised(compute_fpfh(&r, self.config.fpfh_radius_m, 100));
        let fs = normalised(compute_fpfh(&s, self.config.fpfh_radius_m, 100));
        let t1 = Instant::now();
        let matching = crate::matching::MatchConfig {
            seed: self.config.pair_seed(pair),
            ..self.matching
        };
        let (vr, vs) = (vec![true; r.points.len()], vec![true; s.points.len()]);
        let (pose, matches) = register(
            &s.points,
            &Descriptors {
                data: &fs,
                dim: FPFH_DIM,
            },
            &vs,
            &r.points,
            &Descriptors {
                data: &fr,
                dim: FPFH_DIM,
            },
            &vr,
            &matching,
        )
        .ok_or_else(|| MethodError::NotConverged("fewer than 3 matches".into()))?;
        let t2 = Instant::now();
        let refined = icp_point_to_plane(&s, &r, &pose.ref_from_src, &self.config.icp);
        let mut e = Estimate::new(refined.ref_from_src);
        e.correspondences = Some(
            matches
                .iter()
                .map(|m| Correspondence {
                    src: s.points[m.src],
                    reference: r.points[m.reference],
                    weight: m.weight as f32,
                })
                .collect(),
        );
        e.timings = vec![
            ("features".into(), t1 - t0),
            ("matching+svd".into(), t2 - t1),
            ("icp".into(), t2.elapsed()),
        ];
        Ok(e)
    }
}

/// SIFT keypoints with depth (OpenCV's SIFT, [`sift`]), RANSAC on the 3-D matches,
/// Kabsch on the inliers: the paper's classic SIFT baseline.
#[derive(Clone, Debug, Default)]
pub struct SiftMethod {
    /// Settings.
    pub config: ClassicConfig,
}

impl RegistrationMethod for SiftMethod {
    fn name(&self) -> &str {
        "sift"
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let t0 = Instant::now();
        let matches = match_sift(&pair.ref_frame, &pair.src_frame, &self.config.sift);
        if matches.len() < self.config.sift.min_matches {
            return Err(MethodError::InsufficientData(format!(
                "{} depth-backed SIFT matches (need {})",
                matches.len(),
                self.config.sift.min_matches
            )));
        }
        let t1 = Instant::now();
        let pose = ransac_on_matches(&matches, &self.config.ransac, self.config.pair_seed(pair))
            .ok_or_else(|| {
                MethodError::NotConverged("no RANSAC hypothesis passed the checkers".into())
            })?;
        let mut e = Estimate::new(pose);
        e.correspondences = Some(matches);
        e.timings = vec![("sift".into(), t1 - t0), ("ransac".into(), t1.elapsed())];
        Ok(e)
    }
}

/// RANSAC directly on correspondences (score = inlier count), then a Kabsch refit on
/// the inliers of the best hypothesis.
fn ransac_on_matches(matches: &[Correspondence], config: &RansacConfig, seed: u64) -> Option<Pose> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let max = config.max_distance_m as f32;
    let inliers = |pose: &Pose| -> Vec<usize> {
        (0..matches.len())
            .filter(|&i| {
                (pose.transform_point_f32(&matches[i].src) - matches[i].reference).norm() <= max
            })
            .collect()
    };
    let mut best: Option<(Vec<usize>, Pose)> = None;
    let mut needed = config.max_iterations;
    let mut it = 0;
    while it < needed.min(config.max_iterations) {
        it += 1;
        let idx: [usize; 3] = std::array::from_fn(|_| rng.random_range(0..matches.len()));
        let s: Vec<_> = idx.iter().map(|&i| matches[i].src).collect();
        let r: Vec<_> = idx.iter().map(|&i| matches[i].reference).collect();
        let Some(pose) = rgbd::geometry::kabsch::kabsch_f32(&s, &r, None) else {
            continue;
        };
        let inl = inliers(&pose);
        if inl.len() >= 3 && best.as_ref().is_none_or(|b| inl.len() > b.0.len()) {
            let w = inl.len() as f64 / matches.len() as f64;
            let k = (1.0 - config.confidence).ln() / (1.0 - w.powi(3)).ln();
            if k.is_finite() {
                needed = (k.ceil() as usize).max(1);
            }
            best = Some((inl, pose));
        }
    }
    let (inl, coarse) = best?;
    let s: Vec<_> = inl.iter().map(|&i| matches[i].src).collect();
    let r: Vec<_> = inl.iter().map(|&i| matches[i].reference).collect();
    Some(rgbd::geometry::kabsch::kabsch_f32(&s, &r, None).unwrap_or(coarse))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::Intrinsics;
    use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
    use rgbd::synthetic::room_frame;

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
        let (rre, rte) = errors(&mut FpfhMethod::default(), &p);
        assert!(rre < 1.0 && rte < 0.03, "fpfh: {rre} deg {rte} m");
        let (rre_icp, _) = errors(&mut IcpMethod::default(), &p);
        assert!(rre_icp > rre, "icp {rre_icp} vs fpfh {rre}");
    }

    #[test]
    fn sift_registers_a_textured_pair() {
        let p = pair(4);
        let (rre, rte) = errors(&mut SiftMethod::default(), &p);
        assert!(rre < 2.0 && rte < 0.05, "sift: {rre} deg {rte} m");
    }

    #[test]
    fn the_same_pair_gives_the_same_estimate() {
        let p = pair(10);
        let a = FpfhMethod::default().register(&p).unwrap().est_ref_from_src;
        let b = FpfhMethod::default().register(&p).unwrap().est_ref_from_src;
        assert_eq!(a, b);
    }

    #[test]
    fn a_frame_without_depth_is_a_recorded_failure() {
        let mut p = pair(2);
        p.src_frame.depth.data.fill(0.0);
        for m in [
            &mut IcpMethod::default() as &mut dyn RegistrationMethod,
            &mut FpfhMethod::default(),
            &mut SiftMethod::default(),
        ] {
            assert!(
                matches!(m.register(&p), Err(MethodError::InsufficientData(_))),
                "{}",
                m.name()
            );
        }
    }
}
