//! One subsequence of the unsupervised loop: its keyframes registered by F, their
//! poses from the field or F's chain, and F's Adam steps on each completed batch.

use field::{Bounds, FrameToModel};
use rgbd::RegistrationMethod as _;
use rgbd::preprocess::preprocess_urr;
use rgbd::{FramePair, Pose, RgbdFrame, Sequence};

use crate::classic::{self, ClassicConfig};
use crate::learned::features_and_pose;
use crate::matching::MatchConfig;
use crate::model::input::ModelInput;
use crate::model::{ModelConfig, RegistrationModel};
use crate::train::data::TrainPair;
use crate::train::objective::{LossValues, objective};
use crate::train::optimizer::Optimizer;
use crate::train::{Stage, TrainConfig, batch_targets};

use super::poses::Poses;
use super::records::{BatchStep, KeyframeRegistration, SubsequenceRecord};
use super::{LossChoice, Progress, Recovery, Subsequence, UnsupervisedConfig};
use crate::train::error::{Result, TrainError, bail, ensure};

#[allow(clippy::too_many_arguments)]
pub(super) fn run_subsequence(
    sequence: &Sequence,
    sub: &Subsequence,
    config: &TrainConfig,
    settings: &UnsupervisedConfig,
    global: usize,
    epoch: usize,
    model: &mut RegistrationModel,
    optimizer: &mut Optimizer,
    steps: &mut usize,
    record: &mut SubsequenceRecord,
    field_device: field::device::Device,
    progress: &mut dyn FnMut(Progress),
) -> Result<()> {
    let frames = load_keyframes(sequence, sub)?;
    let small: Vec<RgbdFrame> = frames.iter().map(preprocess_urr).collect();
    let registrar = Registrar::new(&small, config);
    // F's registrations before it changes: the chain for the bounds, and the untracked
    // poses until the first step.
    let mut first: Vec<Pose> = vec![Pose::identity()];
    for i in 1..frames.len() {
        let r = registrar.register(model, i, 0);
        first.push(registrar.checked(r, record)?);
    }
    let mut chain = vec![Pose::identity()];
    for delta in &first[1..] {
        chain.push(Pose(chain.last().expect("anchor").0 * delta.0));
    }
    let mut poses = start_poses(config, settings, global, &frames, &chain, field_device)?;
    let mut untracked = vec![Pose::identity()];
    let mut tracked = vec![Pose::identity()];
    let steps_at_start = *steps;
    for i in 1..frames.len() {
        let delta = if *steps == steps_at_start {
            first[i]
        } else {
            let r = registrar.register(model, i, *steps - steps_at_start);
            registrar.checked(r, record)?
        };
        let pose = Pose(poses.poses()[i - 1].0 * delta.0);
        untracked.push(pose);
        // The recovery registers the full-resolution keyframes, as `f2m optimize-poses`
        // does; it is asked only for keyframes that fail the gate.
        let mut recover = || fpfh_recovery(&frames, i);
        let recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>> = match settings.recovery {
            Recovery::Fpfh => Some(&mut recover),
            Recovery::None => None,
        };
        let (t, skipped, batch) =
            poses.add(&frames[i], pose, settings.pose_optimisation, recovery)?;
        tracked.push(t);
        progress(Progress::Keyframe {
            subsequence: sub,
            index: i,
            skipped: skipped.as_deref(),
        });
        if let Some(batch) = batch {
            train_on_batch(
                &batch,
                &small,
                poses.poses(),
                config,
                settings,
                epoch,
                model,
                optimizer,
                steps,
                record,
                progress,
            )?;
        }
    }
    let rest = poses.remaining_batch();
    if rest.len() >= 2 {
        train_on_batch(
            &rest,
            &small,
            poses.poses(),
            config,
            settings,
            epoch,
            model,
            optimizer,
            steps,
            record,
            progress,
        )?;
    }
    record.untracked = untracked;
    record.tracked = tracked;
    record.mapped = poses.poses().to_vec();
    if let Poses::Field(f) = &poses {
        record.field = f.diagnostics();
    }
    Ok(())
}

/// `steps_per_batch` Adam steps of F on the pairs of consecutive members of `batch`,
/// with `poses` as their targets.
#[allow(clippy::too_many_arguments)]
fn train_on_batch(
    batch: &[usize],
    small: &[RgbdFrame],
    poses: &[Pose],
    config: &TrainConfig,
    settings: &UnsupervisedConfig,
    epoch: usize,
    model: &mut RegistrationModel,
    optimizer: &mut Optimizer,
    steps: &mut usize,
    record: &mut SubsequenceRecord,
    progress: &mut dyn FnMut(Progress),
) -> Result<()> {
    let pairs: Vec<TrainPair> = batch
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            TrainPair {
                id: format!("{}:{}:{}", record.sequence, small[a].id, small[b].id),
                pair: FramePair {
                    gt_ref_from_src: Some(Pose(poses[a].inverse().0 * poses[b].0)),
                    ..FramePair::new(small[a].clone(), small[b].clone())
                },
            }
        })
        .collect();
    let refs: Vec<&TrainPair> = pairs.iter().collect();
    let mut objective_config = config.objective;
    match settings.loss {
        LossChoice::Circle => objective_config.corr_weight = 0.0,
        LossChoice::Corr => objective_config.circle_weight = 0.0,
        LossChoice::Both => {}
    }
    let step_config = TrainConfig {
        objective: objective_config,
        ..config.clone()
    };
    for _ in 0..settings.steps_per_batch {
        let (input, targets) = batch_targets(&refs, &step_config, (*steps as u64) << 8)?;
        let features = model.forward(&input);
        let (surrogate, loss): (_, LossValues) =
            objective(&features, input.side, &targets, &objective_config);
        ensure!(
            loss.total.is_finite(),
            "F's loss on keyframes {batch:?} is {}; the step is not taken",
            loss.total
        );
        optimizer.step(config.lr_at(epoch), model, &surrogate);
        *steps += 1;
        record.steps.push(BatchStep {
            step: *steps,
            keyframes: batch.to_vec(),
            loss: loss.total,
            circle: loss.circle,
            corr: loss.corr,
        });
        progress(Progress::Step(record.steps.last().expect("just pushed")));
    }
    Ok(())
}

/// The keyframes of `sub`, each with valid depth on at least
/// `field::optimize::MIN_DEPTH_FRACTION` of its pixels.
fn load_keyframes(sequence: &Sequence, sub: &Subsequence) -> Result<Vec<RgbdFrame>> {
    let frames: Vec<RgbdFrame> = sub
        .keyframes
        .iter()
        .map(|&i| sequence.load(i))
        .collect::<rgbd::Result<_>>()?;
    debug_assert!(frames.iter().all(|f| f.world_from_camera.is_none()));
    for f in &frames {
        let valid = f
            .depth
            .data
            .iter()
            .filter(|&&d| rgbd::image::is_valid_depth(d))
            .count();
        if (valid as f64) < field::optimize::MIN_DEPTH_FRACTION * f.depth.data.len() as f64 {
            bail!(
                "keyframe {} has valid depth on {:.2} % of its pixels",
                f.id,
                100.0 * valid as f64 / f.depth.data.len().max(1) as f64
            );
        }
    }
    Ok(frames)
}

/// F's registration of a keyframe onto the previous one, at inference settings.
struct Registrar<'a> {
    /// The keyframes at the model's input size.
    small: &'a [RgbdFrame],
    inference_config: ModelConfig,
    matching: &'a MatchConfig,
}

impl<'a> Registrar<'a> {
    fn new(small: &'a [RgbdFrame], config: &'a TrainConfig) -> Self {
        let mut inference_config = config.model;
        inference_config.k_v2g = config.test_k_v2g;
        Registrar {
            small,
            inference_config,
            matching: &config.matching,
        }
    }

    /// Keyframe `i` onto `i - 1` by `model`, after `model_steps` steps of F in this
    /// subsequence.
    fn register(
        &self,
        model: &RegistrationModel,
        i: usize,
        model_steps: usize,
    ) -> KeyframeRegistration {
        let small = self.small;
        let input = ModelInput::new(&[&small[i], &small[i - 1]], &self.inference_config);
        let result = match input {
            Ok(input) => {
                let features = model.describe(&input);
                features_and_pose(&input, &features, self.matching)
                    .map(|(p, _)| p.ref_from_src)
                    .ok_or_else(|| "fewer than 3 matches".to_string())
            }
            Err(e) => Err(e.to_string()),
        };
        KeyframeRegistration {
            index: i,
            prev_from_this: result.as_ref().ok().copied(),
            failure: result.err(),
            model_steps,
        }
    }

    /// The registration's pose, or the error that skips the subsequence; recorded
    /// either way.
    fn checked(&self, r: KeyframeRegistration, record: &mut SubsequenceRecord) -> Result<Pose> {
        let small = self.small;
        let out = r.prev_from_this.ok_or_else(|| {
            TrainError::invalid(format!(
                "F's registration of keyframe {} ({}) onto {} failed: {}",
                r.index,
                small[r.index].id,
                small[r.index - 1].id,
                r.failure.clone().unwrap_or_default()
            ))
        });
        record.registrations.push(r);
        out
    }
}

/// Where the subsequence's poses come from: a fresh field over the keyframes' depth
/// under F's first chain (frame-to-model), or F's chain itself (frame-to-frame).
fn start_poses(
    config: &TrainConfig,
    settings: &UnsupervisedConfig,
    global: usize,
    frames: &[RgbdFrame],
    chain: &[Pose],
    field_device: field::device::Device,
) -> Result<Poses> {
    let mut field_config = settings.field.clone();
    field_config.seed = config.seed ^ ((global as u64) << 20);
    Ok(match config.stage {
        Stage::F2m => {
            let bounds = Bounds::from_depth(frames, chain, 8, field_config.bounds_margin_m)
                .ok_or_else(|| TrainError::invalid("no keyframe has valid depth"))?;
            Poses::Field(Box::new(FrameToModel::new(
                &frames[0],
                Pose::identity(),
                bounds,
                &field_config,
                field_device,
            )?))
        }
        _ => Poses::Chained {
            poses: vec![Pose::identity()],
            batch: vec![0],
            batch_size: field_config.batch_size,
        },
    })
}

/// The recovery start of keyframe `i`: FPFH + RANSAC + ICP of the full-resolution
/// keyframes onto keyframe `i - 1`, as `f2m optimize-poses` does; asked only for
/// keyframes that fail the gate.
fn fpfh_recovery(frames: &[RgbdFrame], i: usize) -> Option<(String, Pose)> {
    let pair = FramePair::new(frames[i - 1].clone(), frames[i].clone());
    match classic::fpfh(&ClassicConfig::default()).register(&pair) {
        Ok(e) => Some(("fpfh recovery".into(), e.est_ref_from_src)),
        Err(e) => {
            log::warn!(
                "keyframe {} ({}): the fpfh recovery registration failed: {e}",
                i,
                frames[i].id
            );
            None
        }
    }
}
