//! Frame-to-model optimisation keyframe by keyframe ([`FrameToModel`]): the anchor's
//! mapping, tracking each next keyframe from its starts (and a recovery start), and
//! the batches.

use std::time::Instant;

use rand_chacha::ChaCha8Rng;
use rgbd::{Pose, RgbdFrame};
use tch::Device;

use super::objective::{Batch, FieldOptimisers, Objective, rng_for};
use super::tracking::{Tracked, sampling_spread, track};
use super::{KeyframeDiagnostics, MIN_DEPTH_FRACTION, OptimizeConfig, OptimizeError};
use crate::exposure::Affine;
use crate::model::{Bounds, Field};
use crate::rays::KeyframePixels;
/// Mapping's result.
pub(super) struct Mapped {
    pub(super) last: f64,
    pub(super) note: Option<String>,
}

/// Frame-to-model optimisation, one keyframe at a time: the field, its optimisers, the
/// keyframes seen so far with their poses and exposures, and the current batch.
///
/// [`FrameToModel::new`] maps the anchor; [`FrameToModel::add_keyframe`] tracks and
/// maps each next keyframe and says when a batch is complete (the hook where the
/// frame-to-model trainer trains the registration model on the batch's mapped poses).
pub struct FrameToModel {
    pub(super) config: OptimizeConfig,
    pub(super) device: Device,
    pub(super) field: Field,
    pub(super) optimisers: FieldOptimisers,
    pub(super) pixels: Vec<Option<KeyframePixels>>,
    pub(super) poses: Vec<Pose>,
    pub(super) exposures: Vec<Affine>,
    pub(super) batch: Vec<usize>,
    pub(super) keyframes: Vec<KeyframeDiagnostics>,
    first_mapping_loss: f64,
}

/// What [`FrameToModel::track_only`] found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrackOutcome {
    /// The kept (best-loss) pose.
    pub pose: Pose,
    /// Loss at the start.
    pub loss_first: f64,
    /// The kept pose's loss.
    pub loss_best: f64,
    /// Its iteration.
    pub best_iter: usize,
    /// Fraction of the rays with depth whose rendered depth agrees at the kept pose.
    pub depth_agreement: f64,
}

/// What [`FrameToModel::add_keyframe`] did.
pub struct Added<'a> {
    /// The new keyframe's record.
    pub diagnostics: &'a KeyframeDiagnostics,
    /// When the new keyframe completed a batch: its keyframe indices (the first is the
    /// batch's anchor); their current poses are [`FrameToModel::poses`]. The next batch
    /// starts from the last of them.
    pub completed_batch: Option<Vec<usize>>,
}

impl FrameToModel {
    /// A fresh field over `bounds` with `anchor` (keyframe 0, at `anchor_pose`) mapped
    /// alone, on `device`.
    pub fn new(
        anchor: &RgbdFrame,
        anchor_pose: Pose,
        bounds: Bounds,
        config: &OptimizeConfig,
        device: Device,
    ) -> Result<Self, OptimizeError> {
        config.validate()?;
        let pixels = KeyframePixels::with_color_mask(anchor, config.edge_px, &config.color_mask);
        if pixels.candidate_count() == 0 {
            return Err(OptimizeError::TooSmall {
                index: 0,
                id: anchor.id.clone(),
                edge_px: config.edge_px,
            });
        }
        if pixels.depth_fraction() < MIN_DEPTH_FRACTION {
            return Err(OptimizeError::Anchor {
                id: anchor.id.clone(),
                why: format!(
                    "valid depth on {:.2} % of its pixels",
                    100.0 * pixels.depth_fraction()
                ),
            });
        }
        let mut session = FrameToModel {
            field: Field::new(bounds, &config.field, config.seed, device),
            config: config.clone(),
            device,
            optimisers: FieldOptimisers::new(),
            pixels: vec![Some(pixels)],
            poses: vec![anchor_pose],
            exposures: vec![[0.0, 0.0]],
            batch: vec![0],
            keyframes: Vec::new(),
            first_mapping_loss: f64::NAN,
        };
        let mut rng = rng_for(config.seed, 0, 1);
        let mapped = session.map(config.first_mapping_iters, &mut rng);
        if let Some(note) = mapped.note {
            return Err(OptimizeError::Anchor {
                id: anchor.id.clone(),
                why: note,
            });
        }
        session.first_mapping_loss = mapped.last;
        Ok(session)
    }

    /// The loss of the anchor's last mapping iteration.
    pub fn first_mapping_loss(&self) -> f64 {
        self.first_mapping_loss
    }

    /// Current `world_from_camera` of every keyframe so far (mapping moves the poses of
    /// the current batch's members).
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// Current affine brightness of every keyframe so far.
    pub fn exposures(&self) -> &[Affine] {
        &self.exposures
    }

    /// The record of every keyframe after the anchor, with `mapped` the current pose.
    pub fn diagnostics(&self) -> Vec<KeyframeDiagnostics> {
        let mut out = self.keyframes.clone();
        for d in &mut out {
            d.mapped = self.poses[d.index];
            d.exposure = self.exposures[d.index];
        }
        out
    }

    /// The keyframes of the current (incomplete) batch; the first is its anchor.
    pub fn current_batch(&self) -> &[usize] {
        &self.batch
    }

    /// The field's bounds.
    pub fn bounds(&self) -> Bounds {
        self.field.bounds
    }

    /// Number of keyframes so far, the anchor included.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Always false: the anchor is there from the start.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Tracks `frame` from `start` against the current field with `config`'s tracking
    /// settings (its field and loss settings are the session's), and changes nothing:
    /// what tracking alone would make of a start (for tests of the tracker's basin, and
    /// to check a registration against the model).
    pub fn track_only(
        &self,
        frame: &RgbdFrame,
        start: Pose,
        config: &OptimizeConfig,
        seed: u64,
    ) -> TrackOutcome {
        let pixels =
            KeyframePixels::with_color_mask(frame, self.config.edge_px, &self.config.color_mask);
        let config = OptimizeConfig {
            field: self.config.field,
            sampling: self.config.sampling,
            losses: self.config.losses,
            color_mask: self.config.color_mask,
            exposure: self.config.exposure,
            ..config.clone()
        };
        let objective = Objective {
            config: &config,
            device: self.device,
        };
        let mut rng = rng_for(seed, self.poses.len(), 6);
        let frozen = self.field.frozen();
        let batch = Batch::new(
            vec![pixels.sample(config.rays_per_keyframe, &mut rng)],
            &config.sampling,
            &mut rng,
        );
        let exposure = *self.exposures.last().expect("the anchor");
        let tracked = track(
            &frozen,
            &pixels,
            batch.clone(),
            &start,
            exposure,
            &objective,
            &mut rng,
        );
        TrackOutcome {
            pose: tracked.pose,
            loss_first: tracked.first,
            loss_best: tracked.best,
            best_iter: tracked.best_iter,
            depth_agreement: objective.depth_agreement(&frozen, &batch, &tracked.pose),
        }
    }

    /// Tracks `frame` from `untracked` against the current field, adds it to the batch
    /// and maps the batch.
    pub fn add_keyframe(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, true, None)
    }

    /// As [`FrameToModel::add_keyframe`], with a second chance: when tracking from the
    /// untracked and constant-velocity starts fails the depth-agreement gate (it did
    /// not converge), `recovery` is asked for another relative pose `prev_from_this`
    /// (from the previous keyframe to this one, e.g. a global registration that needs
    /// no start) with its label; tracking runs again from the previous keyframe's pose
    /// composed with it, on the same rays, and the keyframe is kept and mapped when that
    /// passes the gate. `recovery` is called only for keyframes that fail, so it may be
    /// expensive. The previous keyframe's pose is whatever it kept: its mapped pose, or
    /// its untracked one if it was skipped itself (then a recovery from it can fail the
    /// gate too, and the keyframe is skipped, as without one).
    pub fn add_keyframe_with_recovery(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        recovery: &mut dyn FnMut() -> Option<(String, Pose)>,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, true, Some(recovery))
    }

    /// Adds `frame` at `untracked` without tracking it (its tracked pose is the untracked
    /// one) and maps the batch, poses included: the trainer's ablation without pose
    /// optimisation before mapping.
    pub fn add_keyframe_untracked(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
    ) -> Result<Added<'_>, OptimizeError> {
        self.add(frame, untracked, false, None)
    }

    fn add(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        tracking: bool,
        recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>>,
    ) -> Result<Added<'_>, OptimizeError> {
        let config = self.config.clone();
        let i = self.poses.len();
        let pixels = KeyframePixels::with_color_mask(frame, config.edge_px, &config.color_mask);
        if pixels.candidate_count() == 0 {
            return Err(OptimizeError::TooSmall {
                index: i,
                id: frame.id.clone(),
                edge_px: config.edge_px,
            });
        }
        let mut record = self.new_record(i, untracked, &pixels);
        if record.depth_fraction < MIN_DEPTH_FRACTION {
            record.skipped = Some(format!(
                "valid depth on {:.2} % of its pixels (fewer than {:.0} %)",
                100.0 * record.depth_fraction,
                100.0 * MIN_DEPTH_FRACTION
            ));
            return Ok(self.skip(record));
        }
        if !tracking {
            record.tracking_start = "not tracked".into();
            return Ok(self.join_and_map(record, pixels, untracked, None));
        }
        let start = Instant::now();
        let objective = Objective {
            config: &config,
            device: self.device,
        };
        let mut rng = rng_for(config.seed, i, 2);
        let batch = Batch::new(
            vec![pixels.sample(config.rays_per_keyframe, &mut rng)],
            &config.sampling,
            &mut rng,
        );
        let round = TrackingRound {
            frozen: self.field.frozen(),
            pixels: &pixels,
            batch,
            objective,
            rng,
            start,
        };
        let mut tracked = self.track_from_starts(&round, untracked, &mut record);
        if record.tracking_depth_agreement < config.tracking_min_depth_agreement {
            match self.recover(&round, &mut record, recovery) {
                Some(again) => tracked = again,
                None => return Ok(self.skip(record)),
            }
        }
        let exposure = config.exposure.then_some(tracked.exposure);
        Ok(self.join_and_map(record, pixels, tracked.pose, exposure))
    }

    /// Keyframe `i`'s record before tracking: every pose the untracked one.
    fn new_record(
        &self,
        i: usize,
        untracked: Pose,
        pixels: &KeyframePixels,
    ) -> KeyframeDiagnostics {
        KeyframeDiagnostics {
            index: i,
            untracked,
            tracking_start: "given".into(),
            tracking_start_losses: Vec::new(),
            tracked: untracked,
            mapped: untracked,
            exposure: *self.exposures.last().expect("the anchor"),
            tracking_loss_first: f64::NAN,
            tracking_loss_best: f64::NAN,
            tracking_best_iter: 0,
            tracking_loss_sampling_std: f64::NAN,
            tracking_depth_agreement: f64::NAN,
            mapping_loss_last: f64::NAN,
            tracking_s: 0.0,
            mapping_s: 0.0,
            depth_fraction: pixels.depth_fraction(),
            color_fraction: pixels.color_fraction(),
            skipped: None,
            notes: pixels.color_note().map(String::from).into_iter().collect(),
            non_finite: false,
        }
    }

    /// Tracks from the untracked pose and (with `tracking_constant_velocity`) the
    /// constant-velocity pose, and records the start that ends at the lower loss.
    fn track_from_starts(
        &self,
        round: &TrackingRound,
        untracked: Pose,
        record: &mut KeyframeDiagnostics,
    ) -> Tracked {
        let i = record.index;
        let mut starts = vec![("given", untracked)];
        if round.objective.config.tracking_constant_velocity && i >= 2 {
            let (a, b) = (self.poses[i - 2], self.poses[i - 1]);
            starts.push(("constant velocity", Pose(b.0 * (a.inverse().0 * b.0))));
        }
        let mut best: Option<(&str, Tracked)> = None;
        for (name, pose) in &starts {
            // Every start sees the same rays and samples (and, with fresh samples, the
            // same sequence of them), so their losses compare.
            let tracked = round.track(pose, record.exposure);
            record.tracking_start_losses.push(tracked.best);
            if best.as_ref().is_none_or(|(_, b)| tracked.best < b.best) {
                best = Some((name, tracked));
            }
        }
        let (name, tracked) = best.expect("one start at least");
        record.tracking_start = name.to_string();
        record.tracking_s = round.start.elapsed().as_secs_f64();
        let agreement = round.depth_agreement(&tracked);
        round.record(record, &tracked, agreement);
        tracked
    }

    /// The second chance of a keyframe whose tracking did not converge: tracking from
    /// the recovery's start, kept when it passes the depth-agreement gate. None when
    /// the keyframe is to be skipped (the record says why).
    fn recover(
        &self,
        round: &TrackingRound,
        record: &mut KeyframeDiagnostics,
        recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>>,
    ) -> Option<Tracked> {
        let gate = round.objective.config.tracking_min_depth_agreement;
        let first_try = record.tracking_depth_agreement;
        let mut recovered = None;
        let asked = Instant::now();
        let alternative = recovery.and_then(|r| r());
        // The registration's own time is not tracking time.
        let registration_s = asked.elapsed().as_secs_f64();
        if let Some((label, prev_from_this)) = alternative {
            let pose = Pose(self.poses[record.index - 1].0 * prev_from_this.0);
            let again = round.track(&pose, record.exposure);
            record.tracking_start_losses.push(again.best);
            let agreement = round.depth_agreement(&again);
            record.tracking_s = round.start.elapsed().as_secs_f64() - registration_s;
            record.notes.push(format!(
                "{label}: registration {registration_s:.1} s, depth agreement {agreement:.2}"
            ));
            recovered = Some((label, again, agreement));
        }
        match recovered {
            Some((label, again, agreement)) if agreement >= gate => {
                record.notes.push(format!(
                    "recovered: tracking from the {} start did not converge (depth agreement {:.2}); tracked from {label} instead (agreement {:.2})",
                    record.tracking_start, first_try, agreement
                ));
                record.tracking_start = label;
                round.record(record, &again, agreement);
                Some(again)
            }
            other => {
                let also = match other {
                    Some((label, _, agreement)) => {
                        format!(", {:.0} % from {label}", 100.0 * agreement)
                    }
                    None => String::new(),
                };
                record.skipped = Some(format!(
                    "tracking did not converge: rendered depth agrees with the measured depth on {:.0} % of the rays{also} (fewer than {:.0} %); the untracked pose is kept and the keyframe is not mapped",
                    100.0 * first_try,
                    100.0 * gate
                ));
                None
            }
        }
    }

    /// Adds a keyframe at `pose` to the batch, maps the batch and says whether it is
    /// complete.
    fn join_and_map(
        &mut self,
        mut record: KeyframeDiagnostics,
        pixels: KeyframePixels,
        pose: Pose,
        exposure: Option<Affine>,
    ) -> Added<'_> {
        let config = self.config.clone();
        let i = record.index;
        let exposure = exposure.unwrap_or(if config.exposure {
            record.exposure
        } else {
            [0.0, 0.0]
        });
        self.pixels.push(Some(pixels));
        self.poses.push(pose);
        self.exposures.push(exposure);
        self.batch.push(i);
        let start = Instant::now();
        let mut rng = rng_for(config.seed, i, 3);
        let mapped = self.map(config.mapping_iters, &mut rng);
        record.mapping_s = start.elapsed().as_secs_f64();
        record.mapping_loss_last = mapped.last;
        record.non_finite |= mapped.note.is_some();
        record.notes.extend(mapped.note);
        record.mapped = self.poses[i];
        record.exposure = self.exposures[i];
        self.keyframes.push(record);
        let completed_batch = (self.batch.len() >= config.batch_size).then(|| {
            let full = std::mem::take(&mut self.batch);
            self.batch = vec![i];
            full
        });
        Added {
            diagnostics: self.keyframes.last().expect("just pushed"),
            completed_batch,
        }
    }

    /// Records a keyframe that is not mapped: it keeps its untracked pose.
    fn skip(&mut self, record: KeyframeDiagnostics) -> Added<'_> {
        self.pixels.push(None);
        self.poses.push(record.untracked);
        self.exposures
            .push(*self.exposures.last().expect("the anchor"));
        self.keyframes.push(record);
        Added {
            diagnostics: self.keyframes.last().expect("just pushed"),
            completed_batch: None,
        }
    }
}

/// One keyframe's tracking: the frozen field, the keyframe's rays with their sample
/// depths, and the random stream every start begins from.
struct TrackingRound<'a> {
    frozen: Field,
    pixels: &'a KeyframePixels,
    batch: Batch,
    objective: Objective<'a>,
    rng: ChaCha8Rng,
    /// When tracking began.
    start: Instant,
}

impl TrackingRound<'_> {
    /// Tracking from `pose`, on the round's rays and from its random stream.
    fn track(&self, pose: &Pose, exposure: Affine) -> Tracked {
        track(
            &self.frozen,
            self.pixels,
            self.batch.clone(),
            pose,
            exposure,
            &self.objective,
            &mut self.rng.clone(),
        )
    }

    /// The fraction of the rays whose rendered depth agrees at `tracked`'s pose.
    fn depth_agreement(&self, tracked: &Tracked) -> f64 {
        self.objective
            .depth_agreement(&self.frozen, &self.batch, &tracked.pose)
    }

    /// Records `tracked` (of depth agreement `agreement`) as the keyframe's tracking.
    fn record(&self, record: &mut KeyframeDiagnostics, tracked: &Tracked, agreement: f64) {
        let seed = self.objective.config.seed;
        record.tracking_loss_sampling_std = sampling_spread(
            &self.frozen,
            &self.batch,
            tracked,
            &self.objective,
            &mut rng_for(seed, record.index, 5),
        );
        record.tracking_depth_agreement = agreement;
        record.tracked = tracked.pose;
        record.tracking_loss_first = tracked.first;
        record.tracking_loss_best = tracked.best;
        record.tracking_best_iter = tracked.best_iter;
        record.non_finite |= tracked.note.is_some();
        record.notes.extend(tracked.note.clone());
    }
}
