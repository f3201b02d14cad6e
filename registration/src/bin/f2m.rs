//! The `f2m` command line.
//!
//! `f2m train --stage warmup --dataset NAME --out CKPT_DIR` trains the registration
//! model on a Sim-RGBD dataset with ground-truth correspondences (resumable: rerun the
//! same command); `f2m register --checkpoint CKPT_DIR --dataset NAME --ref ID --src ID`
//! registers two frames with a checkpoint and prints `ref_from_src`.
//!
//! `f2m train --stage f2m|f2f --dataset NAME [--init-checkpoint CKPT] --out CKPT_DIR`
//! fine-tunes the model on a dataset's unposed sequences, frame-to-model (poses refined
//! against a neural field) or frame-to-frame (its own chained registrations), resumable
//! per subsequence; the checkpoint gets `pose_quality.csv` and `report.md`, the only
//! places the dataset's ground truth is read.
//!
//! `f2m optimize-poses --dataset NAME --init gt-noise --out poses.txt` refines the
//! keyframe poses of one registry sequence by frame-to-model optimisation
//! (`field::optimize_poses`) and writes them as a TUM trajectory (what evo reads), with a
//! JSON record of the run beside it and, when the sequence has ground truth, a Markdown
//! table of relative keyframe pose errors before and after.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::{Args, Parser, Subcommand};
use field::{OptimizeConfig, Progress, optimize_poses_with_recovery};
use indicatif::{ProgressBar, ProgressStyle};
use registration::classic::{FpfhMethod, IcpMethod};
use registration::pose_refinement::{RelativeErrors, chained_registration, perturbed_chain};
use rgbd::RegistrationMethod as _;
use rgbd::cli::{at_least, fraction, non_negative_finite, positive_finite};
use rgbd::{Pose, Registry, RgbdFrame};
use sha2::Digest as _;

/// The F2M registration model and frame-to-model pose optimisation.
#[derive(Parser, Debug)]
#[command(name = "f2m", version, about)]
struct Cli {
    /// Dataset registry (default: $F2M_DATASETS, else the nearest datasets.toml).
    #[arg(long, global = true, value_name = "FILE")]
    datasets: Option<PathBuf>,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train the registration model (resumable: rerun the same command to continue).
    Train(TrainArgs),
    /// Register two frames with a trained checkpoint.
    Register(RegisterArgs),
    /// Refine the keyframe poses of a sequence against a neural implicit field.
    OptimizePoses(OptimizeArgs),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum StageArg {
    /// Supervised warm-up on synthetic pairs with ground-truth poses.
    Warmup,
    /// Unsupervised frame-to-model fine-tuning on unposed sequences (the paper).
    F2m,
    /// Unsupervised frame-to-frame fine-tuning: F's own chained registrations, no field.
    F2f,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum LossArg {
    /// Circle loss only.
    Circle,
    /// Correspondence loss only.
    Corr,
    /// Both (the paper).
    Both,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ModelArg {
    /// The paper's widths (64 image / 128 point channels, 2.5 cm voxels).
    Paper,
    /// Quarter widths on 5 cm voxels: for CPU training.
    Compact,
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Training stage: `warmup` (pairs with ground truth), `f2m` or `f2f` (unposed
    /// sequences; ground-truth poses are never read, only reported against).
    #[arg(long, value_enum, default_value = "warmup")]
    stage: StageArg,
    /// Registry dataset: Sim-RGBD pairs with train and validation splits (warm-up), or
    /// any dataset with sequences (f2m, f2f).
    #[arg(long)]
    dataset: String,
    /// Checkpoint directory (created; an existing one with the same settings resumes).
    #[arg(long, value_name = "CKPT_DIR")]
    out: PathBuf,
    /// Model size (default: the init checkpoint's, else paper).
    #[arg(long, value_enum)]
    model: Option<ModelArg>,
    /// Epochs (default: 20 for the warm-up, as on Sim-RGBD; 1 for f2m / f2f, as on ScanNet).
    #[arg(long, value_parser = at_least::<1>)]
    epochs: Option<usize>,
    /// Pairs per step (warm-up).
    #[arg(long, default_value_t = 4, value_parser = at_least::<1>)]
    batch_size: usize,
    /// Initial learning rate.
    #[arg(long, default_value_t = 1e-4, value_parser = positive_finite)]
    lr: f64,
    /// Learning-rate factor per epoch.
    #[arg(long, default_value_t = 0.1, value_parser = positive_finite)]
    lr_decay: f64,
    /// Training split (warm-up).
    #[arg(long, default_value = "train")]
    train_split: String,
    /// Validation split (warm-up).
    #[arg(long, default_value = "val")]
    val_split: String,
    /// Use only the first N training pairs (warm-up).
    #[arg(long, value_parser = at_least::<1>)]
    train_pairs: Option<usize>,
    /// Validate on the first N validation pairs (warm-up).
    #[arg(long, value_parser = at_least::<1>)]
    val_pairs: Option<usize>,
    /// Seed of the weights, the pair order and every sample.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    unsupervised: UnsupervisedArgs,
}

/// The unsupervised stages' flags (`--stage f2m|f2f`).
#[derive(Args, Debug)]
struct UnsupervisedArgs {
    /// Warm-up checkpoint F starts from (the paper's "with warm-up"; without it F starts
    /// from its seeded initialisation).
    #[arg(long, value_name = "CKPT_DIR")]
    init_checkpoint: Option<PathBuf>,
    /// Train on the sequences of this split (default: every sequence of the dataset).
    #[arg(long)]
    split: Option<String>,
    /// Frames per subsequence (METHOD.md §4: 200).
    #[arg(long, default_value_t = 200, value_parser = at_least::<2>)]
    subsequence_frames: usize,
    /// A keyframe every this many frames (20).
    #[arg(long, default_value_t = 20, value_parser = at_least::<1>)]
    keyframe_every: usize,
    /// Use only the first N subsequences.
    #[arg(long, value_parser = at_least::<1>)]
    subsequences: Option<usize>,
    /// Keyframes per batch B (a full batch trains F on its consecutive pairs).
    #[arg(long, default_value_t = 5, value_parser = at_least::<2>)]
    batch_keyframes: usize,
    /// Ablation: no tracking before mapping ("without pose optimisation").
    #[arg(long)]
    no_pose_optimisation: bool,
    /// Tracking iterations per keyframe (100; the paper's ablation: 20; 0 evaluates
    /// the untracked pose and takes no step).
    #[arg(long, default_value_t = 100)]
    tracking_iters: usize,
    /// A keyframe whose tracking does not converge (the depth-agreement gate) is
    /// tracked again from this registration of it onto the previous keyframe: `fpfh`
    /// (FPFH + RANSAC + ICP, independent of F), or `none` (keep F's pose, do not map
    /// it, train on no pair of it). Frame-to-model with tracking only.
    #[arg(long, value_enum, default_value = "fpfh")]
    recovery: RecoveryArg,
    /// Mapping iterations per keyframe (default 30).
    #[arg(long, value_parser = at_least::<1>)]
    mapping_iters: Option<usize>,
    /// Mapping iterations on the anchor (default 200).
    #[arg(long, value_parser = at_least::<1>)]
    first_mapping_iters: Option<usize>,
    /// Rays per keyframe per field iteration (default 1024).
    #[arg(long, value_parser = at_least::<1>)]
    rays: Option<usize>,
    /// log2 of the field's hash-table size per level (default 16).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=30))]
    log2_table: Option<u32>,
    /// Which losses train F.
    #[arg(long, value_enum, default_value = "both")]
    loss: LossArg,
    /// Adam steps of F per completed batch.
    #[arg(long, default_value_t = 1, value_parser = at_least::<1>)]
    steps_per_batch: usize,
    /// Stop after this many subsequences in this run (the checkpoint is complete; rerun
    /// to continue): for time-limited jobs. Not part of the configuration.
    #[arg(long, value_name = "N", value_parser = at_least::<1>)]
    stop_after: Option<usize>,
}

#[derive(Args, Debug)]
struct RegisterArgs {
    /// Checkpoint directory written by `f2m train`.
    #[arg(long, value_name = "CKPT_DIR")]
    checkpoint: PathBuf,
    /// Registry dataset the frames come from.
    #[arg(long)]
    dataset: String,
    /// Sequence of the dataset (default: its first).
    #[arg(long)]
    sequence: Option<String>,
    /// Reference frame id.
    #[arg(long = "ref", value_name = "FRAME")]
    reference: String,
    /// Source frame id.
    #[arg(long, value_name = "FRAME")]
    src: String,
    /// Write `ref.ply` and `src_in_ref.ply` (the source moved by the estimate) here.
    #[arg(long, value_name = "DIR")]
    ply: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct OptimizeArgs {
    /// Registry dataset.
    #[arg(long)]
    dataset: String,
    /// Sequence of the dataset (default: its first).
    #[arg(long)]
    sequence: Option<String>,
    /// Initial poses: `gt-noise` (ground truth with every relative keyframe pose
    /// perturbed by --noise-deg / --noise-cm, chained), `icp` (consecutive keyframes
    /// registered by point-to-plane ICP and chained: the frame-to-frame baseline),
    /// `identity`, or a TUM trajectory FILE (matched to frames by timestamp).
    #[arg(long, default_value = "gt-noise")]
    init: String,
    /// Rotation noise per relative keyframe pose for `--init gt-noise`, degrees.
    #[arg(long, default_value_t = 3.0, value_parser = non_negative_finite)]
    noise_deg: f64,
    /// Translation noise per relative keyframe pose for `--init gt-noise`, centimetres.
    #[arg(long, default_value_t = 5.0, value_parser = non_negative_finite)]
    noise_cm: f64,
    /// First frame of the subsequence.
    #[arg(long, default_value_t = 0)]
    start: usize,
    /// Frames in the subsequence (METHOD.md §4: 200).
    #[arg(long, default_value_t = 200, value_parser = at_least::<2>)]
    frames: usize,
    /// A keyframe every this many frames (METHOD.md §4: 20).
    #[arg(long, default_value_t = 20, value_parser = at_least::<1>)]
    keyframe_every: usize,
    /// Refined keyframe poses, TUM format; `FILE.json` and `FILE.md` are written beside it.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the noise and of the optimisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Rays per keyframe per iteration.
    #[arg(long, value_parser = at_least::<1>)]
    rays: Option<usize>,
    /// Tracking iterations per keyframe (default 100; 0 evaluates the start pose and
    /// takes no step).
    #[arg(long)]
    tracking_iters: Option<usize>,
    /// Mapping iterations per keyframe (default 30).
    #[arg(long, value_parser = at_least::<1>)]
    mapping_iters: Option<usize>,
    /// Mapping iterations on the anchor keyframe (default 200).
    #[arg(long, value_parser = at_least::<1>)]
    first_mapping_iters: Option<usize>,
    /// Keyframes per mapping batch.
    #[arg(long, value_parser = at_least::<2>)]
    batch_size: Option<usize>,
    /// log2 of the hash-table size per level.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=30))]
    log2_table: Option<u32>,
    /// Farthest ray sample, metres.
    #[arg(long, value_parser = positive_finite)]
    far_m: Option<f64>,
    /// The settings the flags below start from: `default` (the library's), or
    /// `co-slam` (Co-SLAM's rules before the real-data changes: colour everywhere, no
    /// exposure, fresh samples every tracking iteration at a constant learning rate,
    /// poses stepped every mapping iteration).
    #[arg(long, value_enum, default_value = "default")]
    settings: SettingsArg,
    /// Use colour as stored, ignoring the registry's `color_camera` (for ablations).
    #[arg(long)]
    ignore_color_camera: bool,
    /// Drop colour within this many pixels of depth edges and holes (0: keep all).
    /// Default: 4 where the dataset's colour is resampled or reprojected from another
    /// camera (ScanNet, a registry `color_camera`), 0 where it is stored registered;
    /// 0 under `--settings co-slam`.
    #[arg(long, value_name = "PX")]
    color_edge_px: Option<u32>,
    /// Learn a per-keyframe affine brightness with the poses (default: where the
    /// registry entry declares `auto_exposure = true`).
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    exposure: Option<bool>,
    /// Draw tracking's sample depths once per keyframe (else every iteration).
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    tracking_fixed_samples: Option<bool>,
    /// Tracking learning rates start at this factor of the pose learning rates...
    #[arg(long, value_name = "FACTOR", value_parser = positive_finite)]
    tracking_lr_start: Option<f64>,
    /// ...and decay to this factor at the last iteration (both 1: constant).
    #[arg(long, value_name = "FACTOR", value_parser = positive_finite)]
    tracking_lr_end: Option<f64>,
    /// Mapping steps poses once per this many iterations (accumulated gradients).
    #[arg(long, value_name = "N", value_parser = at_least::<1>)]
    mapping_pose_every: Option<usize>,
    /// Keyframes whose tracked depth agrees on fewer rays than this fraction keep their
    /// untracked pose and are not mapped (0: keep every keyframe).
    #[arg(long, value_name = "FRACTION", value_parser = fraction)]
    tracking_min_depth_agreement: Option<f64>,
    /// Weight of the colour loss (5; 0 tracks and maps on depth alone).
    #[arg(long, value_name = "W", value_parser = non_negative_finite)]
    rgb_weight: Option<f64>,
    /// Tracking also starts from the constant-velocity pose and keeps the lower loss.
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    tracking_constant_velocity: Option<bool>,
    /// A keyframe whose tracking does not converge (the depth-agreement gate) is
    /// tracked again from this registration of it onto the previous keyframe: `fpfh`
    /// (FPFH + RANSAC + ICP, which needs no start), or `none` (keep its untracked pose
    /// and do not map it).
    #[arg(long, value_enum, default_value = "fpfh")]
    recovery: RecoveryArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
enum RecoveryArg {
    /// FPFH + RANSAC + ICP between the two keyframes.
    Fpfh,
    /// No second start.
    None,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum SettingsArg {
    /// The library's defaults.
    Default,
    /// Co-SLAM's rules as the toolkit had them before the real-data changes.
    CoSlam,
}

fn main() -> ExitCode {
    registration::process::keep_freed_memory();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Train(args) => run_train(cli.datasets.as_deref(), args),
        Command::Register(args) => run_register(cli.datasets.as_deref(), args),
        Command::OptimizePoses(args) => run_optimize(cli.datasets.as_deref(), args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The run's settings; `auto_exposure` (the registry entry's) turns exposure modelling
/// on under the default settings.
fn config_from(
    args: &OptimizeArgs,
    auto_exposure: bool,
    stored: &rgbd::sequence::ColorRegistration,
) -> OptimizeConfig {
    let start = match args.settings {
        SettingsArg::Default => OptimizeConfig {
            exposure: auto_exposure,
            color_mask: field::rays::ColorMask::for_registration(stored),
            ..OptimizeConfig::default()
        },
        SettingsArg::CoSlam => OptimizeConfig::co_slam_baseline(),
    };
    let mut c = OptimizeConfig {
        seed: args.seed,
        ..start
    };
    if let Some(v) = args.color_edge_px {
        c.color_mask.edge_px = v;
    }
    if let Some(v) = args.exposure {
        c.exposure = v;
    }
    if let Some(v) = args.tracking_fixed_samples {
        c.tracking_fixed_samples = v;
    }
    if let Some(v) = args.tracking_lr_start {
        c.tracking_lr_start_factor = v;
    }
    if let Some(v) = args.tracking_lr_end {
        c.tracking_lr_end_factor = v;
    }
    if let Some(v) = args.mapping_pose_every {
        c.mapping_pose_every = v;
    }
    if let Some(v) = args.tracking_constant_velocity {
        c.tracking_constant_velocity = v;
    }
    if let Some(v) = args.tracking_min_depth_agreement {
        c.tracking_min_depth_agreement = v;
    }
    if let Some(v) = args.rgb_weight {
        c.losses.rgb = v;
    }
    if let Some(v) = args.rays {
        c.rays_per_keyframe = v;
    }
    if let Some(v) = args.tracking_iters {
        c.tracking_iters = v;
    }
    if let Some(v) = args.mapping_iters {
        c.mapping_iters = v;
    }
    if let Some(v) = args.first_mapping_iters {
        c.first_mapping_iters = v;
    }
    if let Some(v) = args.batch_size {
        c.batch_size = v;
    }
    if let Some(v) = args.log2_table {
        c.field.log2_table = v;
    }
    if let Some(v) = args.far_m {
        c.sampling.far_m = v;
    }
    c
}

fn run_optimize(datasets: Option<&Path>, args: &OptimizeArgs) -> Result<()> {
    if args.keyframe_every == 0 {
        bail!("--keyframe-every must be at least 1");
    }
    let (mut sequence, auto_exposure) =
        open_sequence_of_entry(datasets, &args.dataset, args.sequence.as_deref())?;
    // The colour mask follows how the dataset stored its colour, not the ablation below.
    let stored = sequence.color_registration;
    if args.ignore_color_camera {
        sequence.color_registration = rgbd::sequence::ColorRegistration::SameSize;
    }
    let color_registration = format!("{:?}", sequence.color_registration);
    let end = (args.start + args.frames).min(sequence.len());
    if args.start >= end {
        bail!(
            "sequence {} has {} frames; --start {} leaves none",
            sequence.name,
            sequence.len(),
            args.start
        );
    }
    let indices: Vec<usize> = (args.start..end).step_by(args.keyframe_every).collect();
    if indices.len() < 2 {
        bail!("fewer than two keyframes in frames {}..{end}", args.start);
    }
    let keyframes: Vec<RgbdFrame> = indices
        .iter()
        .map(|&i| sequence.load(i))
        .collect::<rgbd::Result<_>>()?;
    let gt: Option<Vec<Pose>> = keyframes.iter().map(|f| f.world_from_camera).collect();
    let (init, init_label, failures) = initial_poses(args, &keyframes, gt.as_deref())?;
    for (i, why) in &failures {
        log::warn!(
            "frame-to-frame registration failed on keyframe {i} ({}): {why}; identity motion used",
            keyframes[*i].id
        );
    }
    let config = config_from(args, auto_exposure, &stored);
    log::info!(
        "{}: {} keyframes (frames {}..{end} every {}), init {init_label}, {} rays x {} samples, {} tracking + {} mapping iterations",
        sequence.name,
        keyframes.len(),
        args.start,
        args.keyframe_every,
        config.rays_per_keyframe,
        config.sampling.per_ray(),
        config.tracking_iters,
        config.mapping_iters
    );
    let bar = rgbd::progress::bar(
        keyframes.len() as u64,
        "{elapsed_precise} [{bar:30}] {pos}/{len} keyframes {msg} (eta {eta})",
        "f2m optimize-poses",
        "keyframes",
    );
    bar.set_message("mapping the anchor");
    let start = Instant::now();
    let recovery = |i: usize| -> Option<(String, Pose)> {
        if args.recovery == RecoveryArg::None {
            return None;
        }
        let pair = rgbd::FramePair::new(keyframes[i - 1].clone(), keyframes[i].clone());
        match FpfhMethod::default().register(&pair) {
            Ok(e) => Some(("fpfh recovery".into(), e.est_ref_from_src)),
            Err(e) => {
                log::warn!("keyframe {i}: the fpfh recovery registration failed: {e}");
                None
            }
        }
    };
    let refined = optimize_poses_with_recovery(
        &keyframes,
        &init,
        &config,
        &Device::flex(),
        recovery,
        |p| match p {
            Progress::FirstMapping { loss } => {
                bar.inc(1);
                bar.set_message(format!("anchor mapped, loss {loss:.4}"));
                bar.suspend(|| log::info!("keyframe 0 (anchor) mapped, loss {loss:.4}"));
            }
            Progress::Keyframe {
                index,
                total,
                diagnostics: d,
            } => {
                bar.inc(1);
                let mut line = match &d.skipped {
                    Some(why) => format!("keyframe {index}/{}: skipped: {why}", total - 1),
                    None => format!(
                        "keyframe {index}/{}: tracking loss {:.4} -> {:.4} (best at iteration {}, {:.1} s), mapping loss {:.4} ({:.1} s), exposure gain {:.3} bias {:+.3}",
                        total - 1,
                        d.tracking_loss_first,
                        d.tracking_loss_best,
                        d.tracking_best_iter,
                        d.tracking_s,
                        d.mapping_loss_last,
                        d.mapping_s,
                        d.exposure[0].exp(),
                        d.exposure[1]
                    ),
                };
                for note in &d.notes {
                    line.push_str(&format!("; {note}"));
                }
                bar.suspend(|| {
                    if d.skipped.is_some() || !d.notes.is_empty() {
                        log::warn!("{line}")
                    } else {
                        log::info!("{line}")
                    }
                });
            }
        },
    )?;
    bar.finish();
    let wall_s = start.elapsed().as_secs_f64();
    let stamped: Vec<(f64, Pose)> = keyframes
        .iter()
        .zip(&indices)
        .zip(&refined.world_from_camera)
        .map(|((f, &i), p)| (f.timestamp.unwrap_or(i as f64), *p))
        .collect();
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    rgbd::formats::tum::write_trajectory(&args.out, &stamped)?;
    let mut report = String::new();
    let table = gt.as_ref().map(|gt| {
        let before = RelativeErrors::of(&init, gt);
        let after = RelativeErrors::of(&refined.world_from_camera, gt);
        (before, after)
    });
    let title = if sequence.name == args.dataset {
        sequence.name.clone()
    } else {
        format!("{} ({})", sequence.name, args.dataset)
    };
    writeln!(report, "# Frame-to-model pose refinement: {title}\n")?;
    writeln!(
        report,
        "{} keyframes (frames {}..{end}, every {}), initial poses: {init_label}; {} rays per keyframe, {} + {} samples, {} tracking / {} mapping iterations ({} on the anchor), batch {}, seed {}; {wall_s:.0} s on {} threads.\n",
        keyframes.len(),
        args.start,
        args.keyframe_every,
        config.rays_per_keyframe,
        config.sampling.uniform,
        config.sampling.surface,
        config.tracking_iters,
        config.mapping_iters,
        config.first_mapping_iters,
        config.batch_size,
        config.seed,
        rayon::current_num_threads(),
    )?;
    writeln!(
        report,
        "Colour: {}; dropped within {} px of depth edges; exposure {}. Tracking: {} sample depths, learning rates from {} to {} times the pose rates, {}. Mapping: poses stepped every {} iterations.\n",
        match sequence.color_registration {
            rgbd::sequence::ColorRegistration::Reproject(c) => format!(
                "reprojected from the colour camera (fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1}, colour from depth {:?} m)",
                c.fx, c.fy, c.cx, c.cy, c.color_from_depth_translation_m
            ),
            _ => "as stored".into(),
        },
        config.color_mask.edge_px,
        if config.exposure {
            "learnt per keyframe"
        } else {
            "not modelled"
        },
        if config.tracking_fixed_samples {
            "fixed"
        } else {
            "fresh"
        },
        config.tracking_lr_start_factor,
        config.tracking_lr_end_factor,
        if config.tracking_constant_velocity {
            "from the given and the constant-velocity pose"
        } else {
            "from the given pose"
        },
        config.mapping_pose_every,
    )?;
    writeln!(
        report,
        "Recovery: {}.\n",
        match args.recovery {
            RecoveryArg::Fpfh =>
                "a keyframe whose tracking does not converge is tracked again from FPFH + RANSAC + ICP onto the previous keyframe",
            RecoveryArg::None => "none",
        }
    )?;
    writeln!(
        report,
        "Command: `{}`\n\nRevision {}, {}, {} UTC.\n",
        rgbd::provenance::shell_words(&std::env::args().collect::<Vec<_>>()),
        rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into()),
        rgbd::provenance::machine(),
        rgbd::provenance::utc_now()
    )?;
    if let Some((before, after)) = &table {
        writeln!(
            report,
            "Relative pose errors of consecutive keyframes (mean / median):\n\n| poses | rotation (deg) | translation (cm) |\n|---|---|---|"
        )?;
        for (label, e) in [
            (init_label.as_str(), before),
            ("frame-to-model (refined)", after),
        ] {
            let (rm, rmed) = e.rotation_deg();
            let (tm, tmed) = e.translation_cm();
            writeln!(
                report,
                "| {label} | {rm:.2} / {rmed:.2} | {tm:.2} / {tmed:.2} |"
            )?;
        }
        print!("{report}");
    } else {
        writeln!(report, "The sequence has no ground truth: no errors.")?;
    }
    let md = args.out.with_extension("md");
    rgbd::io::atomic_write_bytes(&md, report.as_bytes())?;
    let record = serde_json::json!({
        "dataset": args.dataset,
        "sequence": sequence.name,
        "keyframe_indices": indices,
        "init": init_label,
        "recovery": args.recovery,
        "color_registration": color_registration,
        "command": std::env::args().collect::<Vec<_>>(),
        "git_revision": rgbd::provenance::git_revision(),
        "frame_to_frame_failures": failures,
        "initial_world_from_camera": init,
        "config": config,
        "wall_s": wall_s,
        "refinement": refined,
        "errors": table.as_ref().map(|(b, a)| serde_json::json!({"initial": b, "refined": a})),
    });
    let json = args.out.with_extension("json");
    rgbd::io::atomic_write_bytes(&json, serde_json::to_string_pretty(&record)?.as_bytes())?;
    log::info!(
        "wrote {}, {} and {}",
        args.out.display(),
        md.display(),
        json.display()
    );
    Ok(())
}

type Initial = (Vec<Pose>, String, Vec<(usize, String)>);

fn initial_poses(
    args: &OptimizeArgs,
    keyframes: &[RgbdFrame],
    gt: Option<&[Pose]>,
) -> Result<Initial> {
    let first = gt.map(|g| g[0]).unwrap_or_else(Pose::identity);
    Ok(match args.init.as_str() {
        "gt-noise" => {
            let gt = gt.context("--init gt-noise needs ground-truth poses")?;
            (
                perturbed_chain(gt, args.noise_deg, args.noise_cm / 100.0, args.seed),
                format!(
                    "ground truth + {} deg / {} cm per keyframe, chained",
                    args.noise_deg, args.noise_cm
                ),
                Vec::new(),
            )
        }
        "identity" => (
            vec![first; keyframes.len()],
            "identity motion".into(),
            Vec::new(),
        ),
        "icp" => {
            let mut icp = IcpMethod::default();
            let (poses, failures) = chained_registration(keyframes, &first, &mut icp);
            (poses, "frame-to-frame ICP, chained".into(), failures)
        }
        file => {
            let path = Path::new(file);
            let trajectory = rgbd::formats::tum::read_trajectory(path)?;
            let poses = keyframes
                .iter()
                .map(|f| {
                    let t = f.timestamp.with_context(|| {
                        format!("frame {} has no timestamp to match {file}", f.id)
                    })?;
                    trajectory
                        .iter()
                        .find(|(s, _)| (s - t).abs() < 1e-4)
                        .map(|(_, p)| *p)
                        .with_context(|| {
                            format!("{file}: no pose at timestamp {t} (frame {})", f.id)
                        })
                })
                .collect::<Result<Vec<_>>>()?;
            (poses, format!("from {file}"), Vec::new())
        }
    })
}

fn model_config(arg: ModelArg, seed: u64) -> registration::model::ModelConfig {
    use registration::model::ModelConfig;
    let mut c = match arg {
        ModelArg::Paper => ModelConfig::paper(),
        ModelArg::Compact => ModelConfig::compact(),
    };
    c.seed = seed;
    c
}

fn run_train(datasets: Option<&Path>, args: &TrainArgs) -> Result<()> {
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
    log::info!(
        "compute device: {}",
        registration::process::device_description()
    );
    let bar = ProgressBar::hidden();
    let started = Instant::now();
    let records = train(
        entry,
        &config,
        &args.out,
        &registration::process::compute_device().autodiff(),
        provenance,
        &|event| {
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
                bar.set_style(
                    ProgressStyle::with_template(
                        "{elapsed_precise} [{bar:30}] {pos}/{len} steps {msg} (eta {eta})",
                    )
                    .expect("valid template"),
                );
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
        },
    )?;
    bar.finish_and_clear();
    log::info!(
        "{} epochs in {:.0} s; checkpoint {} (epochs.csv, steps.csv, last/)",
        records.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

/// `f2m train --stage f2m|f2f`: the unsupervised stages, then (for reporting only) the
/// quality of the poses they trained on against whatever ground truth the dataset has.
fn run_unsupervised(datasets: Option<&Path>, args: &TrainArgs) -> Result<()> {
    use registration::train::unsupervised::{
        LossChoice, Progress as TrainProgress, Recovery, train_unsupervised,
    };
    use registration::train::{Stage, TrainConfig, checkpoint, pose_quality};
    let u = &args.unsupervised;
    let registry = Registry::open(datasets)?;
    let entry = registry.get(&args.dataset)?;
    let stage = match args.stage {
        StageArg::F2m => Stage::F2m,
        _ => Stage::F2f,
    };
    let mut config = TrainConfig::unsupervised(stage, &args.dataset);
    let device = registration::process::compute_device().autodiff();
    let init = match &u.init_checkpoint {
        Some(dir) => {
            let (model, init_config) = checkpoint::load_model(dir, &device)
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
    settings.recovery = match u.recovery {
        RecoveryArg::Fpfh => Recovery::Fpfh,
        RecoveryArg::None => Recovery::None,
    };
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
    let config_json = serde_json::to_string_pretty(&config)?;
    let read_json = |path: PathBuf| -> Option<serde_json::Value> {
        serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
    };
    let provenance = serde_json::json!({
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
    });
    log::info!(
        "compute device: {}; {} from {}",
        registration::process::device_description(),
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
    let stop_after = u.stop_after;
    let result = train_unsupervised(
        entry,
        &config,
        init,
        &args.out,
        &device,
        &Device::flex(),
        serde_json::from_str(&serde_json::to_string(&provenance)?)?,
        &mut |event| match event {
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
                    config.epochs
                );
                let per = (keyframes / subsequences.len().max(1)) as u64;
                bar.set_length(
                    per * (subsequences.len() * config.epochs).saturating_sub(done) as u64,
                );
                bar.set_style(
                    ProgressStyle::with_template(
                        "{elapsed_precise} [{bar:30}] {pos}/{len} keyframes {msg} (eta {eta})",
                    )
                    .expect("valid template"),
                );
                rgbd::progress::show(&bar, "f2m train", "keyframes");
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
        },
        stop_after,
    );
    bar.finish_and_clear();
    let records = result?;
    log::info!(
        "{} subsequences in {:.0} s; checkpoint {}",
        records.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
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
    let report = unsupervised_report(&args.out, &all, &rows, &provenance)?;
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
fn unsupervised_report(
    out: &Path,
    records: &[registration::train::unsupervised::SubsequenceRecord],
    rows: &[registration::train::pose_quality::PoseQualityRow],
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
            registration::train::pose_quality::markdown(rows)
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

fn run_register(datasets: Option<&Path>, args: &RegisterArgs) -> Result<()> {
    use registration::learned::LearnedMethod;
    let sequence = open_sequence(datasets, &args.dataset, args.sequence.as_deref())?;
    let load = |id: &str| -> Result<RgbdFrame> {
        let i = sequence
            .index_of(id)
            .with_context(|| format!("sequence {} has no frame {id}", sequence.name))?;
        Ok(rgbd::preprocess::preprocess_urr(&sequence.load(i)?))
    };
    let pair = rgbd::FramePair::new(load(&args.reference)?, load(&args.src)?);
    let method = LearnedMethod::load(
        "f2m",
        &args.checkpoint,
        &registration::process::compute_device(),
    )?;
    let (pose, correspondences, timings) = method
        .estimate(&pair)
        .map_err(|e| anyhow::anyhow!("registration failed: {e}"))?;
    let m = pose.ref_from_src.matrix();
    println!("ref_from_src (row-major 4x4; maps source-camera points into the reference camera):");
    for r in 0..4 {
        println!(
            "{:.6} {:.6} {:.6} {:.6}",
            m[(r, 0)],
            m[(r, 1)],
            m[(r, 2)],
            m[(r, 3)]
        );
    }
    let t: Vec<String> = timings
        .iter()
        .map(|(n, d)| format!("{n} {:.3} s", d.as_secs_f64()))
        .collect();
    log::info!(
        "{} correspondences, weighted residual {:.4} m; {}",
        correspondences.len(),
        pose.residual,
        t.join(", ")
    );
    if let Some(gt) = pair.gt_ref_from_src {
        log::info!(
            "against the ground truth: rotation error {:.2} deg, translation error {:.1} cm",
            rgbd::geometry::pose_error::rotation_error_deg(&pose.ref_from_src, &gt),
            100.0 * rgbd::geometry::pose_error::translation_error_m(&pose.ref_from_src, &gt)
        );
    }
    if let Some(dir) = &args.ply {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        pair.ref_frame
            .point_cloud()
            .write_ply(&dir.join("ref.ply"))?;
        let mut src = pair.src_frame.point_cloud();
        for p in &mut src.positions {
            *p = pose.ref_from_src.transform_point_f32(p);
        }
        src.normals = None;
        src.write_ply(&dir.join("src_in_ref.ply"))?;
        log::info!("wrote {}/ref.ply and src_in_ref.ply", dir.display());
    }
    Ok(())
}

/// The sequence `name` of registry dataset `dataset` (its first when `None`).
fn open_sequence(
    datasets: Option<&Path>,
    dataset: &str,
    name: Option<&str>,
) -> Result<rgbd::Sequence> {
    Ok(open_sequence_of_entry(datasets, dataset, name)?.0)
}

/// [`open_sequence`], with whether its registry entry declares `auto_exposure`.
fn open_sequence_of_entry(
    datasets: Option<&Path>,
    dataset: &str,
    name: Option<&str>,
) -> Result<(rgbd::Sequence, bool)> {
    let registry = Registry::open(datasets)?;
    let entry = registry.get(dataset)?;
    let auto_exposure = entry.auto_exposure.unwrap_or(false);
    let sequences = entry.sequences(None)?;
    let sequence = match name {
        Some(name) => sequences
            .into_iter()
            .find(|s| s.name == name)
            .with_context(|| format!("dataset {dataset} has no sequence {name}")),
        None => sequences
            .into_iter()
            .next()
            .with_context(|| format!("dataset {dataset} has no sequence")),
    }?;
    Ok((sequence, auto_exposure))
}

#[cfg(test)]
mod flag_audit {
    use clap::CommandFactory;
    use rgbd::cli::{Accepts, audit_numeric_flags};

    #[test]
    fn every_number_flag_refuses_values_out_of_its_range_when_parsed() {
        let audit = audit_numeric_flags(
            &super::Cli::command(),
            &[
                ("train --seed", Accepts::Zero),
                ("optimize-poses --seed", Accepts::Zero),
                // The field evaluates the start pose and takes no step.
                ("train --tracking-iters", Accepts::Zero),
                ("optimize-poses --tracking-iters", Accepts::Zero),
                // Off switches and origins.
                ("optimize-poses --start", Accepts::Zero),
                ("optimize-poses --noise-deg", Accepts::Zero),
                ("optimize-poses --noise-cm", Accepts::Zero),
                ("optimize-poses --color-edge-px", Accepts::Zero),
                (
                    "optimize-poses --tracking-min-depth-agreement",
                    Accepts::Zero,
                ),
                ("optimize-poses --rgb-weight", Accepts::Zero),
            ],
        );
        assert!(audit.problems.is_empty(), "{}", audit.problems.join("\n"));
        assert!(audit.numeric.len() >= 35, "{:?}", audit.numeric);
    }
}
