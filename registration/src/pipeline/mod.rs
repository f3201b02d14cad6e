//! The one registration pipeline: every method of the crate is a choice per stage of
//! **prepare** (down-sampled clouds with normals, the model's input geometry),
//! **describe** ([`Describer`]: FPFH, SIFT, the learned model, or none), **match**
//! ([`Matcher`]: nearest neighbour, Lowe's ratio test, mutual top-k), **estimate**
//! ([`Estimator`]: RANSAC, randomised weighted SVD, ICP from the identity) and
//! **refine** ([`Refiner`]: point-to-plane ICP or none), timed per stage under the
//! names of [`Stage`].
//!
//! | method | describe | match | estimate | refine |
//! |---|---|---|---|---|
//! | `icp` | none | none | ICP from the identity | none |
//! | `fpfh` | FPFH | nearest (k-d tree) | RANSAC with checkers, cloud fitness | ICP |
//! | `fpfh-svd` | FPFH, L2-normalised | mutual top-k | weighted SVD + RANSAC | ICP |
//! | `sift` | SIFT with depth | Lowe's ratio 0.8 | RANSAC, inlier count, refit | none |
//! | `f2m:CKPT` | the model | mutual top-k | weighted SVD (+ RANSAC at test time) | none |
//!
//! The classic rows are built by [`crate::classic`], the learned one by
//! [`crate::learned::load`]. Randomness is seeded once per pair ([`Seed`]), so a result
//! never depends on thread order or on which other pairs ran.
//!
//! Conventions: the pair's source is matched to its reference; poses are
//! `ref_from_src`; points are in each camera's frame (OpenCV axes, metres).

pub mod describe;
pub mod estimate;
pub mod matcher;

use std::time::{Duration, Instant};

use rgbd::{Correspondence, Estimate, FramePair, MethodError, RegistrationMethod};

use crate::classic::cloud::PreparedCloud;
use crate::matching::Match;
use crate::model::input::ModelInput;
pub use describe::{Described, Describer, View};
pub use estimate::{Estimator, RansacScore, Refiner};
pub use matcher::Matcher;

/// The stages, in order; their names are the keys of a method's timings (`bench`'s
/// `runs/<method>.timings.csv`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Clouds and model input from the frames.
    Prepare,
    /// Descriptors per point.
    Describe,
    /// Correspondences from descriptors.
    Match,
    /// A pose from correspondences (or from the clouds alone).
    Estimate,
    /// Refinement of the pose on the clouds.
    Refine,
}

impl Stage {
    /// Every stage, in pipeline order.
    pub const ALL: [Stage; 5] = [
        Stage::Prepare,
        Stage::Describe,
        Stage::Match,
        Stage::Estimate,
        Stage::Refine,
    ];

    /// The stage's name in timings.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Prepare => "prepare",
            Stage::Describe => "describe",
            Stage::Match => "match",
            Stage::Estimate => "estimate",
            Stage::Refine => "refine",
        }
    }
}

/// Wall time per stage of one registration.
#[derive(Debug)]
pub struct StageClock {
    since: Instant,
    timings: Vec<(String, Duration)>,
}

impl StageClock {
    /// Starts timing the first stage.
    pub fn start() -> Self {
        StageClock {
            since: Instant::now(),
            timings: Vec::new(),
        }
    }

    /// Records the time since the previous stage ended as `stage`'s.
    pub fn finish(&mut self, stage: Stage) {
        let now = Instant::now();
        self.timings
            .push((stage.name().to_string(), now - self.since));
        self.since = now;
    }

    /// The recorded `(stage, time)` pairs, in order.
    pub fn into_timings(self) -> Vec<(String, Duration)> {
        self.timings
    }
}

/// Where the random streams of matching and estimation start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seed {
    /// FNV-1a of this base and the two frame ids (the classic methods).
    PerPair(u64),
    /// The same seed for every pair (a checkpoint's matching seed).
    Fixed(u64),
}

impl Seed {
    /// The seed of `pair`.
    pub fn of(self, pair: &FramePair) -> u64 {
        match self {
            Seed::Fixed(s) => s,
            Seed::PerPair(base) => {
                // FNV-1a over both ids: stable across runs and platforms.
                let mut h: u64 = 0xcbf29ce484222325 ^ base;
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
    }
}

/// How the prepare stage builds clouds (when a later stage needs them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudSettings {
    /// Voxel size, metres.
    pub voxel_m: f64,
    /// Normal estimation radius, metres.
    pub normal_radius_m: f64,
    /// Neighbours per normal, at most.
    pub normal_max_nn: usize,
    /// Fewer points than this in either cloud after down-sampling is a failure.
    pub min_points: usize,
}

impl CloudSettings {
    /// The source and reference clouds of `pair`.
    pub fn prepare(&self, pair: &FramePair) -> Result<(PreparedCloud, PreparedCloud), MethodError> {
        let prepare = |frame: &rgbd::RgbdFrame| {
            PreparedCloud::new(
                &frame.point_cloud(),
                self.voxel_m,
                self.normal_radius_m,
                self.normal_max_nn,
            )
        };
        let r = prepare(&pair.ref_frame);
        let s = prepare(&pair.src_frame);
        if r.len() < self.min_points || s.len() < self.min_points {
            return Err(MethodError::InsufficientData(format!(
                "{} reference and {} source points after down-sampling",
                r.len(),
                s.len()
            )));
        }
        Ok((s, r))
    }
}

/// What the prepare stage made of a pair.
pub struct Prepared {
    /// Source and reference clouds, when a stage uses them.
    pub clouds: Option<(PreparedCloud, PreparedCloud)>,
    /// The model's input (source view 0, reference view 1), for the learned describer.
    pub model_input: Option<ModelInput>,
}

impl Prepared {
    /// The source and reference clouds, or the error of a pipeline that forgot them.
    pub fn clouds(&self) -> Result<(&PreparedCloud, &PreparedCloud), MethodError> {
        self.clouds
            .as_ref()
            .map(|(s, r)| (s, r))
            .ok_or_else(|| MethodError::Other("this pipeline prepares no clouds".into()))
    }
}

/// A registration method as a choice per stage.
pub struct Pipeline {
    /// The method's name in tables and files.
    pub name: String,
    /// Cloud preparation.
    pub clouds: CloudSettings,
    /// The describe stage.
    pub describe: Describer,
    /// The match stage (it runs only when `describe` gives descriptors and this is not
    /// [`Matcher::None`]).
    pub matcher: Matcher,
    /// The estimate stage.
    pub estimate: Estimator,
    /// The refine stage.
    pub refine: Refiner,
    /// The seed of matching and estimation.
    pub seed: Seed,
}

impl Pipeline {
    fn needs_clouds(&self) -> bool {
        matches!(self.describe, Describer::Fpfh { .. })
            || matches!(
                self.estimate,
                Estimator::Icp(_)
                    | Estimator::Ransac {
                        score: RansacScore::CloudFitness,
                        ..
                    }
            )
            || matches!(self.refine, Refiner::Icp(_))
    }

    fn prepare(&self, pair: &FramePair) -> Result<Prepared, MethodError> {
        let clouds = if self.needs_clouds() {
            Some(self.clouds.prepare(pair)?)
        } else {
            None
        };
        let model_input = match &self.describe {
            Describer::Model(network) => Some(network.input(pair)?),
            _ => None,
        };
        Ok(Prepared {
            clouds,
            model_input,
        })
    }

    /// Runs the stages on `pair`: the estimate with its correspondences (when the match
    /// stage ran) and the time of each stage that ran.
    pub fn run(&self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let mut clock = StageClock::start();
        let prepared = self.prepare(pair)?;
        clock.finish(Stage::Prepare);
        let described = match self.describe.describe(pair, &prepared)? {
            Some(d) => {
                clock.finish(Stage::Describe);
                Some(d)
            }
            None => None,
        };
        let seed = self.seed.of(pair);
        let matches = match &described {
            Some(d) => self.matcher.correspond(d)?,
            None => None,
        };
        if matches.is_some() {
            clock.finish(Stage::Match);
        }
        let empty = Described::default();
        let views = described.as_ref().unwrap_or(&empty);
        let pose = self.estimate.estimate(
            &prepared,
            views,
            matches.as_deref().unwrap_or_default(),
            seed,
        )?;
        clock.finish(Stage::Estimate);
        let pose = match self.refine.refine(&prepared, &pose)? {
            Some(refined) => {
                clock.finish(Stage::Refine);
                refined
            }
            None => pose,
        };
        let mut e = Estimate::new(pose);
        if let Some(matches) = &matches {
            e.correspondences = Some(correspondences(views, matches));
        }
        e.timings = clock.into_timings();
        Ok(e)
    }
}

/// The matches as 3-D correspondences (source point, reference point, weight).
pub fn correspondences(views: &Described, matches: &[Match]) -> Vec<Correspondence> {
    matches
        .iter()
        .map(|m| Correspondence {
            src: views.src.points[m.src],
            reference: views.reference.points[m.reference],
            weight: m.weight as f32,
        })
        .collect()
}

impl RegistrationMethod for Pipeline {
    fn name(&self) -> &str {
        &self.name
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        self.run(pair)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classic::{self, ClassicConfig};
    use rgbd::Intrinsics;
    use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
    use rgbd::synthetic::room_frame;

    fn pair(gap: usize) -> FramePair {
        let k = Intrinsics::PRIMESENSE_640X480.resized(128, 96);
        FramePair::new(room_frame(10, &k, 2.0), room_frame(10 + gap, &k, 2.0))
    }

    fn errors(e: &Estimate, p: &FramePair) -> (f64, f64) {
        let gt = p.gt_ref_from_src.unwrap();
        (
            rotation_error_deg(&e.est_ref_from_src, &gt),
            translation_error_m(&e.est_ref_from_src, &gt),
        )
    }

    /// Each classic method times exactly the stages it runs, in order, and records
    /// correspondences exactly when it matches.
    #[test]
    fn every_classic_method_times_the_stages_it_runs() {
        use Stage::*;
        let p = pair(4);
        let config = ClassicConfig::default();
        let matching = classic::fpfh_svd_matching(&config);
        let cases: [(Pipeline, &[Stage]); 4] = [
            (classic::icp(&config), &[Prepare, Estimate]),
            (classic::fpfh(&config), &Stage::ALL),
            (classic::fpfh_svd(&config, &matching), &Stage::ALL),
            (
                classic::sift(&config),
                &[Prepare, Describe, Match, Estimate],
            ),
        ];
        for (pipeline, stages) in cases {
            let e = pipeline.run(&p).unwrap();
            let names: Vec<&str> = e.timings.iter().map(|t| t.0.as_str()).collect();
            let expected: Vec<&str> = stages.iter().map(|s| s.name()).collect();
            assert_eq!(names, expected, "{}", pipeline.name);
            assert_eq!(
                e.correspondences.is_some(),
                stages.contains(&Match),
                "{}",
                pipeline.name
            );
        }
    }

    /// Stages combine beyond the named methods: FPFH through Lowe's ratio test into
    /// `sift`'s estimate stage (correspondence RANSAC with a refit), then ICP,
    /// registers a 20-degree motion.
    #[test]
    fn stage_choices_combine_beyond_the_named_methods() {
        let p = pair(10);
        let config = ClassicConfig::default();
        let pipeline = Pipeline {
            matcher: Matcher::Ratio {
                ratio: 0.9,
                min_matches: 6,
            },
            estimate: classic::sift(&config).estimate,
            ..classic::fpfh(&config)
        };
        let e = pipeline.run(&p).unwrap();
        let (rre, rte) = errors(&e, &p);
        assert!(rre < 1.0 && rte < 0.03, "{rre} deg {rte} m");
        // Without the refinement the estimate is RANSAC's own, and differs.
        let coarse = Pipeline {
            refine: Refiner::None,
            ..pipeline
        }
        .run(&p)
        .unwrap();
        assert_ne!(coarse.est_ref_from_src, e.est_ref_from_src);
    }

    #[test]
    fn stage_names_are_distinct_and_in_order() {
        let names: Vec<_> = Stage::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(
            names,
            ["prepare", "describe", "match", "estimate", "refine"]
        );
    }

    #[test]
    fn the_pair_seed_depends_on_both_ids_in_order() {
        let k = Intrinsics::PRIMESENSE_640X480.resized(16, 12);
        let frame = |i| room_frame(i, &k, 2.0);
        let (a, b) = (frame(0), frame(1));
        let ab = FramePair::new(a.clone(), b.clone());
        let ba = FramePair::new(b, a);
        let seed = Seed::PerPair(77);
        assert_ne!(seed.of(&ab), seed.of(&ba));
        assert_eq!(seed.of(&ab), Seed::PerPair(77).of(&ab));
        assert_ne!(seed.of(&ab), Seed::PerPair(78).of(&ab));
        assert_eq!(Seed::Fixed(5).of(&ab), 5);
        // The value is FNV-1a 64 of "a", a zero byte and "b" from 0xcbf29ce484222325 ^ 77
        // (computed apart, in Python): the seeds every earlier run of the classic methods
        // drew from, so their results do not move.
        let (mut a, mut b) = (frame(0), frame(1));
        a.id = "a".into();
        b.id = "b".into();
        assert_eq!(seed.of(&FramePair::new(a, b)), 16628204720513529161);
    }
}
