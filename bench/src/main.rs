//! The `bench` command line.
//!
//! `bench --dataset NAME --setting 20 --split 3dpsnr --methods icp,fpfh --out DIR` runs
//! the three stages (run, eval, report); `bench run|eval|report ...` runs one;
//! `bench datasets list|check` inspects the registry.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use bench::job::{JobConfig, ProtocolKind, Stages};
use bench::metrics::psnr3d::PsnrConvention;
use bench::splits::SplitKind;
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::ProgressBar;
use rgbd::Registry;
use rgbd::cli::{at_least, positive_finite};
use rgbd::progress::Progress;

/// Benchmark RGB-D registration methods on dataset pairs, and inspect datasets.
#[derive(Parser, Debug)]
#[command(name = "bench", version, about, subcommand_negates_reqs = true)]
struct Cli {
    /// Dataset registry (default: $F2M_DATASETS, else the nearest datasets.toml in this
    /// folder or above, else the toolkit's own).
    #[arg(long, global = true, value_name = "FILE")]
    datasets: Option<PathBuf>,

    #[command(subcommand)]
    command: Option<Command>,

    #[command(flatten)]
    job: Option<JobArgs>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Inspect the datasets of the registry.
    #[command(subcommand)]
    Datasets(DatasetsCommand),
    /// Stage 1: run the methods on the pairs (resumable).
    Run(JobArgs),
    /// Stage 2: per-pair errors and split summaries from the estimates.
    Eval(JobArgs),
    /// Stage 3: tables, plots and SETUP.md from the summaries.
    Report(JobArgs),
    /// Write the pairs' 128x128 frames and a pair list (with ground truth) in the
    /// external methods' input format, for other programs and reference scripts.
    Export(JobArgs),
}

#[derive(Subcommand, Debug)]
enum DatasetsCommand {
    /// List the registered datasets, with their format, root and whether it exists.
    List,
    /// Load every frame of a dataset, validate it and print a summary table.
    /// Exits non-zero when any frame fails a check.
    Check {
        /// Dataset name, as in the registry.
        name: String,
        /// Only this split (default: every split).
        #[arg(long)]
        split: Option<String>,
    },
    /// Estimate a dataset's colour camera from its images (colour stored unregistered
    /// to depth, as 7-Scenes): aligns depth edges with colour edges over evenly spaced
    /// frames of its first sequence and prints the registry's `color_camera` line.
    CalibrateColor {
        /// Dataset name, as in the registry.
        name: String,
        /// Frames to use, evenly spaced over the sequence.
        #[arg(long, default_value_t = 10, value_parser = at_least::<1>)]
        frames: usize,
    },
}

/// `--protocol`, as the command line names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ProtocolArg {
    /// UR&R's test protocol: frames[::S], consecutive pairs, last pair dropped.
    Strided,
    /// Every (i, i+S), for every k-th i (--every).
    All,
    /// The pairs the dataset lists itself (pairs.txt).
    Defined,
}

impl From<ProtocolArg> for ProtocolKind {
    fn from(p: ProtocolArg) -> Self {
        match p {
            ProtocolArg::Strided => ProtocolKind::Strided,
            ProtocolArg::All => ProtocolKind::All,
            ProtocolArg::Defined => ProtocolKind::Defined,
        }
    }
}

#[derive(Args, Debug, Clone)]
struct JobArgs {
    /// Take what the job measures from FILE (a report's bench.json, or the same fields
    /// by hand); only --out and --shard may be given beside it.
    #[arg(long, value_name = "FILE", conflicts_with_all = [
        "dataset", "dataset_split", "setting", "protocol", "every", "split", "methods",
        "external", "external_worker", "timeout_s", "psnr_convention", "limit", "device",
    ])]
    config: Option<PathBuf>,
    /// Dataset name, as in the registry.
    #[arg(long, required_unless_present = "config")]
    dataset: Option<String>,
    /// Dataset split to draw pairs from (default: every split).
    #[arg(long)]
    dataset_split: Option<String>,
    /// Frame spacing S of the pairs: 20 and/or 50 (UR&R's two settings).
    #[arg(long, value_delimiter = ',', default_value = "20", value_parser = at_least::<1>)]
    setting: Vec<usize>,
    /// Pair protocol.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Strided)]
    protocol: ProtocolArg,
    /// With --protocol all: take every k-th start frame.
    #[arg(long, default_value_t = 1, value_parser = at_least::<1>)]
    every: usize,
    /// Analysis splits to tabulate.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = SplitKind::ALL.to_vec())]
    split: Vec<SplitKind>,
    /// Methods: identity, oracle, icp, fpfh, fpfh-svd, sift, and trained checkpoints as
    /// f2m:CKPT_DIR (`f2m train`); METHOD+icp refines any of them, or an --external or
    /// --external-worker by its name, with fpfh's ICP (e.g. f2m:CKPT+icp).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "identity,oracle,icp,fpfh,sift"
    )]
    methods: Vec<String>,
    /// An external method, NAME=COMMAND, started once per pair with the pair-list and
    /// output paths appended (repeatable; see `bench::external`).
    #[arg(long, value_name = "NAME=COMMAND")]
    external: Vec<String>,
    /// An external worker program, NAME=COMMAND, started once per bench thread: it reads
    /// one pair line at a time on stdin and answers each with one line on stdout
    /// (repeatable; see `bench::external`).
    #[arg(long, value_name = "NAME=COMMAND")]
    external_worker: Vec<String>,
    /// Per-pair timeout of every method, seconds: a pair past it is recorded as failed
    /// and the run goes on (see `bench::watchdog`).
    #[arg(long, default_value_t = 120.0, value_parser = positive_finite)]
    timeout_s: f64,
    /// 3D-PSNR convention (METHOD-SOURCES.md §8; D is recommended).
    #[arg(long, value_enum, default_value_t = PsnrConvention::D)]
    psnr_convention: PsnrConvention,
    /// Only the first N pairs of each setting (smoke runs).
    #[arg(long, value_parser = at_least::<1>)]
    limit: Option<usize>,
    /// Device of the checkpoints (f2m:CKPT_DIR): auto (CUDA when present, else the CPU),
    /// cpu, cuda or cuda:N.
    #[arg(long, value_name = "DEVICE")]
    device: Option<registration::methods::DeviceChoice>,
    /// `bench run` only: the pairs of shard I of N (pair k is shard k mod N + 1) into
    /// the shard's own files under runs/; `bench eval` merges the shards. `auto` reads
    /// the shard from a Slurm array task (--array=0-(N-1)), `auto/N` also from a
    /// resubmitted subset or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX).
    #[arg(long, value_name = "I/N|auto|auto/N")]
    shard: Option<rgbd::shard::ShardArg>,
    /// Report folder (e.g. reports/NAME).
    #[arg(long)]
    out: PathBuf,
}

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    registration::process::keep_freed_memory();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .format_timestamp(None)
        .init();
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cli: Cli) -> Result<ExitCode> {
    let registry = Registry::open(cli.datasets.as_deref())?;
    match (cli.command, cli.job) {
        (Some(Command::Datasets(DatasetsCommand::List)), _) => list(&registry),
        (Some(Command::Datasets(DatasetsCommand::Check { name, split })), _) => {
            check(&registry, &name, split.as_deref())
        }
        (Some(Command::Datasets(DatasetsCommand::CalibrateColor { name, frames })), _) => {
            calibrate_color(&registry, &name, frames)
        }
        (Some(Command::Run(job)), _) => bench_job(&registry, &job, Stages::Run),
        (Some(Command::Eval(job)), _) => bench_job(&registry, &job, Stages::Eval),
        (Some(Command::Report(job)), _) => bench_job(&registry, &job, Stages::Report),
        (Some(Command::Export(job)), _) => bench_job(&registry, &job, Stages::Export),
        (None, Some(job)) => bench_job(&registry, &job, Stages::All),
        (None, None) => {
            bail!("nothing to do: give --dataset ... --out ..., or a subcommand (see --help)")
        }
    }
}

/// A progress bar (a line every so often in logs) over `len` `unit`.
fn bar(len: usize, what: &str, unit: &str) -> ProgressBar {
    rgbd::progress::bar(
        len as u64,
        &format!(
            "{{spinner}} {what} {{msg}} [{{bar:30}}] {{pos}}/{{len}} ({{per_sec}}, eta {{eta}})"
        ),
        &format!("bench {what}"),
        unit,
    )
}

/// A job's progress on the command line: a bar per stage, cleared when it is full or
/// the next stage begins.
#[derive(Default)]
struct Bars(Mutex<Option<ProgressBar>>);

impl Bars {
    fn clear(&self) {
        if let Some(b) = self.0.lock().expect("not poisoned").take() {
            b.finish_and_clear();
        }
    }
}

impl Progress for Bars {
    fn stage(&self, what: &str, unit: &str, len: u64) {
        self.clear();
        *self.0.lock().expect("not poisoned") = Some(bar(len as usize, what, unit));
    }

    fn advance(&self, n: u64) {
        let mut current = self.0.lock().expect("not poisoned");
        if let Some(b) = current.as_ref() {
            b.inc(n);
            if b.length().is_some_and(|len| b.position() >= len) {
                b.finish_and_clear();
                *current = None;
            }
        }
    }

    fn status(&self, message: &str) {
        if let Some(b) = self.0.lock().expect("not poisoned").as_ref() {
            b.set_message(message.to_string());
        }
    }

    fn note(&self, line: &str) {
        match self.0.lock().expect("not poisoned").as_ref() {
            Some(b) => b.suspend(|| println!("{line}")),
            None => println!("{line}"),
        }
    }
}

/// The job's configuration: `--config FILE`, or the flags.
fn job_config(job: &JobArgs) -> Result<JobConfig> {
    if let Some(path) = &job.config {
        return Ok(JobConfig::load(path)?);
    }
    Ok(JobConfig {
        dataset: job.dataset.clone().context("--dataset NAME is required")?,
        dataset_split: job.dataset_split.clone(),
        settings: job.setting.clone(),
        protocol: job.protocol.into(),
        every: job.every,
        splits: job.split.clone(),
        methods: job.methods.clone(),
        externals: job.external.clone(),
        external_workers: job.external_worker.clone(),
        timeout_s: job.timeout_s,
        psnr_convention: job.psnr_convention,
        limit: job.limit,
        device: job.device.map(|d| d.to_string()),
    })
}

fn bench_job(registry: &Registry, job: &JobArgs, stages: Stages) -> Result<ExitCode> {
    let config = job_config(job)?;
    if job.shard.is_some() && stages != Stages::Run {
        bail!(
            "--shard is for `bench run` only: run the shards with `bench run ... --shard I/N`, then `bench eval` and `bench report` once (eval merges the shards)"
        );
    }
    let env = |k: &str| std::env::var(k).ok();
    let shard = rgbd::shard::resolve(job.shard, &env)?;
    if stages == Stages::Run
        && let Some(warning) = rgbd::shard::unsharded_array_warning(job.shard, &env, "every pair")
    {
        log::warn!("{warning}");
    }
    let command = rgbd::provenance::shell_words(&std::env::args().collect::<Vec<_>>());
    let bars = Bars::default();
    let done = bench::job::run(registry, &config, &job.out, stages, shard, command, &bars);
    bars.clear();
    done.with_context(|| format!("dataset {}", config.dataset))?;
    Ok(ExitCode::SUCCESS)
}

fn list(registry: &Registry) -> Result<ExitCode> {
    println!("registry: {}", registry.path.display());
    println!("| name | format | splits | root | found |");
    println!("|---|---|---|---|---|");
    for d in registry.datasets.values() {
        println!(
            "| {} | {} | {} | {} | {} |",
            d.name,
            d.format.name(),
            d.split_names().join(", "),
            d.root.display(),
            if d.root.is_dir() { "yes" } else { "no" }
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn calibrate_color(registry: &Registry, name: &str, frames: usize) -> Result<ExitCode> {
    let entry = registry.get(name)?;
    let mut sequence = entry
        .sequences(None)
        .with_context(|| format!("opening dataset {name}"))?
        .into_iter()
        .next()
        .with_context(|| format!("dataset {name} has no sequence"))?;
    // Colour as stored: a registry colour camera would already have moved it.
    if entry.color_camera.is_some() {
        log::info!("{name}: ignoring its registered color_camera to fit from the stored colour");
    }
    sequence.color_registration = rgbd::sequence::ColorRegistration::SameSize;
    let n = frames.clamp(1, sequence.len());
    let loaded = (0..n)
        .map(|k| sequence.load(k * sequence.len() / n))
        .collect::<rgbd::Result<Vec<_>>>()?;
    let depth_k = sequence.intrinsics;
    let Some(fit) = rgbd::color_camera::estimate(&loaded) else {
        bail!("{name}: too few occluding depth edges in {n} frames to align colour with");
    };
    let c = fit.camera;
    println!(
        "{name}, sequence {}: {} frames, {} depth-edge pixels",
        sequence.name, fit.frames, fit.edge_pixels
    );
    println!(
        "mean distance from depth edges to colour edges: {:.2} px as stored (registered), {:.2} px with the fitted colour camera",
        fit.registered_score_px, fit.score_px
    );
    println!(
        "colour camera: fx {:.2} fy {:.2} cx {:.2} cy {:.2} (depth: fx {:.2} fy {:.2} cx {:.2} cy {:.2}), colour from depth {:?} m",
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        depth_k.fx,
        depth_k.fy,
        depth_k.cx,
        depth_k.cy,
        c.color_from_depth_translation_m
    );
    if fit.is_misregistered(&depth_k, 2.0) {
        println!("colour is not registered to depth; add to [datasets.{name}]:");
        println!(
            "color_camera = {{ fx = {:.2}, fy = {:.2}, cx = {:.2}, cy = {:.2}, color_from_depth_translation_m = [{:.4}, {:.4}, {:.4}] }}",
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            c.color_from_depth_translation_m[0],
            c.color_from_depth_translation_m[1],
            c.color_from_depth_translation_m[2]
        );
    } else {
        println!("colour looks registered to depth already: nothing to add");
    }
    Ok(ExitCode::SUCCESS)
}

fn check(registry: &Registry, name: &str, split: Option<&str>) -> Result<ExitCode> {
    let entry = registry.get(name)?;
    let sequences = entry
        .sequences(split)
        .with_context(|| format!("opening dataset {name}"))?;
    let total: usize = sequences.iter().map(|s| s.len()).sum();
    log::info!(
        "{name}: {} sequence(s), {total} frames, from {}",
        sequences.len(),
        entry.root.display()
    );
    let pb = bar(total, "checking", "frames");
    let mut reports = Vec::new();
    for seq in &sequences {
        pb.set_message(seq.name.clone());
        reports.push(bench::inspect::check_sequence(seq, &|| pb.inc(1)));
    }
    pb.finish_and_clear();
    print!("{}", bench::inspect::format_table(&reports));
    let mut clean = true;
    for r in &reports {
        for n in &r.notes {
            println!("note: {}: {n}", r.name);
        }
        for p in &r.problems {
            println!("problem: {}: {p}", r.name);
            clean = false;
        }
    }
    if clean {
        println!("{name}: all {total} frames passed");
        Ok(ExitCode::SUCCESS)
    } else {
        let bad: usize = reports.iter().map(|r| r.problems.len()).sum();
        println!("{name}: {bad} of {total} frames failed");
        Ok(ExitCode::FAILURE)
    }
}

#[cfg(test)]
mod flag_audit {
    use clap::CommandFactory;
    use rgbd::cli::{HOSTILE_VALUES, audit_numeric_flags, probe_parser};

    #[test]
    fn every_number_flag_refuses_values_out_of_its_range_when_parsed() {
        let audit = audit_numeric_flags(&super::Cli::command(), &[]);
        assert!(audit.problems.is_empty(), "{}", audit.problems.join("\n"));
        // --setting, --every, --timeout-s, --limit in each of the five job commands.
        assert!(audit.numeric.len() >= 21, "{:?}", audit.numeric);
    }

    #[test]
    fn no_flag_value_reaches_a_panic_in_the_parser() {
        let probe = probe_parser(&super::Cli::command());
        assert!(probe.problems.is_empty(), "{}", probe.problems.join("\n"));
        assert!(probe.commands.len() >= 5, "{:?}", probe.commands);
        assert!(
            probe.runs >= 80 * HOSTILE_VALUES.len(),
            "bench: {} runs",
            probe.runs
        );
    }
}
