//! `f2m optimize-poses` as a library call: a typed configuration ([`RefineConfig`],
//! written into the run's record and loadable back), and [`run`], which selects the
//! keyframes of a registry sequence, makes their initial poses, refines them against
//! the field and writes the trajectory, the report and the record.

use std::path::{Path, PathBuf};
use std::time::Instant;

use field::device::Device;
use field::{OptimizeConfig, OptimizeError, Progress as FieldProgress};
use rgbd::RegistrationMethod as _;
use rgbd::progress::Progress;
use rgbd::sequence::ColorRegistration;
use rgbd::{Pose, Registry, RgbdFrame, Sequence};
use serde::{Deserialize, Serialize};

use super::report::{Report, keyframe_line};
use super::{RelativeErrors, chained_registration, perturbed_chain};
use crate::classic::{self, ClassicConfig};
use crate::train::unsupervised::Recovery;

/// How the keyframes' initial poses are made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum InitialPoses {
    /// Ground truth with every relative keyframe pose perturbed by exactly this much,
    /// chained ([`perturbed_chain`], seeded by [`RefineConfig::seed`]).
    GtNoise {
        /// Rotation per relative pose, degrees.
        noise_deg: f64,
        /// Translation per relative pose, centimetres.
        noise_cm: f64,
    },
    /// Every keyframe at the first one's pose.
    Identity,
    /// Consecutive keyframes registered by point-to-plane ICP and chained (the
    /// frame-to-frame baseline).
    Icp,
    /// A TUM trajectory file, matched to the frames by timestamp.
    Trajectory(PathBuf),
}

impl InitialPoses {
    /// The command line's form: `gt-noise` (with the two noise levels), `icp`,
    /// `identity`, or a trajectory file.
    pub fn parse(init: &str, noise_deg: f64, noise_cm: f64) -> Self {
        match init {
            "gt-noise" => InitialPoses::GtNoise {
                noise_deg,
                noise_cm,
            },
            "identity" => InitialPoses::Identity,
            "icp" => InitialPoses::Icp,
            file => InitialPoses::Trajectory(PathBuf::from(file)),
        }
    }
}

/// Everything a pose-refinement run depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefineConfig {
    /// Registry dataset.
    pub dataset: String,
    /// Its sequence (None: the first).
    pub sequence: Option<String>,
    /// The initial poses.
    pub init: InitialPoses,
    /// First frame of the subsequence.
    pub start: usize,
    /// Frames in the subsequence.
    pub frames: usize,
    /// A keyframe every this many frames.
    pub keyframe_every: usize,
    /// Use colour as stored, ignoring the registry's `color_camera` (an ablation).
    pub ignore_color_camera: bool,
    /// The second start of a keyframe whose tracking does not converge (FPFH onto
    /// the previous keyframe, or none: it keeps its untracked pose and is not mapped).
    pub recovery: Recovery,
    /// Seed of the initial poses' noise.
    pub seed: u64,
    /// The field, tracking and mapping settings.
    pub field: OptimizeConfig,
}

/// Why a run could not go on.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// The configuration cannot describe a run.
    #[error("{0}")]
    Config(String),
    /// The dataset, its frames, the initial trajectory or an output failed.
    #[error(transparent)]
    Data(#[from] rgbd::Error),
    /// The frame-to-model optimisation could not run.
    #[error(transparent)]
    Optimize(#[from] OptimizeError),
    /// The output's folder could not be created.
    #[error("creating {}: {error}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
}

/// What a finished run wrote and found.
#[derive(Clone, Debug)]
pub struct Refined {
    /// The report's Markdown (also in `OUT.md`).
    pub report: String,
    /// Whether the sequence had ground truth (then the report has the error table).
    pub has_ground_truth: bool,
    /// The files written: the trajectory, the report and the record.
    pub written: [PathBuf; 3],
}

/// A dataset's sequence by name (None: its first), and whether its registry entry
/// declares `auto_exposure`.
pub fn open_sequence(
    registry: &Registry,
    dataset: &str,
    name: Option<&str>,
) -> Result<(Sequence, bool), RefineError> {
    let entry = registry.get(dataset)?;
    let auto_exposure = entry.auto_exposure.unwrap_or(false);
    let mut sequences = entry.sequences(None)?.into_iter();
    let sequence = match name {
        Some(name) => sequences.find(|s| s.name == name).ok_or_else(|| {
            RefineError::Config(format!("dataset {dataset} has no sequence {name}"))
        }),
        None => sequences
            .next()
            .ok_or_else(|| RefineError::Config(format!("dataset {dataset} has no sequence"))),
    }?;
    Ok((sequence, auto_exposure))
}

/// The keyframes of a run: frame indices and frames.
struct Keyframes {
    sequence: Sequence,
    /// The colour registration the dataset stores (before `ignore_color_camera`).
    stored: ColorRegistration,
    indices: Vec<usize>,
    frames: Vec<RgbdFrame>,
    end: usize,
}

fn keyframes(registry: &Registry, config: &RefineConfig) -> Result<Keyframes, RefineError> {
    if config.keyframe_every == 0 {
        return Err(RefineError::Config(
            "--keyframe-every must be at least 1".into(),
        ));
    }
    let (mut sequence, _) = open_sequence(registry, &config.dataset, config.sequence.as_deref())?;
    let stored = sequence.color_registration;
    if config.ignore_color_camera {
        sequence.color_registration = ColorRegistration::SameSize;
    }
    let end = (config.start + config.frames).min(sequence.len());
    if config.start >= end {
        return Err(RefineError::Config(format!(
            "sequence {} has {} frames; --start {} leaves none",
            sequence.name,
            sequence.len(),
            config.start
        )));
    }
    let indices: Vec<usize> = (config.start..end).step_by(config.keyframe_every).collect();
    if indices.len() < 2 {
        return Err(RefineError::Config(format!(
            "fewer than two keyframes in frames {}..{end}",
            config.start
        )));
    }
    let frames = indices
        .iter()
        .map(|&i| sequence.load(i))
        .collect::<rgbd::Result<_>>()?;
    Ok(Keyframes {
        sequence,
        stored,
        indices,
        frames,
        end,
    })
}

/// Initial poses, their label, and the frame-to-frame registrations that failed.
type Initial = (Vec<Pose>, String, Vec<(usize, String)>);

fn initial_poses(
    config: &RefineConfig,
    keyframes: &[RgbdFrame],
    gt: Option<&[Pose]>,
) -> Result<Initial, RefineError> {
    let first = gt.map(|g| g[0]).unwrap_or_else(Pose::identity);
    Ok(match &config.init {
        InitialPoses::GtNoise {
            noise_deg,
            noise_cm,
        } => {
            let gt = gt.ok_or_else(|| {
                RefineError::Config("--init gt-noise needs ground-truth poses".into())
            })?;
            (
                perturbed_chain(gt, *noise_deg, noise_cm / 100.0, config.seed),
                format!("ground truth + {noise_deg} deg / {noise_cm} cm per keyframe, chained"),
                Vec::new(),
            )
        }
        InitialPoses::Identity => (
            vec![first; keyframes.len()],
            "identity motion".into(),
            Vec::new(),
        ),
        InitialPoses::Icp => {
            let mut icp = classic::icp(&ClassicConfig::default());
            let (poses, failures) = chained_registration(keyframes, &first, &mut icp);
            (poses, "frame-to-frame ICP, chained".into(), failures)
        }
        InitialPoses::Trajectory(path) => {
            let file = path.display().to_string();
            let trajectory = rgbd::formats::tum::read_trajectory(path)?;
            let poses = keyframes
                .iter()
                .map(|f| {
                    let t = f.timestamp.ok_or_else(|| {
                        RefineError::Config(format!(
                            "frame {} has no timestamp to match {file}",
                            f.id
                        ))
                    })?;
                    trajectory
                        .iter()
                        .find(|(s, _)| (s - t).abs() < 1e-4)
                        .map(|(_, p)| *p)
                        .ok_or_else(|| {
                            RefineError::Config(format!(
                                "{file}: no pose at timestamp {t} (frame {})",
                                f.id
                            ))
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            (poses, format!("from {file}"), Vec::new())
        }
    })
}

/// Refines the keyframe poses `config` names against a field, and writes the refined
/// trajectory to `out` (TUM format), the report to `out.md` and the record (with
/// `config`, loadable back) to `out.json`. `command` is recorded as what ran. The field
/// runs on `device`.
pub fn run(
    registry: &Registry,
    config: &RefineConfig,
    device: Device,
    out: &Path,
    command: &[String],
    progress: &dyn Progress,
) -> Result<Refined, RefineError> {
    let k = keyframes(registry, config)?;
    let gt: Option<Vec<Pose>> = k.frames.iter().map(|f| f.world_from_camera).collect();
    let (init, init_label, failures) = initial_poses(config, &k.frames, gt.as_deref())?;
    for (i, why) in &failures {
        log::warn!(
            "frame-to-frame registration failed on keyframe {i} ({}): {why}; identity motion used",
            k.frames[*i].id
        );
    }
    let start = Instant::now();
    let refined = refine(config, device, &k, &init, &init_label, progress)?;
    let frames = &k.frames;
    let wall_s = start.elapsed().as_secs_f64();
    let stamped: Vec<(f64, Pose)> = frames
        .iter()
        .zip(&k.indices)
        .zip(&refined.world_from_camera)
        .map(|((f, &i), p)| (f.timestamp.unwrap_or(i as f64), *p))
        .collect();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|error| RefineError::CreateDir {
            path: dir.to_path_buf(),
            error,
        })?;
    }
    rgbd::formats::tum::write_trajectory(out, &stamped)?;
    let errors = gt.as_ref().map(|gt| {
        (
            RelativeErrors::of(&init, gt),
            RelativeErrors::of(&refined.world_from_camera, gt),
        )
    });
    let report = Report {
        config,
        sequence: &k.sequence,
        keyframes: frames.len(),
        end: k.end,
        init_label: &init_label,
        wall_s,
        command,
        errors: errors.as_ref(),
    }
    .markdown();
    let md = out.with_extension("md");
    rgbd::io::atomic_write_bytes(&md, report.as_bytes())?;
    let field = &config.field;
    let record = serde_json::json!({
        "dataset": config.dataset,
        "sequence": k.sequence.name,
        "keyframe_indices": k.indices,
        "init": init_label,
        "recovery": config.recovery,
        "color_registration": format!("{:?}", k.sequence.color_registration),
        "stored_color_registration": format!("{:?}", k.stored),
        "command": command,
        "git_revision": rgbd::provenance::git_revision(),
        "frame_to_frame_failures": failures,
        "initial_world_from_camera": init,
        "config": field,
        "refine": config,
        "wall_s": wall_s,
        "refinement": refined,
        "errors": errors.as_ref().map(|(b, a)| serde_json::json!({"initial": b, "refined": a})),
    });
    let json = out.with_extension("json");
    let text = serde_json::to_string_pretty(&record).expect("a JSON value serialises");
    rgbd::io::atomic_write_bytes(&json, text.as_bytes())?;
    Ok(Refined {
        report,
        has_ground_truth: errors.is_some(),
        written: [out.to_path_buf(), md, json],
    })
}

/// The frame-to-model refinement of the keyframes from `init`, reported on `progress`.
fn refine(
    config: &RefineConfig,
    device: Device,
    k: &Keyframes,
    init: &[Pose],
    init_label: &str,
    progress: &dyn Progress,
) -> Result<field::PoseRefinement, RefineError> {
    let field = &config.field;
    log::info!(
        "{}: {} keyframes (frames {}..{} every {}), init {init_label}, {} rays x {} samples, {} tracking + {} mapping iterations",
        k.sequence.name,
        k.frames.len(),
        config.start,
        k.end,
        config.keyframe_every,
        field.rays_per_keyframe,
        field.sampling.per_ray(),
        field.tracking_iters,
        field.mapping_iters
    );
    progress.stage("refining", "keyframes", k.frames.len() as u64);
    progress.status("mapping the anchor");
    let frames = &k.frames;
    let recovery = |i: usize| -> Option<(String, Pose)> {
        if config.recovery == Recovery::None {
            return None;
        }
        let pair = rgbd::FramePair::new(frames[i - 1].clone(), frames[i].clone());
        match classic::fpfh(&ClassicConfig::default()).register(&pair) {
            Ok(e) => Some(("fpfh recovery".into(), e.est_ref_from_src)),
            Err(e) => {
                log::warn!("keyframe {i}: the fpfh recovery registration failed: {e}");
                None
            }
        }
    };
    let refined =
        field::optimize_poses_with_recovery(frames, init, field, device, recovery, |p| {
            progress.advance(1);
            match p {
                FieldProgress::FirstMapping { loss } => {
                    progress.status(&format!("anchor mapped, loss {loss:.4}"));
                    progress.note(&format!("keyframe 0 (anchor) mapped, loss {loss:.4}"));
                }
                FieldProgress::Keyframe {
                    index,
                    total,
                    diagnostics,
                } => progress.note(&keyframe_line(*index, *total, diagnostics)),
            }
        })?;
    Ok(refined)
}
