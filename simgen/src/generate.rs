//! The Sim-RGBD generator: scenes from the recipe, camera pairs filtered by overlap on
//! depth before any colour sample is spent (or smooth sequences), rendered and written
//! in the native layout with a manifest.
//!
//! Native layout (each scene folder is also a `simple`-format sequence, so every tool
//! reads it through the registry):
//!
//! ```text
//! OUT/simgen.json                       resolved config, its hash, provenance
//! OUT/manifest.json                     scenes, pairs (gt_ref_from_src, overlap, lighting), splits
//! OUT/splits/{train,val}.txt            scene folders per split
//! OUT/scenes/scene_NNNN/
//!     color/NNNNNN.png                  8-bit sRGB
//!     depth/NNNNNN.png                  uint16 millimetres, 0 = no surface
//!     depth_exr/NNNNNN.exr              float32 metres (channel Z)
//!     normal/NNNNNN.exr, instance/NNNNNN.png   optional
//!     intrinsics.txt  poses.txt  pairs.txt (pairs mode)  groundtruth.txt (sequence mode, TUM)
//!     contact_sheet.png
//!     scene.json                        written last: the scene is complete when it exists
//! ```
//!
//! Reliability: every file is written atomically (temporary file, then rename); a frame
//! counts as done when all its files exist (colour is written last); a scene when its
//! `scene.json` exists; the manifest says `complete: false` until every scene is. All
//! randomness derives from (seed, scene, pair, attempt, frame), so a resumed or sharded
//! run writes the same bytes as one uninterrupted run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::accel::{self, Backend, Layered, RayCaster};
use render::camera::PinholeCamera;
use render::depth::render_depth;
use render::integrator::{RenderSettings, render};
use render::output;
use render::sampler::hash64;
use render::scene::Scene;
use render::trace::SceneCaster;
use rgbd::provenance::Provenance;
use rgbd::{DepthImage, Intrinsics, Pose};
use serde::{Deserialize, Serialize};
use sha2::Digest;

use crate::objects::ObjectLibrary;
use crate::poses::{PairConfig, SequenceConfig, sample_pair, sequence};
use crate::recipe::{CeilingLight, RecipeConfig, SceneSetup, build_scene, light_mesh, with_lights};

/// Pairs of frames, or smooth sequences.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Camera pairs filtered by overlap (the paper's Sim-RGBD).
    Pairs,
    /// Smooth trajectories with ground truth per frame.
    Sequence,
}

/// Everything that determines a dataset's bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerateConfig {
    /// Number of scenes.
    pub scenes: u32,
    /// Pairs per scene (pairs mode).
    pub pairs_per_scene: u32,
    /// Train/validation proportions (the paper: 60 and 30 of 90).
    pub split: [u32; 2],
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Samples per pixel.
    pub spp: u32,
    /// Maximum path vertices.
    pub max_depth: u32,
    /// The seed.
    pub seed: u64,
    /// Object source as given on the command line (`procedural`, `shapenet:PATH`, ...).
    pub objects_from: String,
    /// Pairs or sequences.
    pub mode: Mode,
    /// The recipe.
    pub recipe: RecipeConfig,
    /// Pair sampling.
    pub pairs: PairConfig,
    /// Sequence sampling.
    pub sequence: SequenceConfig,
    /// A pair is kept when its overlap exceeds this.
    pub min_overlap: f64,
    /// Candidate pairs tried per kept pair before the scene is an error.
    pub max_tries_per_pair: u32,
    /// Strength of the lighting change between a pair's frames (0 = none).
    pub lighting_change: f64,
    /// Write camera-frame normals.
    pub normals: bool,
    /// Write instance ids.
    pub instances: bool,
    /// Ray-casting backend.
    pub backend: String,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            scenes: 90,
            pairs_per_scene: 400,
            split: [60, 30],
            width: 640,
            height: 480,
            spp: 16,
            max_depth: 6,
            seed: 0,
            objects_from: "procedural".into(),
            mode: Mode::Pairs,
            recipe: RecipeConfig::default(),
            pairs: PairConfig::default(),
            sequence: SequenceConfig::default(),
            min_overlap: 0.3,
            max_tries_per_pair: 200,
            lighting_change: 0.3,
            normals: false,
            instances: true,
            backend: "embree".into(),
        }
    }
}

impl GenerateConfig {
    /// SHA-256 of the canonical JSON of the config (hex, first 16 digits).
    pub fn hash(&self) -> String {
        let json = serde_json::to_vec(self).expect("serialisable");
        let digest = sha2::Sha256::digest(&json);
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }

    /// The intrinsics of every frame: the PrimeSense 640x480 camera (fx = fy = 525)
    /// scaled to the image size, principal point at the centre.
    pub fn intrinsics(&self) -> Intrinsics {
        let mut k = Intrinsics::PRIMESENSE_640X480.resized(self.width, self.height);
        k.cx = f64::from(self.width) / 2.0 - 0.5;
        k.cy = f64::from(self.height) / 2.0 - 0.5;
        k
    }

    /// Frames per scene.
    pub fn frames_per_scene(&self) -> u32 {
        match self.mode {
            Mode::Pairs => 2 * self.pairs_per_scene,
            Mode::Sequence => self.sequence.frames,
        }
    }

    /// The split of scene `i`: the first `round(n * train / (train + val))` are `train`.
    pub fn split_of(&self, i: u32) -> &'static str {
        let total = u64::from(self.split[0] + self.split[1]).max(1);
        let train =
            ((u64::from(self.scenes) * u64::from(self.split[0]) + total / 2) / total) as u32;
        if i < train { "train" } else { "val" }
    }

    fn backend(&self) -> Result<Backend, GenerateError> {
        match self.backend.as_str() {
            "embree" => Ok(Backend::Embree),
            "obvhs" => Ok(Backend::Obvhs),
            other => Err(GenerateError::Config(format!(
                "unknown backend {other:?} (embree or obvhs)"
            ))),
        }
    }

    /// Checks ranges; the message names the option.
    pub fn validate(&self) -> Result<(), GenerateError> {
        let bad = |m: String| Err(GenerateError::Config(m));
        if self.scenes == 0 {
            return bad("--scenes must be at least 1".into());
        }
        if self.width < 8 || self.height < 8 {
            return bad(format!(
                "--width/--height {}x{} is too small (at least 8x8)",
                self.width, self.height
            ));
        }
        if self.spp == 0 || self.max_depth == 0 {
            return bad("--spp and --max-depth must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.min_overlap) {
            return bad(format!(
                "--min-overlap {} must be in [0, 1)",
                self.min_overlap
            ));
        }
        if !(0.0..=1.0).contains(&self.lighting_change) {
            return bad(format!(
                "--lighting-change {} must be in [0, 1]",
                self.lighting_change
            ));
        }
        if self.mode == Mode::Pairs && self.pairs_per_scene == 0 {
            return bad("--pairs-per-scene must be at least 1".into());
        }
        if self.mode == Mode::Sequence && self.sequence.frames < 2 {
            return bad("--sequence-frames must be at least 2".into());
        }
        let s = self.recipe.object_size_m;
        if !(s[0] > 0.0 && s[0] <= s[1]) {
            return bad(format!("--object-size-m {s:?} must be 0 < min <= max"));
        }
        self.backend().map(|_| ())
    }
}

/// Why generation stopped.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// Bad settings.
    #[error("{0}")]
    Config(String),
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] rgbd::Error),
    /// An object could not be loaded.
    #[error(transparent)]
    Object(#[from] crate::objects::LoadError),
    /// The ray caster could not be built.
    #[error(transparent)]
    Accel(#[from] accel::AccelError),
    /// Another process is writing the scene.
    #[error(
        "scene {scene} is being written by {holder} (it holds {}); skipped here, rerun when it is done",
        lock.display()
    )]
    Busy {
        /// Scene index.
        scene: u32,
        /// Who holds the lock.
        holder: String,
        /// The lock file.
        lock: PathBuf,
    },
    /// No acceptable pair was found.
    #[error(
        "scene {scene}, pair {pair}: no candidate reached overlap > {min_overlap} in {tries} tries (best {best:.3}); lower --min-overlap or check the scene"
    )]
    NoPair {
        /// Scene index.
        scene: u32,
        /// Pair index.
        pair: u32,
        /// The threshold.
        min_overlap: f64,
        /// Tries spent.
        tries: u32,
        /// Best overlap seen.
        best: f64,
    },
}

/// How one light differs in a pair's second frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightChange {
    /// Multiplier of the light's intensity.
    pub intensity_scale: f64,
    /// Multiplier per colour channel.
    pub color_scale: [f64; 3],
    /// Offset of the light's centre along x and y, metres.
    pub offset_m: [f64; 2],
}

/// One kept pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairRecord {
    /// Reference frame index.
    pub reference: u32,
    /// Source frame index.
    pub source: u32,
    /// Row-major 4x4 `ref_from_src`.
    pub gt_ref_from_src: [f64; 16],
    /// Overlap ratio (source onto reference, `rgbd::geometry::overlap`).
    pub overlap: f64,
    /// Candidates rejected before this pair.
    pub rejected: u32,
    /// Lighting change of the source frame, per light.
    pub lighting_change: Vec<LightChange>,
}

/// The record of one finished scene (`scene.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// Folder name.
    pub name: String,
    /// Index.
    pub index: u32,
    /// Split.
    pub split: String,
    /// Frames written.
    pub frames: u32,
    /// Triangles in the scene.
    pub triangles: usize,
    /// Pairs (empty in sequence mode).
    pub pairs: Vec<PairRecord>,
    /// The base lights.
    pub lights: Vec<CeilingLight>,
    /// Environment radiance.
    pub environment: [f32; 3],
    /// The objects.
    pub objects: Vec<crate::recipe::PlacedObject>,
    /// Objects skipped because they failed to load.
    pub skipped_objects: Vec<String>,
}

/// The provenance of a run with `config`: this program, [`GenerateConfig::hash`], the
/// seed and the toolkit's git revision.
pub fn provenance_of(config: &GenerateConfig) -> Provenance {
    Provenance {
        generator: Some(format!("simgen {}", env!("CARGO_PKG_VERSION"))),
        config_hash: Some(config.hash()),
        seed: Some(config.seed),
        git_revision: Some(rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into())),
    }
}

/// Counters of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunStats {
    /// Scenes finished by this run.
    pub scenes_done: u32,
    /// Scenes found finished already.
    pub scenes_skipped: u32,
    /// Frames rendered by this run.
    pub frames_rendered: u32,
    /// Candidate pairs rejected by the overlap filter.
    pub rejected_pairs: u32,
    /// Seconds spent building scenes (objects, BVH).
    pub build_s: f64,
    /// Seconds spent on depth for the overlap filter.
    pub filter_s: f64,
    /// Seconds spent rendering kept frames (colour and the saved depth).
    pub render_s: f64,
    /// Seconds spent writing files.
    pub write_s: f64,
}

/// Folder name of scene `i`.
pub fn scene_name(i: u32) -> String {
    format!("scene_{i:04}")
}

struct Frame {
    world_from_camera: Pose,
    lights: Vec<CeilingLight>,
}

/// A caster over `base` (built once per scene) plus this frame's lights.
fn lit<'a>(
    setup: &SceneSetup,
    base: &'a dyn RayCaster,
    lights: &[CeilingLight],
) -> (Scene, Layered<'a>) {
    let scene = with_lights(&setup.scene, lights);
    let (mesh, _) = light_mesh(lights);
    let overlay = accel::build(Backend::BruteForce, &mesh).expect("light quads are valid");
    (
        scene,
        Layered {
            base,
            overlay,
            overlay_offset: setup.scene.mesh.triangles.len() as u32,
        },
    )
}

fn jitter_lights(
    base: &[CeilingLight],
    strength: f64,
    half: [f64; 3],
    rng: &mut impl Rng,
) -> (Vec<CeilingLight>, Vec<LightChange>) {
    let mut out = Vec::new();
    let mut changes = Vec::new();
    for l in base {
        let mut s = |r: f64| 1.0 + strength * r * rng.random_range(-1.0..1.0);
        let change = LightChange {
            intensity_scale: s(1.0),
            color_scale: [s(0.3), s(0.3), s(0.3)],
            offset_m: [0, 1].map(|_| strength * rng.random_range(-1.0..1.0)),
        };
        let mut m = *l;
        for k in 0..3 {
            m.radiance[k] =
                (f64::from(l.radiance[k]) * change.intensity_scale * change.color_scale[k]) as f32;
        }
        for (k, h) in half.iter().take(2).enumerate() {
            let limit = h - l.size_m[k] / 2.0;
            m.centre_m[k] = (l.centre_m[k] + change.offset_m[k]).clamp(-limit, limit);
        }
        out.push(m);
        changes.push(change);
    }
    (out, changes)
}

fn frame_paths(dir: &Path, i: u32, config: &GenerateConfig) -> Vec<PathBuf> {
    let stem = format!("{i:06}");
    let mut p = vec![
        dir.join(format!("depth/{stem}.png")),
        dir.join(format!("depth_exr/{stem}.exr")),
    ];
    if config.normals {
        p.push(dir.join(format!("normal/{stem}.exr")));
    }
    if config.instances {
        p.push(dir.join(format!("instance/{stem}.png")));
    }
    // Colour last: it marks the frame done.
    p.push(dir.join(format!("color/{stem}.png")));
    p
}

/// The candidate search of a pairs-mode scene: for each pair, candidates are drawn
/// from (seed, scene, pair, attempt) until one's overlap exceeds the threshold.
fn search_pairs(
    config: &GenerateConfig,
    index: u32,
    setup: &SceneSetup,
    base: &dyn RayCaster,
    stats: &mut RunStats,
    progress: &ProgressBar,
) -> Result<(Vec<Frame>, Vec<PairRecord>), GenerateError> {
    let t0 = Instant::now();
    let k = config.intrinsics();
    let (ref_scene, ref_caster) = lit(setup, base, &setup.lights);
    let caster = SceneCaster::new(&ref_scene, &ref_caster);
    let params = rgbd::geometry::overlap::OverlapParams::default();
    let cloud = |pose: &Pose| {
        let depth = render_depth(
            &caster,
            &PinholeCamera {
                intrinsics: k,
                world_from_camera: *pose,
            },
        );
        rgbd::geometry::backproject::backproject(&depth, &k, None)
    };
    let mut frames = Vec::new();
    let mut pairs = Vec::new();
    for p in 0..config.pairs_per_scene {
        let mut best = 0.0f64;
        let mut found = None;
        for attempt in 0..config.max_tries_per_pair {
            let mut rng = ChaCha8Rng::seed_from_u64(hash64(&[
                config.seed,
                0x70616972,
                u64::from(index),
                u64::from(p),
                u64::from(attempt),
            ]));
            let (world_from_src, src_from_ref) = sample_pair(&config.pairs, &mut rng);
            let world_from_ref = world_from_src * src_from_ref;
            let gt_ref_from_src = src_from_ref.inverse();
            let overlap = rgbd::geometry::overlap::overlap_ratio(
                &cloud(&world_from_ref),
                &cloud(&world_from_src),
                &gt_ref_from_src,
                &params,
            );
            best = best.max(overlap);
            if overlap > config.min_overlap {
                let (lights, changes) = if config.lighting_change > 0.0 {
                    jitter_lights(
                        &setup.lights,
                        config.lighting_change,
                        config.recipe.outer_half_m,
                        &mut rng,
                    )
                } else {
                    (setup.lights.clone(), Vec::new())
                };
                found = Some((
                    world_from_ref,
                    world_from_src,
                    gt_ref_from_src,
                    overlap,
                    attempt,
                    lights,
                    changes,
                ));
                break;
            }
            stats.rejected_pairs += 1;
        }
        let Some((w_ref, w_src, gt, overlap, rejected, lights, changes)) = found else {
            return Err(GenerateError::NoPair {
                scene: index,
                pair: p,
                min_overlap: config.min_overlap,
                tries: config.max_tries_per_pair,
                best,
            });
        };
        frames.push(Frame {
            world_from_camera: w_ref,
            lights: setup.lights.clone(),
        });
        frames.push(Frame {
            world_from_camera: w_src,
            lights,
        });
        pairs.push(PairRecord {
            reference: 2 * p,
            source: 2 * p + 1,
            gt_ref_from_src: gt.row_major(),
            overlap,
            rejected,
            lighting_change: changes,
        });
        progress.set_message(format!(
            "scene {index}: pairs {}/{} found, {} rejected",
            p + 1,
            config.pairs_per_scene,
            stats.rejected_pairs
        ));
    }
    stats.filter_s += t0.elapsed().as_secs_f64();
    Ok((frames, pairs))
}

/// Generates scene `index` into `out/scenes/`, unless it is complete already. Returns
/// its record.
pub fn generate_scene(
    config: &GenerateConfig,
    library: &dyn ObjectLibrary,
    out: &Path,
    index: u32,
    stats: &mut RunStats,
    progress: &ProgressBar,
) -> Result<SceneRecord, GenerateError> {
    let name = scene_name(index);
    let dir = out.join("scenes").join(&name);
    let record_path = dir.join("scene.json");
    let done = |stats: &mut RunStats| -> Result<SceneRecord, GenerateError> {
        let text =
            std::fs::read_to_string(&record_path).map_err(|e| rgbd::Error::io(&record_path, e))?;
        let record: SceneRecord = serde_json::from_str(&text)
            .map_err(|e| rgbd::Error::invalid(&record_path, format!("line {}: {e}", e.line())))?;
        stats.scenes_skipped += 1;
        progress.inc(u64::from(record.frames));
        Ok(record)
    };
    let lock_path = dir.join(SCENE_LOCK);
    if record_path.exists() {
        // A writer killed between its record and removing its lock left the file.
        if lock_path.exists()
            && let Ok(lock) = rgbd::io::FileLock::try_acquire(&lock_path)?
        {
            lock.remove()?;
        }
        return done(stats);
    }
    // One writer per scene: two tasks given the same scene (a requeued task whose
    // first run still lives, overlapping shard sets) never interleave. The second one
    // skips it; the lock dies with its holder.
    let lock = match rgbd::io::FileLock::try_acquire(&lock_path)? {
        Ok(lock) => lock,
        Err(holder) => {
            return Err(GenerateError::Busy {
                scene: index,
                holder,
                lock: lock_path,
            });
        }
    };
    if record_path.exists() {
        // Finished by the holder we raced with.
        lock.remove()?;
        return done(stats);
    }
    // Under the lock, every temporary file here that is not this process's is a killed
    // writer's, whichever machine it ran on.
    remove_stale_temporaries(&dir, true, true);
    let t0 = Instant::now();
    let setup = build_scene(&config.recipe, library, config.seed, index)?;
    let base = accel::build(config.backend()?, &setup.scene.mesh)?;
    stats.build_s += t0.elapsed().as_secs_f64();
    let (frames, pairs) = match config.mode {
        Mode::Pairs => search_pairs(config, index, &setup, base.as_ref(), stats, progress)?,
        Mode::Sequence => {
            let mut rng =
                ChaCha8Rng::seed_from_u64(hash64(&[config.seed, 0x73657175, u64::from(index)]));
            let poses = sequence(&config.sequence, &mut rng);
            let frames = poses
                .into_iter()
                .map(|world_from_camera| Frame {
                    world_from_camera,
                    lights: setup.lights.clone(),
                })
                .collect();
            (frames, Vec::new())
        }
    };
    let k = config.intrinsics();
    let (w, h) = (config.width, config.height);
    for (i, frame) in frames.iter().enumerate() {
        let i = i as u32;
        let paths = frame_paths(&dir, i, config);
        if paths.iter().all(|p| p.exists()) {
            progress.inc(1);
            continue;
        }
        let t1 = Instant::now();
        let (scene, layered) = lit(&setup, base.as_ref(), &frame.lights);
        let camera = PinholeCamera {
            intrinsics: k,
            world_from_camera: frame.world_from_camera,
        };
        let settings = RenderSettings {
            spp: config.spp,
            max_depth: config.max_depth,
            rr_depth: 5,
            seed: hash64(&[config.seed, 0x72656e64, u64::from(index), u64::from(i)]),
        };
        let img = render(&scene, &layered, &camera, &settings);
        stats.render_s += t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let depth = DepthImage {
            width: w,
            height: h,
            data: img.depth.clone(),
        };
        let mut next = paths.iter();
        rgbd::image::write_depth_png(next.next().expect("depth png"), &depth, 1000.0)?;
        output::write_depth_exr(next.next().expect("depth exr"), &depth)?;
        if config.normals {
            output::write_normals_exr(next.next().expect("normals"), w, h, &img.normal)?;
        }
        if config.instances {
            output::write_instance_png(next.next().expect("instances"), w, h, &img.instance)?;
        }
        output::write_color_png(next.next().expect("colour"), w, h, &img.color)?;
        stats.write_s += t2.elapsed().as_secs_f64();
        stats.frames_rendered += 1;
        progress.inc(1);
    }
    // Scene files, then the record that marks the scene complete.
    let t3 = Instant::now();
    use rgbd::formats::simple;
    simple::write_intrinsics(&dir, &k, 1000.0)?;
    let ids: Vec<String> = (0..frames.len()).map(|i| format!("{i:06}")).collect();
    simple::write_poses(
        &dir,
        ids.iter()
            .map(String::as_str)
            .zip(frames.iter().map(|f| &f.world_from_camera)),
    )?;
    match config.mode {
        Mode::Pairs => {
            let pair_ids: Vec<(String, String)> = pairs
                .iter()
                .map(|p| (format!("{:06}", p.reference), format!("{:06}", p.source)))
                .collect();
            simple::write_pairs(&dir, pair_ids.iter().map(|(r, s)| (r.as_str(), s.as_str())))?;
        }
        Mode::Sequence => {
            let fps = config.sequence.fps;
            let traj: Vec<(f64, Pose)> = frames
                .iter()
                .enumerate()
                .map(|(i, f)| (i as f64 / fps, f.world_from_camera))
                .collect();
            rgbd::formats::tum::write_trajectory(&dir.join("groundtruth.txt"), &traj)?;
        }
    }
    let sheet_pairs: Vec<(u32, u32)> = pairs.iter().map(|p| (p.reference, p.source)).collect();
    crate::contact_sheet::write(
        &dir,
        (config.width, config.height),
        config.frames_per_scene(),
        &sheet_pairs,
    )?;
    let record = SceneRecord {
        name: name.clone(),
        index,
        split: config.split_of(index).into(),
        frames: frames.len() as u32,
        triangles: setup.scene.mesh.triangles.len(),
        pairs,
        lights: setup.lights.clone(),
        environment: setup.scene.environment,
        objects: setup.objects,
        skipped_objects: setup.skipped,
    };
    let text = serde_json::to_string_pretty(&record).expect("serialisable") + "\n";
    rgbd::io::atomic_write_bytes(&record_path, text.as_bytes())?;
    lock.remove()?;
    stats.write_s += t3.elapsed().as_secs_f64();
    stats.scenes_done += 1;
    Ok(record)
}

/// The lock file of a scene being written (`scenes/<name>/.simgen.lock`, removed when
/// the scene is complete).
pub const SCENE_LOCK: &str = ".simgen.lock";

/// The lock file that serialises the dataset's shared files (`simgen.json`,
/// `manifest.json`, `splits/`) between shards; empty, and removed once the dataset is
/// complete.
pub const DATASET_LOCK: &str = ".simgen-dataset.lock";

/// Whether a temporary file of `rgbd::io::atomic_write` (`NAME.<pid>.tmp`) is another
/// process's: any other process's when `others_are_dead` (the caller holds the lock of
/// everything written there), else one that is gone from this machine's `/proc`
/// (unknown when `/proc` is not there: then it is kept).
fn is_stale_temporary(path: &Path, others_are_dead: bool) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let Some(stem) = name.strip_suffix(".tmp") else {
        return false;
    };
    let Some(pid) = stem.rsplit('.').next().and_then(|p| p.parse::<u32>().ok()) else {
        return false;
    };
    pid != std::process::id()
        && (others_are_dead
            || (Path::new("/proc").is_dir() && !Path::new(&format!("/proc/{pid}")).exists()))
}

/// Removes the temporary files killed runs left under `dir` (recursively when `deep`;
/// `others_are_dead` as for [`is_stale_temporary`]).
fn remove_stale_temporaries(dir: &Path, deep: bool, others_are_dead: bool) {
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                if deep {
                    stack.push(p);
                }
            } else if is_stale_temporary(&p, others_are_dead) {
                let _ = std::fs::remove_file(&p);
            }
        }
    }
}

/// The top-level `simgen.json`: refuses to mix configs in one folder.
pub fn claim_output(out: &Path, config: &GenerateConfig) -> Result<(), GenerateError> {
    // Shards claim the folder and write its manifest one at a time; under that lock,
    // the temporaries of the shared files are killed writers'.
    let _lock = rgbd::io::FileLock::acquire(&out.join(DATASET_LOCK))?;
    remove_stale_temporaries(out, false, true);
    remove_stale_temporaries(&out.join("splits"), false, true);
    let path = out.join("simgen.json");
    let json = serde_json::json!({
        "config_hash": config.hash(),
        "config": config,
    });
    let text = serde_json::to_string_pretty(&json).expect("serialisable") + "\n";
    if path.exists() {
        let existing = std::fs::read_to_string(&path).map_err(|e| rgbd::Error::io(&path, e))?;
        if existing != text {
            let old: serde_json::Value = serde_json::from_str(&existing).unwrap_or_default();
            return Err(GenerateError::Config(format!(
                "{} holds a dataset made with another configuration (hash {}, this run {}); use the same arguments to resume, or another --out",
                out.display(),
                old["config_hash"].as_str().unwrap_or("?"),
                config.hash()
            )));
        }
        return Ok(());
    }
    rgbd::io::atomic_write_bytes(&path, text.as_bytes())?;
    Ok(())
}

/// Rebuilds `manifest.json` and the split files from the finished scenes found in
/// `out`; returns whether every scene is there.
pub fn write_manifest(out: &Path, config: &GenerateConfig) -> Result<bool, GenerateError> {
    // The last shard to write reads every other shard's finished scenes.
    let lock = rgbd::io::FileLock::acquire(&out.join(DATASET_LOCK))?;
    let mut scenes = Vec::new();
    let mut missing = Vec::new();
    for i in 0..config.scenes {
        let path = out.join("scenes").join(scene_name(i)).join("scene.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let r: SceneRecord = serde_json::from_str(&text)
                    .map_err(|e| rgbd::Error::invalid(&path, format!("line {}: {e}", e.line())))?;
                scenes.push(r);
            }
            Err(_) => missing.push(scene_name(i)),
        }
    }
    let complete = missing.is_empty();
    let summary: Vec<serde_json::Value> = scenes
        .iter()
        .map(|s| {
            serde_json::json!({
                "name": s.name, "split": s.split, "frames": s.frames, "triangles": s.triangles,
                "objects": s.objects.len(), "skipped_objects": s.skipped_objects.len(),
                "pairs": s.pairs,
            })
        })
        .collect();
    let manifest = serde_json::json!({
        "format": "sim-rgbd-native/1",
        "complete": complete,
        "missing_scenes": missing,
        "provenance": provenance_of(config),
        "intrinsics": config.intrinsics(),
        "mode": config.mode,
        "depth_png_units_per_m": 1000,
        "scenes": summary,
    });
    let text = serde_json::to_string_pretty(&manifest).expect("serialisable") + "\n";
    for split in ["train", "val"] {
        let names: String = scenes
            .iter()
            .filter(|s| s.split == split)
            .map(|s| format!("scenes/{}\n", s.name))
            .collect();
        rgbd::io::atomic_write_bytes(&out.join(format!("splits/{split}.txt")), names.as_bytes())?;
    }
    rgbd::io::atomic_write_bytes(&out.join("manifest.json"), text.as_bytes())?;
    if complete {
        // A complete dataset is never written again (every later run, and a writer that
        // waited on this lock, finds the same scenes): it holds no lock file, as a run
        // on one machine never did.
        lock.remove()?;
    }
    Ok(complete)
}

/// The `datasets.toml` entry of a finished dataset.
pub fn registry_entry(name: &str, out: &Path, config: &GenerateConfig) -> String {
    let p = provenance_of(config);
    let text = |v: Option<String>| v.unwrap_or_default();
    let list = |split: &str| {
        (0..config.scenes)
            .filter(|&i| config.split_of(i) == split)
            .map(|i| format!("\"scenes/{}\"", scene_name(i)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    // The registry rejects a split without scenes (`--split 100,0` has no val scenes).
    let splits = ["train", "val"]
        .iter()
        .map(|s| (s, list(s)))
        .filter(|(_, l)| !l.is_empty())
        .map(|(s, l)| format!("{s} = [{l}]"))
        .collect::<Vec<_>>()
        .join(", ");
    let root = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    format!(
        "[datasets.{name}]\nformat = \"simple\"\nroot = \"{}\"\ndescription = \"Sim-RGBD by simgen: {} scenes, {} {} per scene, {}x{} at {} spp\"\nsplits = {{ {splits} }}\n\n[datasets.{name}.provenance]\ngenerator = \"{}\"\nconfig_hash = \"{}\"\nseed = {}\ngit_revision = \"{}\"\n",
        root.display(),
        config.scenes,
        match config.mode {
            Mode::Pairs => config.pairs_per_scene,
            Mode::Sequence => config.sequence.frames,
        },
        match config.mode {
            Mode::Pairs => "pairs",
            Mode::Sequence => "frames",
        },
        config.width,
        config.height,
        config.spp,
        text(p.generator),
        text(p.config_hash),
        p.seed.unwrap_or(config.seed),
        text(p.git_revision)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_temporaries_of_dead_processes_are_stale() {
        let dir = tempfile::tempdir().unwrap();
        let dead = dir.path().join("a.png.4000000000.tmp");
        let mine = dir.path().join(format!("b.png.{}.tmp", std::process::id()));
        let plain = dir.path().join("c.png");
        // Process 1 is alive: its file is stale only to a holder of the folder's lock.
        let alive = dir.path().join("d.png.1.tmp");
        for p in [&dead, &mine, &plain, &alive] {
            std::fs::write(p, b"x").unwrap();
        }
        if Path::new("/proc").is_dir() {
            assert!(is_stale_temporary(&dead, false));
            assert!(!is_stale_temporary(&alive, false));
        }
        assert!(is_stale_temporary(&alive, true));
        for others_are_dead in [false, true] {
            assert!(!is_stale_temporary(&mine, others_are_dead));
            assert!(!is_stale_temporary(&plain, others_are_dead));
        }
        remove_stale_temporaries(dir.path(), false, false);
        assert!(mine.exists() && plain.exists() && alive.exists());
        remove_stale_temporaries(dir.path(), false, true);
        assert!(mine.exists() && plain.exists() && !alive.exists());
    }

    #[test]
    fn registry_entries_parse_even_with_an_empty_split() {
        let dir = tempfile::tempdir().unwrap();
        for split in [[60, 30], [1, 0]] {
            let c = GenerateConfig {
                scenes: 2,
                split,
                ..GenerateConfig::default()
            };
            let text = registry_entry("sim", dir.path(), &c);
            let registry =
                rgbd::Registry::parse(&dir.path().join("datasets.toml"), &text, &|_| None)
                    .unwrap_or_else(|e| panic!("{split:?}: {e}\n{text}"));
            let entry = registry.get("sim").unwrap();
            assert_eq!(
                entry.scenes(Some("train")).unwrap().len(),
                2 * split[0] as usize / (split[0] + split[1]) as usize
            );
        }
    }

    #[test]
    fn splits_follow_the_proportions_and_configs_hash_stably() {
        let c = GenerateConfig::default();
        assert_eq!((0..90).filter(|&i| c.split_of(i) == "train").count(), 60);
        let small = GenerateConfig {
            scenes: 2,
            ..GenerateConfig::default()
        };
        assert_eq!((small.split_of(0), small.split_of(1)), ("train", "val"));
        assert_eq!(c.hash(), GenerateConfig::default().hash());
        assert_ne!(c.hash(), small.hash());
        assert!(
            GenerateConfig {
                min_overlap: 1.5,
                ..GenerateConfig::default()
            }
            .validate()
            .is_err()
        );
    }
}
