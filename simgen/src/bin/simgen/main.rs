//! `simgen`: generate Sim-RGBD (`simgen --scenes 90 --out DIR`), or export a generated
//! dataset to other layouts (`simgen export`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use rgbd::cli::{fraction, fraction_below_one, positive_finite, positive_range, whole_pair};
use simgen::config::{CasterBackend, GenerateConfig, Mode};
use simgen::dataset::{claim_output, registry_entry, write_manifest};
use simgen::export::layouts::{ExportOptions, Layout, export};
use simgen::manifest::Manifest;
use simgen::objects::source::ObjectSource;

mod dry_run;
mod slurm_job;

use dry_run::{estimate, measure};
use slurm_job::run_slurm;

/// Sim-RGBD generator: rooms of ShapeNet-style clutter, camera pairs filtered by overlap
/// on depth, path-traced colour, exact depth.
///
/// Defaults follow the paper (90 scenes, 400 pairs each, 400 objects, 60/30 split,
/// 640x480). The paper rendered with BlenderProc at up to 1024 adaptive samples plus a
/// denoiser; on a CPU that is weeks, so the default here is 16 spp (about 7-8 s per
/// 640x480 frame on 2 cores). Use --dry-run for the plan and the estimated time.
#[derive(Parser, Debug)]
#[command(name = "simgen", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    generate: GenerateArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Writes a finished dataset in the layouts other registration code reads
    /// (ScanNet, 3DMatch RGB-D, 3DMatch fragments with gt.log / gt.info).
    ///
    /// The ScanNet and 3DMatch RGB-D layouts need `--mode sequence` data (their loaders
    /// pair frames i and i + view_spacing of a scene); the fragment benchmark takes
    /// both modes. The export is written to OUT.partial and renamed to OUT when
    /// complete; an OUT that holds anything else is refused.
    Export(ExportArgs),
    /// Writes Slurm scripts that generate a dataset as a job array: one task per shard,
    /// a finishing job that checks the dataset is complete, and submit.sh.
    ///
    /// Give the generation's own arguments after `--`, as for a plain run, e.g.
    /// `simgen slurm --script-dir jobs/sim --tasks 90 --cpus-per-task 32 -- --scenes 90
    /// --out /shared/sim-rgbd`. Memory and the time limit come from a dry run of scene 0
    /// here unless given.
    Slurm(SlurmArgs),
}

#[derive(Args, Debug)]
struct SlurmArgs {
    /// Where the scripts (and the tasks' logs, under logs/) go.
    #[arg(long)]
    script_dir: PathBuf,
    /// Array tasks, one shard each (default: one per scene).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    tasks: Option<u32>,
    /// At most this many tasks at once (the array's %LIMIT).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_running: Option<u32>,
    /// CPUs per task (the renderer's threads).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..))]
    cpus_per_task: u32,
    /// Memory per task, MiB (default: 1.5x the peak measured on scene 0 here, plus
    /// frame buffers and 512 MiB).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    mem_mib: Option<u64>,
    /// Time limit per task, as Slurm takes it (default: 3x the estimate for the
    /// largest task, scaled from this machine's speed per core, plus 10 minutes).
    #[arg(long)]
    time: Option<String>,
    /// Partition.
    #[arg(long)]
    partition: Option<String>,
    /// Account.
    #[arg(long)]
    account: Option<String>,
    /// The simgen binary the cluster runs (default: this one).
    #[arg(long)]
    simgen: Option<PathBuf>,
    /// The generation's arguments, as for a plain run.
    #[arg(last = true, required = true, value_name = "GENERATE_ARGS")]
    generate: Vec<String>,
}

#[derive(Args, Debug)]
struct ExportArgs {
    /// The simgen output folder.
    #[arg(long)]
    from: PathBuf,
    /// The layout to write.
    #[arg(long, value_enum)]
    format: Layout,
    /// Where to write it (absent, or an empty folder).
    #[arg(long)]
    out: PathBuf,
    /// Output split folders and the simgen split each holds (ScanNet: FOLDER/scans/;
    /// 3DMatch RGB-D: the tags of 3dmatch_splits.txt). A split named twice is written
    /// once and hard-linked.
    #[arg(long, default_value = "train=train,valid=val,test=val")]
    split_folders: simgen::export::layouts::SplitFolders,
    /// 3DMatch fragments of sequence-mode scenes: a fragment every this many frames.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    fragment_every: u32,
    /// 3DMatch fragments of sequence-mode scenes: list the pairs whose overlap exceeds
    /// this (the benchmark's 0.3).
    #[arg(long, default_value_t = 0.3, value_parser = fraction_below_one)]
    min_overlap: f64,
    /// Export the finished scenes of an incomplete dataset (export.json lists the
    /// missing ones).
    #[arg(long)]
    allow_incomplete: bool,
}

#[derive(Args, Debug)]
struct GenerateArgs {
    /// Output folder (created; a rerun with the same arguments resumes).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Take the whole configuration from FILE: a dataset's simgen.json (to make the
    /// same dataset again, or resume it) or a config object of the same fields, every
    /// one given. The flags that set the configuration are refused beside it.
    #[arg(long, value_name = "FILE", conflicts_with_all = [
        "scenes", "pairs_per_scene", "objects", "split", "width", "height", "spp",
        "max_depth", "seed", "objects_from", "mode", "sequence_frames", "sequence_speed",
        "min_overlap", "lighting_change", "object_size_m", "fail_on_bad_object", "normals",
        "no_instances", "backend",
    ])]
    config: Option<PathBuf>,
    /// Number of scenes.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u32).range(1..))]
    scenes: u32,
    /// Kept pairs per scene (pairs mode).
    #[arg(long, default_value_t = 400, value_parser = clap::value_parser!(u32).range(1..))]
    pairs_per_scene: u32,
    /// Objects per scene.
    #[arg(long, default_value_t = 400, value_parser = clap::value_parser!(u32).range(1..))]
    objects: u32,
    /// Train,validation proportions.
    #[arg(long, default_value = "60,30", value_parser = whole_pair)]
    split: [u32; 2],
    /// Image width.
    #[arg(long, default_value_t = 640, value_parser = clap::value_parser!(u32).range(1..))]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 480, value_parser = clap::value_parser!(u32).range(1..))]
    height: u32,
    /// Samples per pixel (the paper's renderer used adaptive sampling up to 1024 plus a denoiser).
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..))]
    spp: u32,
    /// Maximum path vertices (Mitsuba's max_depth).
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u32).range(1..))]
    max_depth: u32,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Object source: procedural, procedural:chair,table,..., shapenet:PATH[:SYNSET,...], obj:PATH, gltf:PATH.
    #[arg(long, default_value = "procedural")]
    objects_from: ObjectSource,
    /// Pairs (the paper's Sim-RGBD) or smooth sequences.
    #[arg(long, value_enum, default_value_t = Mode::Pairs)]
    mode: Mode,
    /// Frames per sequence (sequence mode).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(2..))]
    sequence_frames: u32,
    /// Camera speed in sequence mode, m/s (at 30 frames per second).
    #[arg(long, default_value_t = 0.3, value_parser = positive_finite)]
    sequence_speed: f64,
    /// Keep a pair when its overlap exceeds this.
    #[arg(long, default_value_t = 0.3, value_parser = fraction_below_one)]
    min_overlap: f64,
    /// Lighting change between a pair's frames, 0 (none) to 1 (strong).
    #[arg(long, default_value_t = 0.3, value_parser = fraction)]
    lighting_change: f64,
    /// Range of an object's longest side, metres.
    #[arg(long, default_value = "0.3,1.2", value_parser = positive_range)]
    object_size_m: [f64; 2],
    /// A broken object file stops the run (default: skip it with a warning).
    #[arg(long)]
    fail_on_bad_object: bool,
    /// Also write camera-frame normals (EXR).
    #[arg(long)]
    normals: bool,
    /// Do not write instance-id images.
    #[arg(long)]
    no_instances: bool,
    /// Only the scenes of shard I of N (scene k is shard k mod N + 1), e.g. 1/2; `auto`
    /// reads it from a Slurm job array (SLURM_ARRAY_TASK_ID, _MIN, _MAX, _COUNT), `auto/N` also
    /// from a Kubernetes Indexed Job (JOB_COMPLETION_INDEX). Shards write into one
    /// folder; the last to finish marks it complete.
    #[arg(long, value_name = "I/N|auto|auto/N")]
    shard: Option<rgbd::shard::ShardArg>,
    /// Ray-casting backend.
    #[arg(long, default_value = "embree", value_parser = ["embree", "obvhs"])]
    backend: String,
    /// Print the plan and the estimated time, generate nothing.
    #[arg(long)]
    dry_run: bool,
    /// Generate nothing: rebuild manifest.json from the scenes the shards finished,
    /// then print (or, with --register, add) the registry entry; fails, naming the
    /// missing scenes, while any is missing. The last step of a cluster job.
    #[arg(long, conflicts_with_all = ["dry_run", "shard"])]
    finish: bool,
    /// Registry to append the finished dataset to (with --register).
    #[arg(long)]
    datasets: Option<PathBuf>,
    /// Append the finished dataset to the registry (else the entry is printed).
    #[arg(long)]
    register: bool,
    /// Registry name of the dataset (default: the output folder's name).
    #[arg(long)]
    name: Option<String>,
}

/// The run's configuration: `--config FILE`, or the flags.
fn configuration(a: &GenerateArgs) -> Result<GenerateConfig> {
    match &a.config {
        Some(path) => Ok(GenerateConfig::load(path)?),
        None => Ok(config_of(a)),
    }
}

fn config_of(a: &GenerateArgs) -> GenerateConfig {
    let mut c = GenerateConfig {
        scenes: a.scenes,
        pairs_per_scene: a.pairs_per_scene,
        split: a.split,
        width: a.width,
        height: a.height,
        spp: a.spp,
        max_depth: a.max_depth,
        seed: a.seed,
        objects_from: a.objects_from.clone(),
        mode: a.mode,
        min_overlap: a.min_overlap,
        lighting_change: a.lighting_change,
        normals: a.normals,
        instances: !a.no_instances,
        backend: if a.backend == "obvhs" {
            CasterBackend::Obvhs
        } else {
            CasterBackend::Embree
        },
        ..GenerateConfig::default()
    };
    c.recipe.objects = a.objects;
    c.recipe.object_size_m = a.object_size_m;
    c.recipe.skip_bad_objects = !a.fail_on_bad_object;
    c.sequence.frames = a.sequence_frames;
    c.sequence.speed_m_per_s = a.sequence_speed;
    c
}

fn run_generate(a: GenerateArgs) -> Result<()> {
    let out = a
        .out
        .clone()
        .context("--out DIR is required (where the dataset goes)")?;
    let config = configuration(&a)?;
    config.validate()?;
    let lib = config.objects_from.open()?;
    let env = |k: &str| std::env::var(k).ok();
    let shard = rgbd::shard::resolve(a.shard, &env)?;
    if let Some(warning) = rgbd::shard::unsharded_array_warning(a.shard, &env, "every scene") {
        log::warn!("{warning}");
    }
    let mine: Vec<u32> = (0..config.scenes)
        .filter(|&i| shard.owns(u64::from(i)))
        .collect();
    println!(
        "simgen: {} scenes ({} in shard {shard}), {} {} each, {} objects from {}, {}x{} at {} spp, max depth {}, seed {}",
        config.scenes,
        mine.len(),
        config.frames_per_scene(),
        if config.mode == Mode::Pairs {
            "frames (pairs)"
        } else {
            "frames (sequence)"
        },
        config.recipe.objects,
        lib.describe(),
        config.width,
        config.height,
        config.spp,
        config.max_depth,
        config.seed
    );
    if a.dry_run {
        println!(
            "config hash {}; would write {}",
            config.hash(),
            out.display()
        );
        return estimate(&config, lib.as_ref(), mine.len() as u32);
    }
    if a.finish {
        return finish(&a, &out, &config);
    }
    let total = mine.len() as u64 * u64::from(config.frames_per_scene());
    let progress = rgbd::progress::bar(
        total,
        "{elapsed_precise} [{bar:30}] {pos}/{len} frames, ETA {eta} {msg}",
        "simgen",
        "frames",
    );
    let outcome = simgen::generate::run(&config, lib.as_ref(), &out, &mine, &progress)?;
    progress.finish_and_clear();
    let (stats, busy, complete, secs) = (
        &outcome.stats,
        outcome.busy,
        outcome.complete,
        outcome.seconds,
    );
    println!(
        "done in {secs:.1} s: {} scenes generated, {} already there, {busy} being written by another process; {} frames rendered ({:.2} s each), {} candidate pairs rejected",
        stats.scenes_done,
        stats.scenes_skipped,
        stats.frames_rendered,
        if stats.frames_rendered > 0 {
            secs / f64::from(stats.frames_rendered)
        } else {
            0.0
        },
        stats.rejected_pairs
    );
    let worked_s = (stats.build_s + stats.filter_s + stats.render_s + stats.write_s).max(1e-9);
    println!(
        "time: scene builds {:.0} %, depth/overlap filter {:.0} %, rendering {:.0} %, writing {:.0} %",
        100.0 * stats.build_s / worked_s,
        100.0 * stats.filter_s / worked_s,
        100.0 * stats.render_s / worked_s,
        100.0 * stats.write_s / worked_s
    );
    println!(
        "dataset: {} (manifest.json, scenes/, splits/)",
        out.display()
    );
    if !complete && busy > 0 {
        // A task that left part of its shard to another writer has not done its work
        // (a Slurm task must not look COMPLETED).
        bail!(
            "{busy} scenes of this run were being written by another process and were skipped; rerun when it has ended (finished scenes are kept); manifest.json says complete: false"
        );
    }
    if !complete {
        println!(
            "the dataset is not complete yet (other shards, or rerun to resume); manifest.json says complete: false"
        );
        return Ok(());
    }
    register_or_print(&a, &out, &config)
}

/// `--finish`: rebuilds the manifest from the scenes the shards finished, then
/// registers or prints the dataset; an error names the missing scenes.
fn finish(a: &GenerateArgs, out: &Path, config: &GenerateConfig) -> Result<()> {
    if !out.join("simgen.json").is_file() {
        bail!(
            "--finish: {} holds no simgen dataset (no simgen.json); generate it first",
            out.display()
        );
    }
    claim_output(out, config)?;
    if !write_manifest(out, config)? {
        let missing = Manifest::read(&out.join("manifest.json"))?.missing_scenes;
        bail!(
            "{} is incomplete: {} of {} scenes missing ({}); rerun the tasks of their shards (scene k is shard k mod N + 1), finished scenes are kept",
            out.display(),
            missing.len(),
            config.scenes,
            missing.join(", ")
        );
    }
    println!(
        "dataset: {} is complete ({} scenes; manifest.json, scenes/, splits/)",
        out.display(),
        config.scenes
    );
    register_or_print(a, out, config)
}

/// The finished dataset's registry entry: appended to the registry with --register (an
/// identical entry there already is fine), else printed.
fn register_or_print(a: &GenerateArgs, out: &Path, config: &GenerateConfig) -> Result<()> {
    let name = a.name.clone().unwrap_or_else(|| {
        out.file_name().map_or("sim_rgbd".into(), |n| {
            n.to_string_lossy().replace(['-', '.'], "_")
        })
    });
    let entry = registry_entry(&name, out, config);
    if a.register {
        // An explicit registry that does not exist yet is created.
        let registry = match a.datasets.as_deref() {
            Some(path) if !path.exists() => path.to_path_buf(),
            explicit => rgbd::Registry::locate(explicit)?,
        };
        // Read, append, write: one process at a time (the last tasks of an array may
        // finish together).
        let mut lock_name = registry.file_name().unwrap_or_default().to_os_string();
        lock_name.push(".lock");
        let lock = rgbd::io::FileLock::acquire(&registry.with_file_name(lock_name))?;
        let existing = if registry.exists() {
            std::fs::read_to_string(&registry)
                .with_context(|| format!("reading {}", registry.display()))?
        } else {
            String::new()
        };
        if existing.contains(entry.trim()) {
            lock.remove()?;
            println!("already registered as {name} in {}", registry.display());
            return Ok(());
        }
        if existing.contains(&format!("[datasets.{name}]")) {
            lock.remove()?;
            bail!(
                "{} already has a dataset {name:?}; pass --name",
                registry.display()
            );
        }
        let text = format!("{existing}\n{entry}");
        rgbd::io::atomic_write_bytes(&registry, text.as_bytes())?;
        lock.remove()?;
        rgbd::Registry::load(&registry)
            .with_context(|| format!("{} after appending {name}", registry.display()))?;
        println!("registered as {name} in {}", registry.display());
    } else {
        println!("registry entry (append to datasets.toml, or rerun with --register):\n\n{entry}");
    }
    Ok(())
}

fn main() -> Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Export(a)) => {
            let options = ExportOptions {
                layout: a.format,
                split_folders: a.split_folders,
                fragment_every: a.fragment_every as usize,
                min_overlap: a.min_overlap,
                allow_incomplete: a.allow_incomplete,
            };
            let r = export(&a.from, &a.out, &options)?;
            if !r.missing_scenes.is_empty() {
                log::warn!(
                    "the source is incomplete; not exported: {}",
                    r.missing_scenes.join(", ")
                );
            }
            println!(
                "wrote {} scenes, {} frames{} as {:?} to {} (export.json)",
                r.scenes.len(),
                r.frames,
                if r.pairs > 0 {
                    format!(", {} pairs", r.pairs)
                } else {
                    String::new()
                },
                a.format,
                a.out.display()
            );
            Ok(())
        }
        Some(Command::Slurm(a)) => run_slurm(a),
        None => run_generate(cli.generate),
    }
}

#[cfg(test)]
mod flag_audit {
    use clap::CommandFactory;
    use rgbd::cli::{Accepts, HOSTILE_VALUES, audit_numeric_flags, probe_parser};

    #[test]
    fn every_number_flag_refuses_values_out_of_its_range_when_parsed() {
        let audit = audit_numeric_flags(
            &super::Cli::command(),
            &[
                ("--seed", Accepts::Zero),
                // A split may be empty (`--split 16,0`: no validation scenes).
                ("--split", Accepts::Zero),
                // 0 keeps every pair that overlaps at all; 0 is no lighting change.
                ("--min-overlap", Accepts::Zero),
                ("export --min-overlap", Accepts::Zero),
                ("--lighting-change", Accepts::Zero),
            ],
        );
        assert!(audit.problems.is_empty(), "{}", audit.problems.join("\n"));
        assert!(audit.numeric.len() >= 18, "{:?}", audit.numeric);
    }

    #[test]
    fn no_flag_value_reaches_a_panic_in_the_parser() {
        let probe = probe_parser(&super::Cli::command());
        assert!(probe.problems.is_empty(), "{}", probe.problems.join("\n"));
        assert!(probe.commands.len() >= 3, "{:?}", probe.commands);
        assert!(
            probe.runs >= 35 * HOSTILE_VALUES.len(),
            "simgen: {} runs",
            probe.runs
        );
    }
}
