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
//!
//! Rooms: the settings, the plan and the run here; the records a run writes
//! ([`records`]); where a subsequence's poses come from (`poses`); one subsequence's
//! loop and F's steps on a batch (`subsequence`).

use std::path::Path;
use std::time::Instant;

use field::OptimizeConfig;
use rgbd::{DatasetEntry, Sequence};
use tch::Device;

use super::checkpoint::{self, TrainState};
use super::optimizer::Optimizer;
use super::{Stage, TrainConfig, append_csv};
use crate::model::RegistrationModel;

mod poses;
pub mod records;
mod subsequence;

use crate::train::error::{Result, TrainError, ensure};
pub use records::{BatchStep, KeyframeRegistration, SubsequenceRecord, read_records};
use subsequence::run_subsequence;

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
    /// (`classic::fpfh`'s defaults, the frames at full resolution).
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
/// `entry`, F on `device`, the field on `field_device`, starting from `init` (a model, e.g. a warm-up checkpoint's) or F's seeded
/// initialisation. With `stop_after`, the run stops after that many subsequences (the
/// checkpoint is complete and a rerun continues), as a killed run would.
#[allow(clippy::too_many_arguments)]
pub fn train_unsupervised(
    entry: &DatasetEntry,
    config: &TrainConfig,
    init: Option<RegistrationModel>,
    out: &Path,
    device: Device,
    field_device: Device,
    provenance: serde_json::Value,
    progress: &mut dyn FnMut(Progress),
    stop_after: Option<usize>,
) -> Result<Vec<SubsequenceRecord>> {
    let settings = checked_settings(config)?;
    std::fs::create_dir_all(out.join("subsequences"))
        .map_err(|e| TrainError::io("creating", out, e))?;
    let state = checkpoint::open_run(out, config, &provenance)?;
    let sequences = entry.unposed_sequences(settings.split.as_deref())?;
    let (subsequences, unused) = plan(&sequences, settings);
    ensure!(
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
    let fresh = |device: Device| -> (RegistrationModel, Optimizer) {
        let model = init
            .clone()
            .unwrap_or_else(|| RegistrationModel::new(&config.model, device));
        (model, Optimizer::new(config))
    };
    // The state after the last completed subsequence (the saved one, or the start).
    let restore = |device: Device| -> Result<(RegistrationModel, Optimizer)> {
        if checkpoint::last_dir(out).is_some() {
            let model = checkpoint::load_model(out, device)?.0;
            let optimizer = checkpoint::load_optimizer(out, config, &model)?;
            Ok((model, optimizer))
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
        let mut record = SubsequenceRecord::new(global, epoch, sub, sequence, config.stage);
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
            record.skipped = Some(why.to_string());
            if steps != steps_before {
                (model, optimizer) = restore(device)?;
                steps = steps_before;
                checkpoint::truncate_log(&out.join("steps.csv"), steps)?;
            }
            record.steps.clear();
        } else {
            append_steps(out, &record, config)?;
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

/// The unsupervised settings of `config`, checked.
fn checked_settings(config: &TrainConfig) -> Result<&UnsupervisedConfig> {
    let settings = config
        .unsupervised
        .as_ref()
        .ok_or_else(|| TrainError::invalid("the configuration has no unsupervised settings"))?;
    ensure!(
        matches!(config.stage, Stage::F2m | Stage::F2f),
        "stage {:?} is not an unsupervised stage",
        config.stage
    );
    ensure!(
        settings.subsequence_frames > 0 && settings.keyframe_every > 0,
        "subsequence frames and keyframe spacing must be positive"
    );
    ensure!(
        settings.field.batch_size >= 2,
        "a batch holds at least 2 keyframes (one pair)"
    );
    ensure!(
        config.epochs > 0 && settings.steps_per_batch > 0,
        "epochs and steps per batch must be positive"
    );
    config
        .model
        .validate()
        .map_err(|e| TrainError::invalid(format!("model config: {e}")))?;
    Ok(settings)
}

/// Appends the steps of `record` to the checkpoint's `steps.csv`.
fn append_steps(out: &Path, record: &SubsequenceRecord, config: &TrainConfig) -> Result<()> {
    let (epoch, global) = (record.epoch, record.index);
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
    Ok(())
}
