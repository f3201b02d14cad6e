//! `f2m train --stage f2m|f2f`: the unsupervised stages' flags, the run, and the
//! checkpoint's report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::ProgressBar;
use rgbd::Registry;
use rgbd::cli::at_least;
use sha2::Digest as _;
use tch::Device;

use registration::model::RegistrationModel;
use registration::train::unsupervised::{
    LossChoice, Progress as TrainProgress, train_unsupervised,
};
use registration::train::{Stage, TrainConfig, checkpoint, pose_quality};

use crate::optimize::{RecoveryArg, recovery_of};
use crate::train::{LossArg, ModelArg, StageArg, TrainArgs, model_config};

/// The unsupervised stages' flags (`--stage f2m|f2f`).
#[derive(Args, Debug)]
pub(crate) struct UnsupervisedArgs {
    /// Warm-up checkpoint F starts from (the paper's "with warm-up"; without it F starts
    /// from its seeded initialisation).
    #[arg(long, value_name = "CKPT_DIR")]
    pub(crate) init_checkpoint: Option<PathBuf>,
    /// Train on the sequences of this split (default: every sequence of the dataset).
    #[arg(long)]
    pub(crate) split: Option<String>,
    /// Frames per subsequence (METHOD.md §4: 200).
    #[arg(long, default_value_t = 200, value_parser = at_least::<2>)]
    pub(crate) subsequence_frames: usize,
    /// A keyframe every this many frames (20).
    #[arg(long, default_value_t = 20, value_parser = at_least::<1>)]
    pub(crate) keyframe_every: usize,
    /// Use only the first N subsequences.
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) subsequences: Option<usize>,
    /// Keyframes per batch B (a full batch trains F on its consecutive pairs).
    #[arg(long, default_value_t = 5, value_parser = at_least::<2>)]
    pub(crate) batch_keyframes: usize,
    /// Ablation: no tracking before mapping ("without pose optimisation").
    #[arg(long)]
    pub(crate) no_pose_optimisation: bool,
    /// Tracking iterations per keyframe (100; the paper's ablation: 20; 0 evaluates
    /// the untracked pose and takes no step).
    #[arg(long, default_value_t = 100)]
    pub(crate) tracking_iters: usize,
    /// A keyframe whose tracking does not converge (the depth-agreement gate) is
    /// tracked again from this registration of it onto the previous keyframe: `fpfh`
    /// (FPFH + RANSAC + ICP, independent of F), or `none` (keep F's pose, do not map
    /// it, train on no pair of it). Frame-to-model with tracking only.
    #[arg(long, value_enum, default_value = "fpfh")]
    pub(crate) recovery: RecoveryArg,
    /// Mapping iterations per keyframe (default 30).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) mapping_iters: Option<usize>,
    /// Mapping iterations on the anchor (default 200).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) first_mapping_iters: Option<usize>,
    /// Rays per keyframe per field iteration (default 1024).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) rays: Option<usize>,
    /// log2 of the field's hash-table size per level (default 16).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=30))]
    pub(crate) log2_table: Option<u32>,
    /// Which losses train F.
    #[arg(long, value_enum, default_value = "both")]
    pub(crate) loss: LossArg,
    /// Adam steps of F per completed batch.
    #[arg(long, default_value_t = 1, value_parser = at_least::<1>)]
    pub(crate) steps_per_batch: usize,
    /// Stop after this many subsequences in this run (the checkpoint is complete; rerun
    /// to continue): for time-limited jobs. Not part of the configuration.
    #[arg(long, value_name = "N", value_parser = at_least::<1>)]
    pub(crate) stop_after: Option<usize>,
}

/// `f2m train --stage f2m|f2f`: the unsupervised stages, then (for reporting only) the
/// quality of the poses they trained on against whatever ground truth the dataset has.
pub(crate) fn run_unsupervised(datasets: Option<&Path>, args: &TrainArgs) -> Result<()> {
    let u = &args.unsupervised;
    let registry = Registry::open(datasets)?;
    let entry = registry.get(&args.dataset)?;
    let stage = match args.stage {
        StageArg::F2m => Stage::F2m,
        _ => Stage::F2f,
    };
    let device = args.device.resolve()?;
    let (config, init) = unsupervised_config(args, entry, stage, device)?;
    let provenance = unsupervised_provenance(args, &registry, entry, stage, &config)?;
    log::info!(
        "device: {device:?}; {} from {}",
        if stage == Stage::F2m {
            "frame-to-model"
        } else {
            "frame-to-frame"
        },
        u.init_checkpoint
            .as_ref()
            .map_or("the seeded model (no warm-up)".to_string(), |p| p
                .display()
                .to_string())
    );
    let bar = ProgressBar::hidden();
    let started = Instant::now();
    let result = train_unsupervised(
        entry,
        &config,
        init,
        &args.out,
        device,
        device,
        serde_json::from_str(&serde_json::to_string(&provenance)?)?,
        &mut |event| show_event(&bar, config.epochs, event),
        u.stop_after,
    );
    bar.finish_and_clear();
    let records = result?;
    log::info!(
        "{} subsequences in {:.0} s; checkpoint {}",
        records.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    write_pose_quality(args, entry, &config, &provenance)
}

/// The stage's configuration from the flags, and the warm-up model it starts from
/// (`--init-checkpoint`, whose model settings it takes).
fn unsupervised_config(
    args: &TrainArgs,
    entry: &rgbd::registry::DatasetEntry,
    stage: Stage,
    device: Device,
) -> Result<(TrainConfig, Option<RegistrationModel>)> {
    let u = &args.unsupervised;
    let mut config = TrainConfig::unsupervised(stage, &args.dataset);
    let init = match &u.init_checkpoint {
        Some(dir) => {
            let (model, init_config) = checkpoint::load_model(dir, device)
                .with_context(|| format!("loading --init-checkpoint {}", dir.display()))?;
            if let Some(arg) = args.model {
                let asked = model_config(arg, args.seed);
                if asked != init_config.model {
                    bail!(
                        "--model {arg:?} differs from the model of --init-checkpoint {} ({:?}); leave --model out to use the checkpoint's",
                        dir.display(),
                        init_config.model
                    );
                }
            }
            config.model = init_config.model;
            config.test_k_v2g = init_config.test_k_v2g;
            config.matching = init_config.matching;
            config.test_matching = init_config.test_matching;
            config.objective = init_config.objective;
            Some(model)
        }
        None => {
            config.model = model_config(args.model.unwrap_or(ModelArg::Paper), args.seed);
            None
        }
    };
    config.seed = args.seed;
    config.epochs = args.epochs.unwrap_or(1);
    config.lr = args.lr;
    config.lr_decay_per_epoch = args.lr_decay;
    let settings = config.unsupervised.as_mut().expect("unsupervised config");
    settings.split = u.split.clone();
    settings.subsequence_frames = u.subsequence_frames;
    settings.keyframe_every = u.keyframe_every;
    settings.subsequences = u.subsequences;
    settings.pose_optimisation = !u.no_pose_optimisation;
    settings.recovery = recovery_of(u.recovery);
    settings.loss = match u.loss {
        LossArg::Circle => LossChoice::Circle,
        LossArg::Corr => LossChoice::Corr,
        LossArg::Both => LossChoice::Both,
    };
    settings.steps_per_batch = u.steps_per_batch;
    settings.init_checkpoint = u.init_checkpoint.as_ref().map(|p| p.display().to_string());
    let field = &mut settings.field;
    field.exposure = entry.auto_exposure.unwrap_or(false);
    // The mask follows how the training split stores its colour (one registry entry,
    // one layout); the trainer has no per-run override.
    if let Some(first) = entry.unposed_sequences(u.split.as_deref())?.first() {
        field.color_mask = field::rays::ColorMask::for_registration(&first.color_registration);
    }
    field.batch_size = u.batch_keyframes;
    field.tracking_iters = u.tracking_iters;
    if let Some(v) = u.mapping_iters {
        field.mapping_iters = v;
    }
    if let Some(v) = u.first_mapping_iters {
        field.first_mapping_iters = v;
    }
    if let Some(v) = u.rays {
        field.rays_per_keyframe = v;
    }
    if let Some(v) = u.log2_table {
        field.field.log2_table = v;
    }
    Ok((config, init))
}

/// The checkpoint's lineage: the stage, dataset, configuration hash, the warm-up
/// checkpoint it started from, revision, command and machine.
fn unsupervised_provenance(
    args: &TrainArgs,
    registry: &Registry,
    entry: &rgbd::registry::DatasetEntry,
    stage: Stage,
    config: &TrainConfig,
) -> Result<serde_json::Value> {
    let u = &args.unsupervised;
    let config_json = serde_json::to_string_pretty(config)?;
    let read_json = |path: PathBuf| -> Option<serde_json::Value> {
        serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
    };
    Ok(serde_json::json!({
        "stage": stage,
        "dataset": args.dataset,
        "dataset_root": entry.root,
        "registry": registry.path,
        "config_sha256": format!("{:x}", sha2::Sha256::digest(config_json.as_bytes())),
        "init_checkpoint": u.init_checkpoint.as_ref().map(|dir| serde_json::json!({
            "path": dir,
            "config": read_json(dir.join("config.json")),
            "provenance": read_json(dir.join("provenance.json")),
            "state": read_json(dir.join("last/state.json")),
        })),
        "git_revision": rgbd::provenance::git_revision(),
        "toolkit": env!("CARGO_PKG_VERSION"),
        "command": std::env::args().collect::<Vec<_>>(),
        "machine": rgbd::provenance::machine(),
        "started_utc": rgbd::provenance::utc_now(),
    }))
}

/// One trainer event on the bar and in the log.
fn show_event(bar: &ProgressBar, epochs: usize, event: TrainProgress) {
    match event {
        TrainProgress::Planned {
            subsequences,
            unused,
            done,
            keyframes,
        } => {
            for why in unused {
                log::warn!("{why}");
            }
            log::info!(
                "{} subsequences ({keyframes} keyframes) per epoch, {} epochs; {done} done before",
                subsequences.len(),
                epochs
            );
            let per = (keyframes / subsequences.len().max(1)) as u64;
            bar.set_length(per * (subsequences.len() * epochs).saturating_sub(done) as u64);
            bar.set_style(rgbd::progress::style(
                "{elapsed_precise} [{bar:30}] {pos}/{len} keyframes {msg} (eta {eta})",
            ));
            rgbd::progress::show(bar, "f2m train", "keyframes");
        }
        TrainProgress::Keyframe {
            subsequence,
            index,
            skipped,
        } => {
            bar.inc(1);
            if let Some(why) = skipped {
                bar.suspend(|| {
                    log::warn!(
                        "subsequence {} keyframe {index}: not mapped: {why}",
                        subsequence.index
                    )
                });
            }
            bar.set_message(format!(
                "subsequence {} ({} frames {}..{}) keyframe {index}",
                subsequence.index, subsequence.sequence, subsequence.start, subsequence.end
            ));
        }
        TrainProgress::Step(s) => bar.suspend(|| {
            log::info!(
                "step {}: keyframes {:?}, loss {:.4} (circle {:.4}, corr {:.4})",
                s.step,
                s.keyframes,
                s.loss,
                s.circle,
                s.corr
            )
        }),
        TrainProgress::Done(r) => {
            bar.suspend(|| match &r.skipped {
                Some(why) => {
                    log::warn!("subsequence {} ({}) skipped: {why}", r.index, r.sequence)
                }
                None => log::info!(
                    "subsequence {} ({}): {} steps, {:.0} s",
                    r.index,
                    r.sequence,
                    r.steps.len(),
                    r.seconds
                ),
            });
        }
    }
}

/// Reporting only: the recorded poses against the dataset's ground truth, as
/// `pose_quality.csv` and `report.md`.
fn write_pose_quality(
    args: &TrainArgs,
    entry: &rgbd::registry::DatasetEntry,
    config: &TrainConfig,
    provenance: &serde_json::Value,
) -> Result<()> {
    // Reporting only: the recorded poses against the dataset's ground truth.
    let all = registration::train::unsupervised::read_records(&args.out)?;
    let truth = entry.sequences(
        config
            .unsupervised
            .as_ref()
            .and_then(|s| s.split.as_deref()),
    )?;
    let gt = |name: &str, frame: usize| {
        truth
            .iter()
            .find(|s| s.name == name)
            .and_then(|s| s.records.get(frame))
            .and_then(|r| r.world_from_camera)
    };
    let rows = pose_quality::pose_quality(&all, &gt);
    pose_quality::write_csv(&args.out.join("pose_quality.csv"), &rows)?;
    let report = unsupervised_report(&args.out, &all, &rows, provenance)?;
    rgbd::io::atomic_write_bytes(&args.out.join("report.md"), report.as_bytes())?;
    log::info!(
        "wrote {} and {}",
        args.out.join("pose_quality.csv").display(),
        args.out.join("report.md").display()
    );
    Ok(())
}

/// The checkpoint's `report.md`: what trained, what was skipped and why, the pose
/// quality, time and memory per subsequence.
pub(crate) fn unsupervised_report(
    out: &Path,
    records: &[registration::train::unsupervised::SubsequenceRecord],
    rows: &[pose_quality::PoseQualityRow],
    provenance: &serde_json::Value,
) -> Result<String> {
    let mut r = String::new();
    writeln!(
        r,
        "# {}: {}\n",
        provenance["stage"].as_str().unwrap_or("?"),
        out.display()
    )?;
    writeln!(
        r,
        "Command: `{}`\n\nRevision {}, {}, {} UTC.\n",
        rgbd::provenance::shell_words(&std::env::args().collect::<Vec<_>>()),
        rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into()),
        rgbd::provenance::machine(),
        rgbd::provenance::utc_now()
    )?;
    let kept = records.iter().filter(|r| r.skipped.is_none()).count();
    let idle = records
        .iter()
        .filter(|r| r.skipped.is_none() && r.steps.is_empty())
        .count();
    writeln!(
        r,
        "{} subsequences, {} trained, {} skipped{}.\n",
        records.len(),
        kept - idle,
        records.len() - kept,
        if idle > 0 {
            format!(", {idle} without a step (every keyframe skipped: no pair to train on)")
        } else {
            String::new()
        }
    )?;
    if rows.is_empty() {
        writeln!(
            r,
            "No ground truth for the trained keyframes: no pose quality.\n"
        )?;
    } else {
        writeln!(
            r,
            "Pose quality of the keyframe pairs F trained on, against the dataset's ground truth (never read by training):\n\n{}",
            pose_quality::markdown(rows)
        )?;
    }
    writeln!(
        r,
        "Keyframes: those the field tracked from F's pose (or the constant-velocity one), \
         those tracked from the recovery registration after that failed the depth-agreement \
         gate, and those skipped (not mapped, in no training pair).\n"
    )?;
    writeln!(
        r,
        "| subsequence | sequence | frames | steps | outcome | keyframes tracked / recovered / skipped | wall (s) | resident / peak (MiB) |\n|---|---|---|---|---|---|---|---|"
    )?;
    for s in records {
        let frames = match (s.keyframes.first(), s.keyframes.last()) {
            (Some(a), Some(b)) => format!("{a}..={b}"),
            _ => String::new(),
        };
        // The field records every keyframe after the anchor (f2f has none); they are
        // read from the record's JSON, since the record type does not read them back.
        let path = out.join(format!("subsequences/{:04}.json", s.index));
        let field = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v["field"].as_array().cloned())
            .unwrap_or_default();
        let keyframes = if !field.is_empty() {
            let skipped = field.iter().filter(|k| k["skipped"].is_string()).count();
            let recovered = field
                .iter()
                .filter(|k| {
                    k["skipped"].is_null()
                        && k["tracking_start"]
                            .as_str()
                            .is_some_and(|t| t.ends_with("recovery"))
                })
                .count();
            format!(
                "{} / {recovered} / {skipped}",
                field.len() - skipped - recovered
            )
        } else {
            "-".into()
        };
        writeln!(
            r,
            "| {} | {} | {frames} | {} | {} | {keyframes} | {:.0} | {} |",
            s.index,
            s.sequence,
            s.steps.len(),
            match (s.skipped.as_deref(), s.steps.is_empty()) {
                (Some(w), _) => format!("skipped: {w}"),
                (None, true) => "no step: no keyframe pair to train on".into(),
                (None, false) => "trained".into(),
            },
            s.seconds,
            s.resident_mib
                .map_or("-".into(), |(now, peak)| format!("{now:.0} / {peak:.0}"))
        )?;
    }
    Ok(r)
}
