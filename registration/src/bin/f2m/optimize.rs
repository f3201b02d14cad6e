//! `f2m optimize-poses`: its flags, the field settings they resolve to, and the call
//! of `registration::pose_refinement::run`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use field::OptimizeConfig;
use rgbd::Registry;
use rgbd::cli::{at_least, fraction, non_negative_finite, positive_finite};

#[derive(Args, Debug)]
pub(crate) struct OptimizeArgs {
    /// Rerun what FILE records (a run's `OUT.json`, or its `refine` object alone);
    /// only --out may be given beside it.
    #[arg(long, value_name = "FILE", conflicts_with_all = [
        "dataset", "sequence", "init", "noise_deg", "noise_cm", "start", "frames",
        "keyframe_every", "seed", "rays", "tracking_iters", "mapping_iters",
        "first_mapping_iters", "batch_size", "log2_table", "far_m", "settings",
        "ignore_color_camera", "color_edge_px", "exposure", "tracking_fixed_samples",
        "tracking_lr_start", "tracking_lr_end", "mapping_pose_every",
        "tracking_min_depth_agreement", "rgb_weight", "tracking_constant_velocity",
        "recovery",
    ])]
    pub(crate) config: Option<PathBuf>,
    /// Device of the field: auto (CUDA when present, else the CPU), cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto", value_name = "DEVICE")]
    pub(crate) device: field::device::DeviceChoice,
    /// Registry dataset.
    #[arg(long, required_unless_present = "config")]
    pub(crate) dataset: Option<String>,
    /// Sequence of the dataset (default: its first).
    #[arg(long)]
    pub(crate) sequence: Option<String>,
    /// Initial poses: `gt-noise` (ground truth with every relative keyframe pose
    /// perturbed by --noise-deg / --noise-cm, chained), `icp` (consecutive keyframes
    /// registered by point-to-plane ICP and chained: the frame-to-frame baseline),
    /// `identity`, or a TUM trajectory FILE (matched to frames by timestamp).
    #[arg(long, default_value = "gt-noise")]
    pub(crate) init: String,
    /// Rotation noise per relative keyframe pose for `--init gt-noise`, degrees.
    #[arg(long, default_value_t = 3.0, value_parser = non_negative_finite)]
    pub(crate) noise_deg: f64,
    /// Translation noise per relative keyframe pose for `--init gt-noise`, centimetres.
    #[arg(long, default_value_t = 5.0, value_parser = non_negative_finite)]
    pub(crate) noise_cm: f64,
    /// First frame of the subsequence.
    #[arg(long, default_value_t = 0)]
    pub(crate) start: usize,
    /// Frames in the subsequence (METHOD.md §4: 200).
    #[arg(long, default_value_t = 200, value_parser = at_least::<2>)]
    pub(crate) frames: usize,
    /// A keyframe every this many frames (METHOD.md §4: 20).
    #[arg(long, default_value_t = 20, value_parser = at_least::<1>)]
    pub(crate) keyframe_every: usize,
    /// Refined keyframe poses, TUM format; `FILE.json` and `FILE.md` are written beside it.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Seed of the noise and of the optimisation.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Rays per keyframe per iteration.
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) rays: Option<usize>,
    /// Tracking iterations per keyframe (default 100; 0 evaluates the start pose and
    /// takes no step).
    #[arg(long)]
    pub(crate) tracking_iters: Option<usize>,
    /// Mapping iterations per keyframe (default 30).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) mapping_iters: Option<usize>,
    /// Mapping iterations on the anchor keyframe (default 200).
    #[arg(long, value_parser = at_least::<1>)]
    pub(crate) first_mapping_iters: Option<usize>,
    /// Keyframes per mapping batch.
    #[arg(long, value_parser = at_least::<2>)]
    pub(crate) batch_size: Option<usize>,
    /// log2 of the hash-table size per level.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=30))]
    pub(crate) log2_table: Option<u32>,
    /// Farthest ray sample, metres.
    #[arg(long, value_parser = positive_finite)]
    pub(crate) far_m: Option<f64>,
    /// The settings the flags below start from: `default` (the library's), or
    /// `co-slam` (Co-SLAM's rules before the real-data changes: colour everywhere, no
    /// exposure, fresh samples every tracking iteration at a constant learning rate,
    /// poses stepped every mapping iteration).
    #[arg(long, value_enum, default_value = "default")]
    pub(crate) settings: SettingsArg,
    /// Use colour as stored, ignoring the registry's `color_camera` (for ablations).
    #[arg(long)]
    pub(crate) ignore_color_camera: bool,
    /// Drop colour within this many pixels of depth edges and holes (0: keep all).
    /// Default: 4 where the dataset's colour is resampled or reprojected from another
    /// camera (ScanNet, a registry `color_camera`), 0 where it is stored registered;
    /// 0 under `--settings co-slam`.
    #[arg(long, value_name = "PX")]
    pub(crate) color_edge_px: Option<u32>,
    /// Learn a per-keyframe affine brightness with the poses (default: where the
    /// registry entry declares `auto_exposure = true`).
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    pub(crate) exposure: Option<bool>,
    /// Draw tracking's sample depths once per keyframe (else every iteration).
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    pub(crate) tracking_fixed_samples: Option<bool>,
    /// Tracking learning rates start at this factor of the pose learning rates...
    #[arg(long, value_name = "FACTOR", value_parser = positive_finite)]
    pub(crate) tracking_lr_start: Option<f64>,
    /// ...and decay to this factor at the last iteration (both 1: constant).
    #[arg(long, value_name = "FACTOR", value_parser = positive_finite)]
    pub(crate) tracking_lr_end: Option<f64>,
    /// Mapping steps poses once per this many iterations (accumulated gradients).
    #[arg(long, value_name = "N", value_parser = at_least::<1>)]
    pub(crate) mapping_pose_every: Option<usize>,
    /// Keyframes whose tracked depth agrees on fewer rays than this fraction keep their
    /// untracked pose and are not mapped (0: keep every keyframe).
    #[arg(long, value_name = "FRACTION", value_parser = fraction)]
    pub(crate) tracking_min_depth_agreement: Option<f64>,
    /// Weight of the colour loss (5; 0 tracks and maps on depth alone).
    #[arg(long, value_name = "W", value_parser = non_negative_finite)]
    pub(crate) rgb_weight: Option<f64>,
    /// Tracking also starts from the constant-velocity pose and keeps the lower loss.
    #[arg(long, value_name = "BOOL", action = clap::ArgAction::Set)]
    pub(crate) tracking_constant_velocity: Option<bool>,
    /// A keyframe whose tracking does not converge (the depth-agreement gate) is
    /// tracked again from this registration of it onto the previous keyframe: `fpfh`
    /// (FPFH + RANSAC + ICP, which needs no start), or `none` (keep its untracked pose
    /// and do not map it).
    #[arg(long, value_enum, default_value = "fpfh")]
    pub(crate) recovery: RecoveryArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum RecoveryArg {
    /// FPFH + RANSAC + ICP between the two keyframes.
    Fpfh,
    /// No second start.
    None,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum SettingsArg {
    /// The library's defaults.
    Default,
    /// Co-SLAM's rules as the toolkit had them before the real-data changes.
    CoSlam,
}

/// The run's settings; `auto_exposure` (the registry entry's) turns exposure modelling
/// on under the default settings.
pub(crate) fn config_from(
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

pub(crate) fn run_optimize(datasets: Option<&Path>, args: &OptimizeArgs) -> Result<()> {
    use registration::pose_refinement::{InitialPoses, RefineConfig, open_sequence, run};
    let registry = Registry::open(datasets)?;
    let config = match &args.config {
        Some(file) => load_refine_config(file)?,
        None => {
            let dataset = args.dataset.clone().expect("clap requires --dataset");
            let (sequence, auto_exposure) =
                open_sequence(&registry, &dataset, args.sequence.as_deref())?;
            RefineConfig {
                dataset,
                sequence: args.sequence.clone(),
                init: InitialPoses::parse(&args.init, args.noise_deg, args.noise_cm),
                start: args.start,
                frames: args.frames,
                keyframe_every: args.keyframe_every,
                ignore_color_camera: args.ignore_color_camera,
                recovery: recovery_of(args.recovery),
                seed: args.seed,
                field: config_from(args, auto_exposure, &sequence.color_registration),
            }
        }
    };
    let bar = rgbd::progress::bar(
        0,
        "{elapsed_precise} [{bar:30}] {pos}/{len} keyframes {msg} (eta {eta})",
        "f2m optimize-poses",
        "keyframes",
    );
    let command: Vec<String> = std::env::args().collect();
    let device = args.device.resolve()?;
    let refined = run(&registry, &config, device, &args.out, &command, &bar)?;
    bar.finish();
    if refined.has_ground_truth {
        print!("{}", refined.report);
    }
    let [trajectory, md, json] = &refined.written;
    log::info!(
        "wrote {}, {} and {}",
        trajectory.display(),
        md.display(),
        json.display()
    );
    Ok(())
}

/// A pose-refinement configuration from FILE: a run's record (its `refine` object) or
/// the object alone.
pub(crate) fn load_refine_config(
    file: &Path,
) -> Result<registration::pose_refinement::RefineConfig> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", file.display()))?;
    let object = value.get("refine").cloned().unwrap_or(value);
    serde_json::from_value(object).with_context(|| {
        format!(
            "{}: not a pose-refinement configuration (a run's OUT.json, or its `refine` object)",
            file.display()
        )
    })
}

pub(crate) fn recovery_of(arg: RecoveryArg) -> registration::train::unsupervised::Recovery {
    match arg {
        RecoveryArg::Fpfh => registration::train::unsupervised::Recovery::Fpfh,
        RecoveryArg::None => registration::train::unsupervised::Recovery::None,
    }
}
