//! The unsupervised stages (METHOD.md §4-5): the registration model F trained on
//! **unposed** RGB-D sequences, scene by scene, on poses it helps make.
//!
//! Every sequence of the dataset (the `split`'s, or all) is cut into subsequences of
//! `subsequence_frames` frames; inside each, every `keyframe_every`-th frame is a
//! keyframe and the first is the anchor (identity). For each next keyframe `i`, F
//! registers it onto keyframe `i - 1` (METHOD.md §3: mutual top-k, randomised weighted
//! SVD) and its untracked pose is `T_i = T^_{i-1} Delta_{i-1,i}`. Then:
//!
//! - **frame-to-model** ([`Stage::F2m`]): `field::FrameToModel` tracks the keyframe
//!   against the frozen field and maps the batch (field and poses together); when the
//!   batch holds `batch_size` keyframes (the field config's), F takes `steps_per_batch`
//!   Adam steps on the pairs of consecutive batch members, with the mapped poses as
//!   targets (circle + correspondence loss within `tau`, [`super::objective`]), and the
//!   batch restarts from its last keyframe. Without `pose_optimisation` tracking is
//!   skipped (mapping still adjusts the poses).
//! - **frame-to-frame** ([`Stage::F2f`]): the same loop without a field: the poses are
//!   F's registrations chained, and the batches train F on them.
//!
//! The keyframes left in the last, incomplete batch of a subsequence (two or more) train
//! F too, so that no keyframe pair goes unused. The field's bounds are the keyframes'
//! depth under the poses F gives at the start of the subsequence (plus the field's
//! margin); while F is unchanged those registrations are reused, after a step they are
//! made again with the new F, as the loop above says.
//!
//! **Ground truth is never read**: the sequences are opened without poses
//! (`DatasetEntry::unposed_sequences`: every frame with colour and depth is kept whatever its pose,
//! so not even which frames exist depends on ground truth). Poses are only compared
//! with the ground truth afterwards, for reporting ([`super::pose_quality`]).
//!
//! A subsequence that cannot be used (a keyframe without valid depth, a registration
//! with too few matches, a non-finite loss in F or in the field) is skipped with its
//! reason, and F returns to its state before that subsequence: nothing it did reaches
//! the checkpoint. The checkpoint (`last/`) is saved after every subsequence, with the
//! subsequences completed; a rerun continues at the first unfinished one and ends with
//! the same files as an uninterrupted run. Every random choice derives from
//! `(seed, subsequence, step)`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use field::optimize::KeyframeDiagnostics;
use field::{Bounds, FrameToModel, OptimizeConfig};
use rgbd::RegistrationMethod as _;
use rgbd::preprocess::preprocess_urr;
use rgbd::{DatasetEntry, FramePair, Pose, RgbdFrame, Sequence};

use super::checkpoint::{self, TrainState};
use super::data::TrainPair;
use super::objective::{LossValues, objective};
use super::{Stage, TrainConfig, adam, append_csv, batch_targets};
use crate::classic::FpfhMethod;
use crate::learned::features_and_pose;
use crate::model::RegistrationModel;
use crate::model::input::ModelInput;

/// Which losses train F (the paper's ablation: dropping the circle loss hurts badly,
/// dropping the correspondence loss a little).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LossChoice {
    /// Circle loss only.
    Circle,
    /// Correspondence loss only.
    Corr,
    /// Both (the paper).
    Both,
}

/// The second tracking start of a frame-to-model keyframe that fails the depth-agreement
/// gate (`field::FrameToModel::add_keyframe_with_recovery`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Recovery {
    /// FPFH + RANSAC + ICP between the keyframe and the previous one
    /// (`classic::FpfhMethod`'s defaults, the frames at full resolution).
    Fpfh,
    /// None: the keyframe is skipped (the default of configurations written before
    /// this setting existed, which had none).
    #[default]
    None,
}

/// The unsupervised stages' settings (in `config.json` under `unsupervised`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnsupervisedConfig {
    /// The split whose sequences train (`None`: every sequence of the dataset).
    pub split: Option<String>,
    /// Frames per subsequence (200).
    pub subsequence_frames: usize,
    /// A keyframe every this many frames (20).
    pub keyframe_every: usize,
    /// Use only the first N subsequences.
    pub subsequences: Option<usize>,
    /// Track each keyframe against the field before mapping (the paper); off is the
    /// ablation "without pose optimisation".
    pub pose_optimisation: bool,
    /// Where tracking starts again when it fails the gate (frame-to-model with
    /// `pose_optimisation` only).
    #[serde(default)]
    pub recovery: Recovery,
    /// Which losses train F.
    pub loss: LossChoice,
    /// Adam steps on each completed batch.
    pub steps_per_batch: usize,
    /// The warm-up checkpoint F starts from, as given (`None`: F's seeded
    /// initialisation, the paper's "without warm-up").
    pub init_checkpoint: Option<String>,
    /// The field, tracking and mapping (its `batch_size` is B, its `seed` is replaced
    /// per subsequence).
    pub field: OptimizeConfig,
}

impl UnsupervisedConfig {
    /// The paper's loop (METHOD.md §4: subsequences of 200 frames, keyframes every 20)
    /// on the field's defaults (batch of 5 keyframes, 100 tracking iterations).
    pub fn paper() -> Self {
        UnsupervisedConfig {
            split: None,
            subsequence_frames: 200,
            keyframe_every: 20,
            subsequences: None,
            pose_optimisation: true,
            recovery: Recovery::Fpfh,
            loss: LossChoice::Both,
            steps_per_batch: 1,
            init_checkpoint: None,
            field: OptimizeConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The frame-to-model (`Stage::F2m`) or frame-to-frame (`Stage::F2f`) stage on
    /// `dataset`: one epoch at Adam 1e-4 (METHOD.md §5: 1 epoch on ScanNet), weight
    /// decay 1e-6, the paper's model and loop.
    pub fn unsupervised(stage: Stage, dataset: &str) -> Self {
        TrainConfig {
            stage,
            epochs: 1,
            unsupervised: Some(UnsupervisedConfig::paper()),
            ..TrainConfig::warmup(dataset)
        }
    }
}

/// One subsequence of the plan.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Subsequence {
    /// Position in the plan (0-based).
    pub index: usize,
    /// The sequence's name.
    pub sequence: String,
    /// Its frames `start..end`.
    pub start: usize,
    /// End (exclusive).
    pub end: usize,
    /// Frame indices of the keyframes (the first is the anchor).
    pub keyframes: Vec<usize>,
}

/// The subsequences of `sequences` and, for every part of a sequence that none covers,
/// the reason (a sequence or a tail shorter than one subsequence).
pub fn plan(
    sequences: &[Sequence],
    config: &UnsupervisedConfig,
) -> (Vec<Subsequence>, Vec<String>) {
    let (mut subs, mut left) = (Vec::new(), Vec::new());
    let len = config.subsequence_frames;
    for seq in sequences {
        let mut start = 0;
        while start + len <= seq.len() {
            subs.push(Subsequence {
                index: subs.len(),
                sequence: seq.name.clone(),
                start,
                end: start + len,
                keyframes: (start..start + len)
                    .step_by(config.keyframe_every)
                    .collect(),
            });
            start += len;
        }
        if start < seq.len() {
            left.push(format!(
                "sequence {}: frames {start}..{} ({} frames) are shorter than one subsequence of {len} and are not used",
                seq.name,
                seq.len(),
                seq.len() - start
            ));
        }
    }
    if let Some(n) = config.subsequences {
        subs.truncate(n);
    }
    (subs, left)
}

/// F's registration of one keyframe onto the previous one.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct KeyframeRegistration {
    /// Keyframe index within the subsequence (its source; `index - 1` is the reference).
    pub index: usize,
    /// `prev_from_this`, when F found one.
    pub prev_from_this: Option<Pose>,
    /// Why not, when it did not.
    pub failure: Option<String>,
    /// Steps F had taken in this subsequence when it registered.
    pub model_steps: usize,
}

/// One Adam step of F on a batch.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct BatchStep {
    /// Global step (1-based).
    pub step: usize,
    /// Keyframe indices of the batch (consecutive members form the pairs).
    pub keyframes: Vec<usize>,
    /// Total loss.
    pub loss: f64,
    /// Circle loss.
    pub circle: f64,
    /// Correspondence loss, metres.
    pub corr: f64,
}

/// What a subsequence did (`subsequences/NNNN.json`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct SubsequenceRecord {
    /// Position in the plan.
    pub index: usize,
    /// Epoch (0-based).
    pub epoch: usize,
    /// Sequence name.
    pub sequence: String,
    /// Frame indices of the keyframes.
    pub keyframes: Vec<usize>,
    /// Their frame ids.
    pub frame_ids: Vec<String>,
    /// `frame-to-model` or `frame-to-frame`.
    pub stage: Stage,
    /// Why it was skipped, if it was (F is then as it was before it).
    pub skipped: Option<String>,
    /// F's registrations, in the order they were made.
    pub registrations: Vec<KeyframeRegistration>,
    /// `anchor_from_keyframe` before tracking (chained from F's registrations onto the
    /// previous mapped pose).
    pub untracked: Vec<Pose>,
    /// After tracking (frame-to-model; the untracked poses otherwise).
    pub tracked: Vec<Pose>,
    /// The poses F trained on: after mapping (frame-to-model), F's chain (frame-to-frame).
    pub mapped: Vec<Pose>,
    /// The field's record per keyframe after the anchor (frame-to-model; written, not
    /// read back: its unset losses are NaN, which JSON stores as null).
    #[serde(default, skip_deserializing)]
    pub field: Vec<KeyframeDiagnostics>,
    /// F's steps.
    pub steps: Vec<BatchStep>,
    /// Wall time, seconds.
    pub seconds: f64,
    /// The process's resident memory after it, and its peak so far, MiB (where the OS
    /// says).
    pub resident_mib: Option<(f64, f64)>,
}

/// What the trainer reports while it runs.
#[derive(Clone, Debug)]
pub enum Progress<'a> {
    /// The plan is made; `done` subsequences were completed before (resumed).
    Planned {
        /// The subsequences per epoch.
        subsequences: &'a [Subsequence],
        /// Parts of sequences no subsequence covers, with why.
        unused: &'a [String],
        /// Subsequences (over all epochs) already done.
        done: usize,
        /// Keyframes per epoch.
        keyframes: usize,
    },
    /// A keyframe was registered, tracked and mapped (or, by the field, not: its
    /// tracking did not converge and it keeps its untracked pose).
    Keyframe {
        /// Subsequence.
        subsequence: &'a Subsequence,
        /// Keyframe index in it.
        index: usize,
        /// Why the field did not track and map it, if it did not.
        skipped: Option<&'a str>,
    },
    /// F took a step.
    Step(&'a BatchStep),
    /// A subsequence ended (trained or skipped).
    Done(&'a SubsequenceRecord),
}

/// Trains (or resumes) the unsupervised stage of `config` into `out`: sequences from
/// `entry`, F on `device` (an autodiff device), the field on `field_device` (a plain
/// device), starting from `init` (a model, e.g. a warm-up checkpoint's) or F's seeded
/// initialisation. With `stop_after`, the run stops after that many subsequences (the
/// checkpoint is complete and a rerun continues), as a killed run would.
#[allow(clippy::too_many_arguments)]
pub fn train_unsupervised(
    entry: &DatasetEntry,
    config: &TrainConfig,
    init: Option<RegistrationModel>,
    out: &Path,
    device: &Device,
    field_device: &Device,
    provenance: serde_json::Value,
    progress: &mut dyn FnMut(Progress),
    stop_after: Option<usize>,
) -> anyhow::Result<Vec<SubsequenceRecord>> {
    let settings = config
        .unsupervised
        .as_ref()
        .context("the configuration has no unsupervised settings")?;
    anyhow::ensure!(
        matches!(config.stage, Stage::F2m | Stage::F2f),
        "stage {:?} is not an unsupervised stage",
        config.stage
    );
    anyhow::ensure!(
        settings.subsequence_frames > 0 && settings.keyframe_every > 0,
        "subsequence frames and keyframe spacing must be positive"
    );
    anyhow::ensure!(
        settings.field.batch_size >= 2,
        "a batch holds at least 2 keyframes (one pair)"
    );
    anyhow::ensure!(
        config.epochs > 0 && settings.steps_per_batch > 0,
        "epochs and steps per batch must be positive"
    );
    config
        .model
        .validate()
        .map_err(|e| anyhow::anyhow!("model config: {e}"))?;
    std::fs::create_dir_all(out.join("subsequences"))
        .with_context(|| format!("creating {}", out.display()))?;
    let state = checkpoint::open_run(out, config, &provenance)?;
    let sequences = entry.unposed_sequences(settings.split.as_deref())?;
    let (subsequences, unused) = plan(&sequences, settings);
    anyhow::ensure!(
        !subsequences.is_empty(),
        "dataset {}: no sequence has {} frames (one subsequence); {}",
        entry.name,
        settings.subsequence_frames,
        unused.join("; ")
    );
    let done = state.map_or(0, |s| s.subsequences_completed);
    let mut steps = state.map_or(0, |s| s.steps);
    checkpoint::truncate_log(&out.join("steps.csv"), steps)?;
    progress(Progress::Planned {
        subsequences: &subsequences,
        unused: &unused,
        done,
        keyframes: subsequences.iter().map(|s| s.keyframes.len()).sum(),
    });
    let fresh = |device: &Device| -> (RegistrationModel, ModuleOptimizer) {
        let model = init
            .clone()
            .unwrap_or_else(|| RegistrationModel::new(&config.model, device));
        (model, adam(config))
    };
    // The state after the last completed subsequence (the saved one, or the start).
    let restore = |device: &Device| -> anyhow::Result<(RegistrationModel, ModuleOptimizer)> {
        if checkpoint::last_dir(out).is_some() {
            let optimizer = checkpoint::load_optimizer(out, adam(config))?;
            Ok((checkpoint::load_model(out, device)?.0, optimizer))
        } else {
            Ok(fresh(device))
        }
    };
    let (mut model, mut optimizer) = if done > 0 {
        restore(device)?
    } else {
        fresh(device)
    };
    let total = subsequences.len() * config.epochs;
    let mut records = Vec::new();
    let last = stop_after.map_or(total, |n| (done + n).min(total));
    for global in done..last {
        let epoch = global / subsequences.len();
        let sub = &subsequences[global % subsequences.len()];
        let sequence = sequences
            .iter()
            .find(|s| s.name == sub.sequence)
            .expect("planned from these sequences");
        let started = Instant::now();
        let mut record = SubsequenceRecord {
            index: global,
            epoch,
            sequence: sub.sequence.clone(),
            keyframes: sub.keyframes.clone(),
            frame_ids: sub
                .keyframes
                .iter()
                .map(|&i| sequence.records[i].id.clone())
                .collect(),
            stage: config.stage,
            skipped: None,
            registrations: Vec::new(),
            untracked: Vec::new(),
            tracked: Vec::new(),
            mapped: Vec::new(),
            field: Vec::new(),
            steps: Vec::new(),
            seconds: 0.0,
            resident_mib: None,
        };
        let steps_before = steps;
        let outcome = run_subsequence(
            sequence,
            sub,
            config,
            settings,
            global,
            epoch,
            &mut model,
            &mut optimizer,
            &mut steps,
            &mut record,
            field_device,
            progress,
        );
        if let Err(why) = outcome {
            record.skipped = Some(format!("{why:#}"));
            if steps != steps_before {
                (model, optimizer) = restore(device)?;
                steps = steps_before;
                checkpoint::truncate_log(&out.join("steps.csv"), steps)?;
            }
            record.steps.clear();
        } else {
            for s in &record.steps {
                append_csv(
                    &out.join("steps.csv"),
                    "step,epoch,subsequence,lr,loss,circle,corr",
                    &format!(
                        "{},{},{},{:e},{:.6},{:.6},{:.6}",
                        s.step,
                        epoch + 1,
                        global,
                        config.lr_at(epoch),
                        s.loss,
                        s.circle,
                        s.corr
                    ),
                )?;
            }
        }
        record.seconds = started.elapsed().as_secs_f64();
        record.resident_mib = rgbd::provenance::resident_memory_mib();
        let path = out.join("subsequences").join(format!("{global:04}.json"));
        let json = serde_json::to_string_pretty(&record).expect("serialisable");
        rgbd::io::atomic_write_bytes(&path, json.as_bytes())?;
        checkpoint::save(
            out,
            &model,
            &optimizer,
            &TrainState {
                epochs_completed: (global + 1) / subsequences.len(),
                steps,
                finished: global + 1 == total,
                subsequences_completed: global + 1,
            },
        )?;
        progress(Progress::Done(&record));
        records.push(record);
    }
    Ok(records)
}

/// The records of a checkpoint directory's completed subsequences, in order (a record
/// written by a run that stopped before saving the checkpoint after it is left out).
pub fn read_records(out: &Path) -> anyhow::Result<Vec<SubsequenceRecord>> {
    let completed = checkpoint::read_state(out)?.map_or(0, |s| s.subsequences_completed);
    let dir = out.join("subsequences");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths.truncate(completed);
    paths
        .iter()
        .map(|p| {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
        })
        .collect()
}

/// Where the poses of a subsequence come from: the field, or F's chain.
enum Poses {
    Field(Box<FrameToModel>),
    Chained {
        poses: Vec<Pose>,
        batch: Vec<usize>,
        batch_size: usize,
    },
}

impl Poses {
    fn poses(&self) -> &[Pose] {
        match self {
            Poses::Field(f) => f.poses(),
            Poses::Chained { poses, .. } => poses,
        }
    }

    /// Adds the next keyframe at `untracked`: the pose it goes on with after tracking
    /// (its untracked one when the field did not accept the tracking), why the field
    /// left it out if it did, and, when a batch is complete, the batch.
    /// `recovery`, when given, is the second tracking start (see [`Recovery`]).
    fn add(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        track: bool,
        recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>>,
    ) -> anyhow::Result<(Pose, Option<String>, Option<Vec<usize>>)> {
        match self {
            Poses::Field(f) => {
                let added = match (track, recovery) {
                    (true, Some(recovery)) => {
                        f.add_keyframe_with_recovery(frame, untracked, recovery)?
                    }
                    (true, None) => f.add_keyframe(frame, untracked)?,
                    (false, _) => f.add_keyframe_untracked(frame, untracked)?,
                };
                let d = added.diagnostics;
                if d.non_finite {
                    anyhow::bail!(
                        "keyframe {} ({}): the field met a non-finite loss: {}",
                        d.index,
                        frame.id,
                        d.notes.join("; ")
                    );
                }
                let pose = if d.skipped.is_some() {
                    d.untracked
                } else {
                    d.tracked
                };
                Ok((pose, d.skipped.clone(), added.completed_batch))
            }
            Poses::Chained {
                poses,
                batch,
                batch_size,
            } => {
                poses.push(untracked);
                batch.push(poses.len() - 1);
                let full = (batch.len() >= *batch_size).then(|| {
                    let last = *batch.last().expect("just pushed");
                    std::mem::replace(batch, vec![last])
                });
                Ok((untracked, None, full))
            }
        }
    }

    /// The keyframes of the batch not yet trained on (the last, incomplete one).
    fn remaining_batch(&self) -> Vec<usize> {
        match self {
            Poses::Field(f) => f.current_batch().to_vec(),
            Poses::Chained { batch, .. } => batch.clone(),
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run_subsequence(
    sequence: &Sequence,
    sub: &Subsequence,
    config: &TrainConfig,
    settings: &UnsupervisedConfig,
    global: usize,
    epoch: usize,
    model: &mut RegistrationModel,
    optimizer: &mut ModuleOptimizer,
    steps: &mut usize,
    record: &mut SubsequenceRecord,
    field_device: &Device,
    progress: &mut dyn FnMut(Progress),
) -> anyhow::Result<()> {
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
            anyhow::bail!(
                "keyframe {} has valid depth on {:.2} % of its pixels",
                f.id,
                100.0 * valid as f64 / f.depth.data.len().max(1) as f64
            );
        }
    }
    let small: Vec<RgbdFrame> = frames.iter().map(preprocess_urr).collect();
    let mut inference_config = config.model;
    inference_config.k_v2g = config.test_k_v2g;
    let register = |model: &RegistrationModel, i: usize, model_steps: usize| {
        let valid = model.valid();
        let input = ModelInput::new(&[&small[i], &small[i - 1]], &inference_config);
        let result = match input {
            Ok(input) => {
                let features = valid.forward(&input);
                features_and_pose(&input, &features, &config.matching)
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
    };
    let checked = |r: KeyframeRegistration, record: &mut SubsequenceRecord| {
        let out = r.prev_from_this.ok_or_else(|| {
            anyhow::anyhow!(
                "F's registration of keyframe {} ({}) onto {} failed: {}",
                r.index,
                small[r.index].id,
                small[r.index - 1].id,
                r.failure.clone().unwrap_or_default()
            )
        });
        record.registrations.push(r);
        out
    };
    // F's registrations before it changes: the chain for the bounds, and the untracked
    // poses until the first step.
    let mut first: Vec<Pose> = vec![Pose::identity()];
    for i in 1..frames.len() {
        let r = register(model, i, 0);
        first.push(checked(r, record)?);
    }
    let mut chain = vec![Pose::identity()];
    for delta in &first[1..] {
        chain.push(Pose(chain.last().expect("anchor").0 * delta.0));
    }
    let mut field_config = settings.field.clone();
    field_config.seed = config.seed ^ ((global as u64) << 20);
    let mut poses = match config.stage {
        Stage::F2m => {
            let bounds = Bounds::from_depth(&frames, &chain, 8, field_config.bounds_margin_m)
                .context("no keyframe has valid depth")?;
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
    };
    let mut untracked = vec![Pose::identity()];
    let mut tracked = vec![Pose::identity()];
    let steps_at_start = *steps;
    for i in 1..frames.len() {
        let delta = if *steps == steps_at_start {
            first[i]
        } else {
            let r = register(model, i, *steps - steps_at_start);
            checked(r, record)?
        };
        let pose = Pose(poses.poses()[i - 1].0 * delta.0);
        untracked.push(pose);
        // The recovery registers the full-resolution keyframes, as `f2m optimize-poses`
        // does; it is asked only for keyframes that fail the gate.
        let mut recover = || -> Option<(String, Pose)> {
            let pair = FramePair::new(frames[i - 1].clone(), frames[i].clone());
            match FpfhMethod::default().register(&pair) {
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
        };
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
    optimizer: &mut ModuleOptimizer,
    steps: &mut usize,
    record: &mut SubsequenceRecord,
    progress: &mut dyn FnMut(Progress),
) -> anyhow::Result<()> {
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
        anyhow::ensure!(
            loss.total.is_finite(),
            "F's loss on keyframes {batch:?} is {}; the step is not taken",
            loss.total
        );
        let grads = GradientsParams::from_grads(surrogate.backward(), &*model);
        *model = optimizer.step(config.lr_at(epoch), model.clone(), grads);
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
