//! `f2m train --stage warmup`: its flags, and the model choice shared with the
//! unsupervised stages.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;
use indicatif::ProgressBar;
use rgbd::Registry;
use rgbd::cli::{at_least, positive_finite};

use crate::unsupervised::{UnsupervisedArgs, run_unsupervised};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum StageArg {
    /// Supervised warm-up on synthetic pairs with ground-truth poses.
    Warmup,
    /// Unsupervised frame-to-model fine-tuning on unposed sequences (the paper).
    F2m,
    /// Unsupervised frame-to-frame fine-tuning: F's own chained registrations, no field.
    F2f,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum LossArg {
    /// Circle loss only.
    Circle,
    /// Correspondence loss only.
    Corr,
    /// Both (the paper).
    Both,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum ModelArg {
    /// The paper's widths (64 image / 128 point channels, 2.5 cm voxels).
    Paper,
    /// Quarter widths on 5 cm voxels: for CPU training.
    Compact,
}

#[derive(Args, Debug)]
pub(crate) struct TrainArgs {
    /// Training stage: `warmup` (pairs with ground truth), `f2m` or `f2f` (unposed
    /// sequences; ground-truth poses are never read, only reported against).
    #[arg(long, value_enum, default_value = "warmup")]
    pub(crate) stage: StageArg,
    /// Registry dataset: Sim-RGBD pairs with train and validation splits (warm-up), or
    /// any dataset with sequences (f2m, f2f).
    #[arg(long)]
    pub(crate) dataset: String,
    /// Device of the registration model and (--stage f2m) the neural field: auto (CUDA
    /// when present, else the CPU), cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto", value_name = "DEVICE")]
    pub(crate) device: field::device::DeviceChoice,
    /// Checkpoint directory (created; an existing one with the same settings resumes).
    #[arg(long, value_name = "CKPT_DIR")]
    pub(crate) out: PathBuf,
    /// Model size (default: the init checkpoint's, else paper).
    #[arg(long, value_enum)]
    pub(crate) model: Option<ModelArg>,
    /// Epochs (default: 20 for the warm-up, as on Sim-RGBD; 1 for f2m / f2f, as on ScanNet).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) epochs: Option<usize>,
    /// Pairs per step (warm-up).
    #[arg(long, default_value_t = 4, value_parser = at_least::<1>)]
    pub(crate) batch_size: usize,
    /// Initial learning rate.
    #[arg(long, default_value_t = 1e-4, value_parser = positive_finite)]
    pub(crate) lr: f64,
    /// Learning-rate factor per epoch.
    #[arg(long, default_value_t = 0.1, value_parser = positive_finite)]
    pub(crate) lr_decay: f64,
    /// Training split (warm-up).
    #[arg(long, default_value = "train")]
    pub(crate) train_split: String,
    /// Validation split (warm-up).
    #[arg(long, default_value = "val")]
    pub(crate) val_split: String,
    /// Use only the first N training pairs (warm-up).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) train_pairs: Option<usize>,
    /// Validate on the first N validation pairs (warm-up).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) val_pairs: Option<usize>,
    /// Seed of the weights, the pair order and every sample.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    pub(crate) unsupervised: UnsupervisedArgs,
}

pub(crate) fn model_config(arg: ModelArg, seed: u64) -> registration::model::ModelConfig {
    use registration::model::ModelConfig;
    let mut c = match arg {
        ModelArg::Paper => ModelConfig::paper(),
        ModelArg::Compact => ModelConfig::compact(),
    };
    c.seed = seed;
    c
}

pub(crate) fn run_train(datasets: Option<&Path>, args: &TrainArgs) -> Result<()> {
    use registration::train::{Event, TrainConfig, train};
    if args.stage != StageArg::Warmup {
        return run_unsupervised(datasets, args);
    }
    if args.unsupervised.init_checkpoint.is_some() {
        bail!(
            "--init-checkpoint starts the f2m / f2f stages; the warm-up starts from the seeded model"
        );
    }
    let registry = Registry::open(datasets)?;
    let entry = registry.get(&args.dataset)?;
    let mut config = TrainConfig::warmup(&args.dataset);
    config.model = model_config(args.model.unwrap_or(ModelArg::Paper), args.seed);
    config.seed = args.seed;
    config.epochs = args.epochs.unwrap_or(20);
    config.batch_size = args.batch_size;
    config.lr = args.lr;
    config.lr_decay_per_epoch = args.lr_decay;
    config.train_split = args.train_split.clone();
    config.val_split = args.val_split.clone();
    config.train_pairs = args.train_pairs;
    config.val_pairs = args.val_pairs;
    let provenance = serde_json::json!({
        "dataset": args.dataset,
        "dataset_root": entry.root,
        "registry": registry.path,
        "git_revision": rgbd::provenance::git_revision(),
        "toolkit": env!("CARGO_PKG_VERSION"),
        "command": std::env::args().collect::<Vec<_>>(),
    });
    let device = args.device.resolve()?;
    log::info!("device: {device:?}");
    let bar = ProgressBar::hidden();
    let started = Instant::now();
    let records = train(entry, &config, &args.out, device, provenance, &|event| {
        match event {
            Event::Loaded {
                train,
                val,
                steps_per_epoch,
                resumed_epochs,
            } => {
                log::info!(
                    "{train} training and {val} validation pairs; {steps_per_epoch} steps per epoch; {} of {} epochs done",
                    resumed_epochs,
                    config.epochs
                );
                bar.set_length(((config.epochs - resumed_epochs) * steps_per_epoch) as u64);
                bar.set_style(rgbd::progress::style(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} steps {msg} (eta {eta})",
                ));
                rgbd::progress::show(&bar, "f2m train", "steps");
            }
            Event::Step {
                epoch, step, loss, ..
            } => {
                bar.inc(1);
                bar.set_message(format!(
                    "epoch {} step {step}: loss {:.4} (circle {:.4}, corr {:.4})",
                    epoch + 1,
                    loss.total,
                    loss.circle,
                    loss.corr
                ));
            }
            Event::Epoch(r) => bar.suspend(|| {
                log::info!(
                    "epoch {}: lr {:e}, train loss {:.4}, val loss {:.4}, val rotation acc@5 {:.1} % ({} pairs, {} failures), {:.0} s",
                    r.epoch,
                    r.lr,
                    r.train_loss,
                    r.val_loss,
                    r.val_rotation_acc5,
                    r.val_pairs,
                    r.val_failures,
                    r.seconds
                )
            }),
        }
    })?;
    bar.finish_and_clear();
    log::info!(
        "{} epochs in {:.0} s; checkpoint {} (epochs.csv, steps.csv, last/)",
        records.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
