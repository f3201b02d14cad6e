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

use render::accel::{self, RayCaster};
use render::camera::PinholeCamera;
use render::integrator::{RenderSettings, render};
use render::output;
use render::sampler::hash64;
use rgbd::formats::simple;
use rgbd::io::FileLock;
use rgbd::progress::Progress;
use rgbd::{DepthImage, Pose};
use serde::Serialize;

use crate::config::{GenerateConfig, GenerateError, Mode};
use crate::dataset::{SCENE_LOCK, claim_output, remove_stale_temporaries, write_manifest};
use crate::manifest::{DEPTH_PNG_UNITS_PER_M, PairRecord, SceneRecord, scene_name};
use crate::objects::ObjectLibrary;
use crate::pair_search::{Frame, lit, search_pairs, sequence_frames};
use crate::recipe::{SceneSetup, build_scene};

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

/// The files of frame `i` in scene folder `dir`, colour last (it marks the frame done).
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

/// Where a scene stands when a run reaches it.
enum Claim {
    /// Finished already (by an earlier run, or by the writer this one raced with).
    Done(SceneRecord),
    /// This run writes it, under the scene's lock.
    Mine(FileLock),
}

/// Takes scene folder `dir` (scene `index`) for this run, or finds it finished.
fn claim_scene(dir: &Path, index: u32) -> Result<Claim, GenerateError> {
    let record_path = dir.join("scene.json");
    let lock_path = dir.join(SCENE_LOCK);
    if record_path.exists() {
        // A writer killed between its record and removing its lock left the file.
        if lock_path.exists()
            && let Ok(lock) = FileLock::try_acquire(&lock_path)?
        {
            lock.remove()?;
        }
        return Ok(Claim::Done(SceneRecord::read(&record_path)?));
    }
    // One writer per scene: two tasks given the same scene (a requeued task whose
    // first run still lives, overlapping shard sets) never interleave. The second one
    // skips it; the lock dies with its holder.
    let lock = match FileLock::try_acquire(&lock_path)? {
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
        return Ok(Claim::Done(SceneRecord::read(&record_path)?));
    }
    // Under the lock, every temporary file here that is not this process's is a killed
    // writer's, whichever machine it ran on.
    remove_stale_temporaries(dir, true, true);
    Ok(Claim::Mine(lock))
}

/// Renders frame `i` of scene `index` and writes its files (`paths`, from
/// [`frame_paths`]; colour last).
#[allow(clippy::too_many_arguments)]
fn render_frame(
    config: &GenerateConfig,
    index: u32,
    i: u32,
    frame: &Frame,
    setup: &SceneSetup,
    base: &dyn RayCaster,
    paths: &[PathBuf],
    stats: &mut RunStats,
) -> Result<(), GenerateError> {
    let (w, h) = (config.width, config.height);
    let t1 = Instant::now();
    let (scene, layered) = lit(setup, base, &frame.lights);
    let camera = PinholeCamera {
        intrinsics: config.intrinsics(),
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
    let units = f64::from(DEPTH_PNG_UNITS_PER_M);
    rgbd::image::write_depth_png(next.next().expect("depth png"), &depth, units)?;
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
    Ok(())
}

/// The scene's files besides its frames: intrinsics, poses, pairs (pairs mode) or the
/// TUM trajectory (sequence mode), and the contact sheet.
fn write_scene_files(
    dir: &Path,
    config: &GenerateConfig,
    frames: &[Frame],
    pairs: &[PairRecord],
) -> Result<(), GenerateError> {
    simple::write_intrinsics(dir, &config.intrinsics(), f64::from(DEPTH_PNG_UNITS_PER_M))?;
    let ids: Vec<String> = (0..frames.len()).map(|i| format!("{i:06}")).collect();
    simple::write_poses(
        dir,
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
            simple::write_pairs(dir, pair_ids.iter().map(|(r, s)| (r.as_str(), s.as_str())))?;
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
        dir,
        (config.width, config.height),
        config.frames_per_scene(),
        &sheet_pairs,
    )?;
    Ok(())
}

/// Generates scene `index` into `out/scenes/`, unless it is complete already. Returns
/// its record.
pub fn generate_scene(
    config: &GenerateConfig,
    library: &dyn ObjectLibrary,
    out: &Path,
    index: u32,
    stats: &mut RunStats,
    progress: &dyn Progress,
) -> Result<SceneRecord, GenerateError> {
    let dir = out.join("scenes").join(scene_name(index));
    let lock = match claim_scene(&dir, index)? {
        Claim::Done(record) => {
            stats.scenes_skipped += 1;
            progress.advance(u64::from(record.frames));
            return Ok(record);
        }
        Claim::Mine(lock) => lock,
    };
    let t0 = Instant::now();
    let setup = build_scene(&config.recipe, library, config.seed, index)?;
    let base = accel::build(config.backend.backend(), &setup.scene.mesh)?;
    stats.build_s += t0.elapsed().as_secs_f64();
    let (frames, pairs) = match config.mode {
        Mode::Pairs => {
            let t = Instant::now();
            let found = search_pairs(
                config,
                index,
                &setup,
                base.as_ref(),
                &mut stats.rejected_pairs,
                progress,
            )?;
            stats.filter_s += t.elapsed().as_secs_f64();
            found
        }
        Mode::Sequence => (sequence_frames(config, index, &setup), Vec::new()),
    };
    for (i, frame) in frames.iter().enumerate() {
        let i = i as u32;
        let paths = frame_paths(&dir, i, config);
        if !paths.iter().all(|p| p.exists()) {
            render_frame(
                config,
                index,
                i,
                frame,
                &setup,
                base.as_ref(),
                &paths,
                stats,
            )?;
        }
        progress.advance(1);
    }
    // Scene files, then the record that marks the scene complete.
    let t3 = Instant::now();
    write_scene_files(&dir, config, &frames, &pairs)?;
    let record = SceneRecord {
        name: scene_name(index),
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
    record.write(&dir.join("scene.json"))?;
    lock.remove()?;
    stats.write_s += t3.elapsed().as_secs_f64();
    stats.scenes_done += 1;
    Ok(record)
}

/// What [`run`] did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunOutcome {
    /// The run's counters.
    pub stats: RunStats,
    /// Scenes skipped because another process was writing them.
    pub busy: u32,
    /// Whether the dataset is complete: every scene of the configuration is there
    /// (this run's, earlier runs', other shards').
    pub complete: bool,
    /// Wall time of the run, seconds.
    pub seconds: f64,
}

/// Generates the scenes `scenes` (a shard's, or all) of the dataset that `config` and
/// `library` make, in `out`: claims the folder (creating it; one configuration per
/// folder), generates each scene unless it is complete already, skipping and counting
/// a scene another process is writing, then rebuilds the manifest. `progress` counts
/// frames, and notes each finished or skipped scene.
pub fn run(
    config: &GenerateConfig,
    library: &dyn ObjectLibrary,
    out: &Path,
    scenes: &[u32],
    progress: &dyn Progress,
) -> Result<RunOutcome, GenerateError> {
    config
        .validate()
        .map_err(|error| GenerateError::Setting { file: None, error })?;
    std::fs::create_dir_all(out).map_err(|e| rgbd::Error::io(out, e))?;
    claim_output(out, config)?;
    let mut outcome = RunOutcome::default();
    let t0 = Instant::now();
    for &i in scenes {
        progress.status(&format!("scene {i}"));
        match generate_scene(config, library, out, i, &mut outcome.stats, progress) {
            Ok(r) => progress.note(&format!(
                "scene {i}: {} frames, {} pairs, {} objects{} -> {}",
                r.frames,
                r.pairs.len(),
                r.objects.len(),
                if r.skipped_objects.is_empty() {
                    String::new()
                } else {
                    format!(" ({} skipped)", r.skipped_objects.len())
                },
                out.join("scenes").join(&r.name).display()
            )),
            Err(e @ GenerateError::Busy { .. }) => {
                outcome.busy += 1;
                progress.note(&e.to_string());
            }
            Err(e) => return Err(e),
        }
    }
    outcome.complete = write_manifest(out, config)?;
    outcome.seconds = t0.elapsed().as_secs_f64();
    Ok(outcome)
}
