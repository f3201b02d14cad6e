//! `simgen`: generate Sim-RGBD (`simgen --scenes 90 --out DIR`), or export a generated
//! dataset to other layouts (`simgen export`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use simgen::export::layouts::{ExportOptions, Layout, export};
use simgen::generate::{
    GenerateConfig, Mode, RunStats, claim_output, generate_scene, registry_entry, write_manifest,
};
use simgen::objects::{
    FileLibrary, ObjectLibrary, gltf_files, obj, procedural::ProceduralLibrary, shapenet,
};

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
    #[arg(long, default_value_t = 0.3)]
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
    /// Number of scenes.
    #[arg(long, default_value_t = 90)]
    scenes: u32,
    /// Kept pairs per scene (pairs mode).
    #[arg(long, default_value_t = 400)]
    pairs_per_scene: u32,
    /// Objects per scene.
    #[arg(long, default_value_t = 400)]
    objects: u32,
    /// Train,validation proportions.
    #[arg(long, default_value = "60,30", value_parser = parse_pair_u32)]
    split: [u32; 2],
    /// Image width.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Samples per pixel (the paper's renderer used adaptive sampling up to 1024 plus a denoiser).
    #[arg(long, default_value_t = 16)]
    spp: u32,
    /// Maximum path vertices (Mitsuba's max_depth).
    #[arg(long, default_value_t = 6)]
    max_depth: u32,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Object source: procedural, procedural:chair,table,..., shapenet:PATH[:SYNSET,...], obj:PATH, gltf:PATH.
    #[arg(long, default_value = "procedural")]
    objects_from: String,
    /// Pairs (the paper's Sim-RGBD) or smooth sequences.
    #[arg(long, value_enum, default_value_t = Mode::Pairs)]
    mode: Mode,
    /// Frames per sequence (sequence mode).
    #[arg(long, default_value_t = 200)]
    sequence_frames: u32,
    /// Camera speed in sequence mode, m/s (at 30 frames per second).
    #[arg(long, default_value_t = 0.3)]
    sequence_speed: f64,
    /// Keep a pair when its overlap exceeds this.
    #[arg(long, default_value_t = 0.3)]
    min_overlap: f64,
    /// Lighting change between a pair's frames, 0 (none) to 1 (strong).
    #[arg(long, default_value_t = 0.3)]
    lighting_change: f64,
    /// Range of an object's longest side, metres.
    #[arg(long, default_value = "0.3,1.2", value_parser = parse_pair_f64)]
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
    /// Only the scenes of shard I of N (by scene index), e.g. 1/2.
    #[arg(long, value_parser = parse_shard)]
    shard: Option<(u32, u32)>,
    /// Ray-casting backend.
    #[arg(long, default_value = "embree", value_parser = ["embree", "obvhs"])]
    backend: String,
    /// Print the plan and the estimated time, generate nothing.
    #[arg(long)]
    dry_run: bool,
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

fn parse_pair_u32(s: &str) -> Result<[u32; 2], String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|x| x.trim().parse().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    <[u32; 2]>::try_from(v).map_err(|_| "expected two numbers, e.g. 60,30".into())
}

fn parse_pair_f64(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    <[f64; 2]>::try_from(v).map_err(|_| "expected two numbers, e.g. 0.3,1.2".into())
}

fn parse_shard(s: &str) -> Result<(u32, u32), String> {
    let (i, n) = s.split_once('/').ok_or("expected I/N, e.g. 1/2")?;
    let (i, n): (u32, u32) = (
        i.parse().map_err(|e| format!("{e}"))?,
        n.parse().map_err(|e| format!("{e}"))?,
    );
    if n == 0 || i == 0 || i > n {
        return Err(format!("shard {i}/{n}: need 1 <= I <= N"));
    }
    Ok((i, n))
}

fn library(spec: &str) -> Result<Box<dyn ObjectLibrary>> {
    let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
    Ok(match kind {
        "procedural" if rest.is_empty() => Box::new(ProceduralLibrary::new()),
        "procedural" => {
            let names: Vec<String> = rest.split(',').map(str::to_string).collect();
            Box::new(ProceduralLibrary::with_categories(&names).map_err(anyhow::Error::msg)?)
        }
        "shapenet" => {
            // shapenet:PATH or shapenet:PATH:SYNSET,SYNSET
            let (path, synsets) = match rest.rsplit_once(':') {
                Some((p, s)) if !s.contains('/') && !Path::new(rest).exists() => {
                    (p, s.split(',').map(str::to_string).collect::<Vec<_>>())
                }
                _ => (rest, Vec::new()),
            };
            Box::new(shapenet::library(Path::new(path), &synsets)?)
        }
        "obj" => {
            let files = obj::find_obj_files(Path::new(rest))?;
            Box::new(
                FileLibrary::new(&format!("obj {rest}"), files, obj::load_plain)
                    .map_err(anyhow::Error::msg)?,
            )
        }
        "gltf" => {
            let files = gltf_files::find_files(Path::new(rest))?;
            Box::new(
                FileLibrary::new(&format!("gltf {rest}"), files, gltf_files::load)
                    .map_err(anyhow::Error::msg)?,
            )
        }
        other => bail!(
            "--objects-from {other:?}: expected procedural, shapenet:PATH, obj:PATH or gltf:PATH"
        ),
    })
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
        backend: a.backend.clone(),
        ..GenerateConfig::default()
    };
    c.recipe.objects = a.objects;
    c.recipe.object_size_m = a.object_size_m;
    c.recipe.skip_bad_objects = !a.fail_on_bad_object;
    c.sequence.frames = a.sequence_frames;
    c.sequence.speed_m_per_s = a.sequence_speed;
    c
}

/// Renders a 48x36 image of scene 0 (after a warm-up) to measure this machine's speed, for --dry-run.
fn estimate(config: &GenerateConfig, lib: &dyn ObjectLibrary, scenes: u32) -> Result<()> {
    let t0 = Instant::now();
    let setup = simgen::recipe::build_scene(&config.recipe, lib, config.seed, 0)?;
    let scene = simgen::recipe::with_lights(&setup.scene, &setup.lights);
    let backend = if config.backend == "obvhs" {
        simgen::accel::Backend::Obvhs
    } else {
        simgen::accel::Backend::Embree
    };
    let caster = simgen::accel::build(backend, &scene.mesh)?;
    let (world_from_src, _) = simgen::poses::sample_pair(
        &config.pairs,
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1),
    );
    let camera = simgen::camera::PinholeCamera {
        intrinsics: config.intrinsics().resized(48, 36),
        world_from_camera: world_from_src,
    };
    let settings = simgen::integrator::RenderSettings {
        spp: config.spp,
        max_depth: config.max_depth,
        rr_depth: 5,
        seed: 0,
    };
    // A first render prepares the per-material tables and the path tracer's BVH
    // (once per scene in a real run).
    let warm = simgen::camera::PinholeCamera {
        intrinsics: config.intrinsics().resized(8, 6),
        ..camera
    };
    simgen::integrator::render(&scene, caster.as_ref(), &warm, &settings);
    // Per-scene setup: objects, the BVHs (Embree builds its fast path-tracing scene on
    // the first render) and the material tables.
    let build_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    simgen::integrator::render(&scene, caster.as_ref(), &camera, &settings);
    let samples_per_s = f64::from(48 * 36 * config.spp) / t1.elapsed().as_secs_f64();
    let frames = f64::from(scenes) * f64::from(config.frames_per_scene());
    let pixels = f64::from(config.width * config.height);
    let render_s = frames * pixels * f64::from(config.spp) / samples_per_s;
    // The overlap filter casts two depth images per candidate; about 1.5 candidates per kept pair.
    let filter_s = if config.mode == Mode::Pairs {
        frames * 1.5 * pixels / 5e6
    } else {
        0.0
    };
    let total = render_s + filter_s + build_s * f64::from(scenes);
    println!(
        "scene 0: {} triangles, {} objects, {} lights; built in {build_s:.2} s",
        scene.mesh.triangles.len(),
        setup.objects.len(),
        setup.lights.len()
    );
    println!("measured {:.2} Msamples/s here", samples_per_s / 1e6);
    println!(
        "estimate: {:.1} h in all ({:.1} h colour, {:.1} h depth filter, {:.2} h scene builds); {:.2} s per frame",
        total / 3600.0,
        render_s / 3600.0,
        filter_s / 3600.0,
        build_s * f64::from(scenes) / 3600.0,
        total / frames.max(1.0)
    );
    Ok(())
}

fn run_generate(a: GenerateArgs) -> Result<()> {
    let out = a
        .out
        .clone()
        .context("--out DIR is required (where the dataset goes)")?;
    let config = config_of(&a);
    config.validate()?;
    let lib = library(&a.objects_from)?;
    let (shard, shards) = a.shard.unwrap_or((1, 1));
    let mine: Vec<u32> = (0..config.scenes)
        .filter(|i| i % shards == shard - 1)
        .collect();
    println!(
        "simgen: {} scenes ({} in shard {shard}/{shards}), {} {} each, {} objects from {}, {}x{} at {} spp, max depth {}, seed {}",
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
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    claim_output(&out, &config)?;
    let total = mine.len() as u64 * u64::from(config.frames_per_scene());
    let progress = ProgressBar::new(total);
    progress.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} frames, ETA {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let mut stats = RunStats::default();
    let t0 = Instant::now();
    for &i in &mine {
        progress.set_message(format!("scene {i}"));
        let r = generate_scene(&config, lib.as_ref(), &out, i, &mut stats, &progress)?;
        let line = format!(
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
        );
        // Printed around the bar, and also when stdout is not a terminal (logs).
        progress.suspend(|| println!("{line}"));
    }
    progress.finish_and_clear();
    let complete = write_manifest(&out, &config)?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "done in {secs:.1} s: {} scenes generated, {} already there; {} frames rendered ({:.2} s each), {} candidate pairs rejected",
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
    let busy = (stats.build_s + stats.filter_s + stats.render_s + stats.write_s).max(1e-9);
    println!(
        "time: scene builds {:.0} %, depth/overlap filter {:.0} %, rendering {:.0} %, writing {:.0} %",
        100.0 * stats.build_s / busy,
        100.0 * stats.filter_s / busy,
        100.0 * stats.render_s / busy,
        100.0 * stats.write_s / busy
    );
    println!(
        "dataset: {} (manifest.json, scenes/, splits/)",
        out.display()
    );
    if !complete {
        println!(
            "the dataset is not complete yet (other shards, or rerun to resume); manifest.json says complete: false"
        );
        return Ok(());
    }
    let name = a.name.clone().unwrap_or_else(|| {
        out.file_name().map_or("sim_rgbd".into(), |n| {
            n.to_string_lossy().replace(['-', '.'], "_")
        })
    });
    let entry = registry_entry(&name, &out, &config);
    if a.register {
        // An explicit registry that does not exist yet is created.
        let registry = match a.datasets.as_deref() {
            Some(path) if !path.exists() => path.to_path_buf(),
            explicit => rgbd::Registry::locate(explicit)?,
        };
        let existing = if registry.exists() {
            std::fs::read_to_string(&registry)
                .with_context(|| format!("reading {}", registry.display()))?
        } else {
            String::new()
        };
        if existing.contains(&format!("[datasets.{name}]")) {
            bail!(
                "{} already has a dataset {name:?}; pass --name",
                registry.display()
            );
        }
        let text = format!("{existing}\n{entry}");
        rgbd::io::atomic_write_bytes(&registry, text.as_bytes())?;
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
        None => run_generate(cli.generate),
    }
}
