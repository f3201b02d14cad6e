//! The trainers of the registration model: the synthetic warm-up (METHOD.md §5-6, here:
//! Sim-RGBD pairs with ground-truth correspondences, circle loss + correspondence loss,
//! Adam with exponential decay per epoch, validation on held-out scenes each epoch) and
//! the unsupervised frame-to-model and frame-to-frame stages on unposed sequences
//! ([`unsupervised`]), with CSV logs, resumable checkpoint directories ([`checkpoint`])
//! and, for reporting only, the quality of the poses they trained on
//! ([`pose_quality`]).
//!
//! Determinism: the pair order of an epoch, every sampled correspondence and every
//! match pool come from `(seed, epoch, step, pair)`; the same configuration and data
//! give the same weights (threads change only the order of floating-point sums inside
//! the backend's kernels).

pub mod checkpoint;
pub mod data;
pub mod error;
pub mod objective;
pub mod optimizer;
pub mod pose_quality;
pub mod unsupervised;

pub use error::TrainError;

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rgbd::DatasetEntry;
use rgbd::geometry::pose_error::rotation_error_deg;
use tch::Device;

use crate::learned::features_and_pose;
use crate::matching::MatchConfig;
use crate::model::input::ModelInput;
use crate::model::{ModelConfig, RegistrationModel};
use crate::train::error::{Result, ensure};
use checkpoint::TrainState;
use data::TrainPair;
use objective::{LossValues, ObjectiveConfig, PairTargets, objective};
use optimizer::Optimizer;

/// Which stage of training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Supervised warm-up on synthetic pairs with ground-truth poses.
    Warmup,
    /// Unsupervised: F trained on poses refined against a neural field (the paper).
    F2m,
    /// Unsupervised: F trained on its own chained registrations (the ablation).
    F2f,
}

/// The resolved training configuration (written to `config.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Stage.
    pub stage: Stage,
    /// Dataset name in the registry.
    pub dataset: String,
    /// Training split.
    pub train_split: String,
    /// Validation split.
    pub val_split: String,
    /// Use only the first N training pairs.
    pub train_pairs: Option<usize>,
    /// Validate on the first N validation pairs.
    pub val_pairs: Option<usize>,
    /// The model.
    pub model: ModelConfig,
    /// The losses.
    pub objective: ObjectiveConfig,
    /// Epochs (paper: 20 on Sim-RGBD).
    pub epochs: usize,
    /// Pairs per step (4).
    pub batch_size: usize,
    /// Initial learning rate (1e-4).
    pub lr: f64,
    /// Learning-rate factor per epoch (0.1).
    pub lr_decay_per_epoch: f64,
    /// Adam weight decay (1e-6).
    pub weight_decay: f64,
    /// Adam epsilon.
    pub adam_epsilon: f32,
    /// Pixels pooled per point at test time (PointMBF: 32).
    pub test_k_v2g: usize,
    /// Matching and pose at validation (randomised weighted SVD only, fast).
    pub matching: MatchConfig,
    /// Matching and pose at test time (`f2m register`, `bench`): the same matches and
    /// SVD, then correspondence RANSAC (METHOD.md §2: "RANSAC gives the final pose at
    /// test time"; inliers within 3.75 cm, the classic baselines' threshold).
    #[serde(default = "test_matching")]
    pub test_matching: MatchConfig,
    /// Seed of the pair order and of every sample.
    pub seed: u64,
    /// The unsupervised stages' settings (`Stage::F2m`, `Stage::F2f`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unsupervised: Option<unsupervised::UnsupervisedConfig>,
}

impl TrainConfig {
    /// The paper's warm-up on `dataset` (METHOD.md §5: Adam 1e-4 x 0.1 per epoch, weight
    /// decay 1e-6, batch 4, 20 epochs) with the paper's model.
    pub fn warmup(dataset: &str) -> Self {
        TrainConfig {
            stage: Stage::Warmup,
            dataset: dataset.into(),
            train_split: "train".into(),
            val_split: "val".into(),
            train_pairs: None,
            val_pairs: None,
            model: ModelConfig::paper(),
            objective: ObjectiveConfig::default(),
            epochs: 20,
            batch_size: 4,
            lr: 1e-4,
            lr_decay_per_epoch: 0.1,
            weight_decay: 1e-6,
            adam_epsilon: 1e-8,
            test_k_v2g: 32,
            matching: MatchConfig::paper(),
            test_matching: test_matching(),
            seed: 0,
            unsupervised: None,
        }
    }

    /// The learning rate of `epoch` (0-based).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr * self.lr_decay_per_epoch.powi(epoch as i32)
    }

    /// Everything but the epoch count, which a resumed run may extend.
    fn same_run(&self, other: &TrainConfig) -> bool {
        TrainConfig {
            epochs: 0,
            ..self.clone()
        } == TrainConfig {
            epochs: 0,
            ..other.clone()
        }
    }
}

fn test_matching() -> MatchConfig {
    MatchConfig {
        ransac_inlier_m: Some(0.0375),
        ..MatchConfig::paper()
    }
}

/// What the trainer reports while it runs.
#[derive(Clone, Debug)]
pub enum Event {
    /// Pairs are loaded; `steps_per_epoch` steps follow per epoch.
    Loaded {
        /// Training pairs.
        train: usize,
        /// Validation pairs.
        val: usize,
        /// Steps per epoch.
        steps_per_epoch: usize,
        /// Epochs already done (resumed).
        resumed_epochs: usize,
    },
    /// One optimiser step.
    Step {
        /// Epoch (0-based).
        epoch: usize,
        /// Global step (1-based).
        step: usize,
        /// The loss values.
        loss: LossValues,
        /// Seconds of the step.
        seconds: f64,
    },
    /// One epoch's validation.
    Epoch(EpochRecord),
}

/// One row of `epochs.csv`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EpochRecord {
    /// Epoch (1-based: epochs completed).
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean validation loss.
    pub val_loss: f64,
    /// Validation rotation accuracy at 5 deg, percent.
    pub val_rotation_acc5: f64,
    /// Validation pairs that failed (no pose).
    pub val_failures: usize,
    /// Validation pairs.
    pub val_pairs: usize,
    /// Seconds of the epoch (training and validation).
    pub seconds: f64,
}

/// Trains (or resumes) into `out`: pairs from `entry`, model on `device`, `progress`
/// told of every step and epoch.
pub fn train(
    entry: &DatasetEntry,
    config: &TrainConfig,
    out: &Path,
    device: Device,
    provenance: serde_json::Value,
    progress: &dyn Fn(&Event),
) -> Result<Vec<EpochRecord>> {
    ensure!(
        config.stage == Stage::Warmup,
        "train() runs the warm-up; the unsupervised stages are unsupervised::train_unsupervised"
    );
    config
        .model
        .validate()
        .map_err(|e| TrainError::invalid(format!("model config: {e}")))?;
    ensure!(
        config.batch_size > 0 && config.epochs > 0,
        "batch size and epochs must be positive"
    );
    std::fs::create_dir_all(out).map_err(|e| TrainError::io("creating", out, e))?;
    let state = checkpoint::open_run(out, config, &provenance)?;
    let done = state.map_or(0, |s| s.epochs_completed);
    let mut steps = state.map_or(0, |s| s.steps);
    checkpoint::truncate_log(&out.join("steps.csv"), steps)?;
    checkpoint::truncate_log(&out.join("epochs.csv"), done)?;
    let train_pairs = data::load_pairs(entry, &config.train_split, config.train_pairs, &|| {})?;
    let val_pairs = data::load_pairs(entry, &config.val_split, config.val_pairs, &|| {})?;
    let steps_per_epoch = train_pairs.len().div_ceil(config.batch_size);
    progress(&Event::Loaded {
        train: train_pairs.len(),
        val: val_pairs.len(),
        steps_per_epoch,
        resumed_epochs: done,
    });
    let (mut model, mut optimizer) = if state.is_some() {
        let model = checkpoint::load_model(out, device)?.0;
        let optimizer = checkpoint::load_optimizer(out, config, &model)?;
        (model, optimizer)
    } else {
        (
            RegistrationModel::new(&config.model, device),
            Optimizer::new(config),
        )
    };
    let mut records = Vec::new();
    for epoch in done..config.epochs {
        let started = Instant::now();
        let lr = config.lr_at(epoch);
        let mut order: Vec<usize> = (0..train_pairs.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            config.seed ^ (epoch as u64) << 32,
        ));
        let mut loss_sum = 0.0;
        for chunk in order.chunks(config.batch_size) {
            let t0 = Instant::now();
            let batch: Vec<&TrainPair> = chunk.iter().map(|&i| &train_pairs[i]).collect();
            let (input, targets) = batch_targets(&batch, config, (steps as u64) << 8)?;
            let features = model.forward(&input);
            let (surrogate, loss) = objective(&features, input.side, &targets, &config.objective);
            optimizer.step(lr, &mut model, &surrogate);
            steps += 1;
            loss_sum += loss.total;
            let seconds = t0.elapsed().as_secs_f64();
            append_csv(
                &out.join("steps.csv"),
                "step,epoch,lr,loss,circle,corr,seconds",
                &format!(
                    "{steps},{},{lr:e},{:.6},{:.6},{:.6},{seconds:.3}",
                    epoch + 1,
                    loss.total,
                    loss.circle,
                    loss.corr
                ),
            )?;
            progress(&Event::Step {
                epoch,
                step: steps,
                loss,
                seconds,
            });
        }
        let (val_loss, acc, failures) = validate(&model, &val_pairs, config)?;
        let record = EpochRecord {
            epoch: epoch + 1,
            lr,
            train_loss: loss_sum / steps_per_epoch.max(1) as f64,
            val_loss,
            val_rotation_acc5: acc,
            val_failures: failures,
            val_pairs: val_pairs.len(),
            seconds: started.elapsed().as_secs_f64(),
        };
        append_epoch(out, &record)?;
        checkpoint::save(
            out,
            &model,
            &optimizer,
            &TrainState {
                epochs_completed: epoch + 1,
                steps,
                finished: epoch + 1 == config.epochs,
                subsequences_completed: 0,
            },
        )?;
        progress(&Event::Epoch(record.clone()));
        records.push(record);
    }
    Ok(records)
}

/// Appends `record` to the checkpoint's `epochs.csv`.
fn append_epoch(out: &Path, record: &EpochRecord) -> Result<()> {
    append_csv(
        &out.join("epochs.csv"),
        "epoch,lr,train_loss,val_loss,val_rotation_acc5,val_failures,val_pairs,seconds",
        &format!(
            "{},{:e},{:.6},{:.6},{:.2},{},{},{:.1}",
            record.epoch,
            record.lr,
            record.train_loss,
            record.val_loss,
            record.val_rotation_acc5,
            record.val_failures,
            record.val_pairs,
            record.seconds
        ),
    )
}

/// The model input and the per-pair targets of a batch (views: source, reference, ...).
pub fn batch_targets(
    batch: &[&TrainPair],
    config: &TrainConfig,
    seed: u64,
) -> Result<(ModelInput, Vec<PairTargets>)> {
    let frames: Vec<&rgbd::RgbdFrame> = batch
        .iter()
        .flat_map(|p| [&p.pair.src_frame, &p.pair.ref_frame])
        .collect();
    let input = ModelInput::new(&frames, &config.model)
        .map_err(|e| TrainError::invalid(format!("batch with {}: {e}", batch[0].id)))?;
    let targets = batch
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let gt = p
                .pair
                .gt_ref_from_src
                .ok_or_else(|| TrainError::invalid(format!("pair {} has no ground truth", p.id)))?;
            Ok(PairTargets::new(
                &input,
                2 * k,
                2 * k + 1,
                &gt,
                &config.objective,
                config.seed ^ seed ^ k as u64,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((input, targets))
}

/// Validation loss, rotation accuracy at 5 deg (percent) and failures over `pairs`,
/// with the model in inference mode (test-time K_v2g).
pub fn validate(
    model: &RegistrationModel,
    pairs: &[TrainPair],
    config: &TrainConfig,
) -> Result<(f64, f64, usize)> {
    let mut test_model = config.model;
    test_model.k_v2g = config.test_k_v2g;
    let test_config = TrainConfig {
        model: test_model,
        ..config.clone()
    };
    let (mut loss, mut hits, mut failures) = (0.0, 0usize, 0usize);
    for (i, p) in pairs.iter().enumerate() {
        let (input, targets) = batch_targets(&[p], &test_config, 0xfa11 ^ i as u64)?;
        let features = model.describe(&input);
        loss += objective(&features, input.side, &targets, &config.objective)
            .1
            .total;
        match features_and_pose(&input, &features, &config.matching) {
            Some((est, _)) => {
                let gt = p.pair.gt_ref_from_src.expect("checked by batch_targets");
                if rotation_error_deg(&est.ref_from_src, &gt) < 5.0 {
                    hits += 1;
                }
            }
            None => failures += 1,
        }
    }
    let n = pairs.len().max(1) as f64;
    Ok((loss / n, 100.0 * hits as f64 / n, failures))
}

fn append_csv(path: &Path, header: &str, row: &str) -> Result<()> {
    let fresh = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| TrainError::io("opening", path, e))?;
    if fresh {
        writeln!(f, "{header}").map_err(|e| TrainError::io("writing", path, e))?;
    }
    writeln!(f, "{row}").map_err(|e| TrainError::io("writing", path, e))?;
    Ok(())
}
