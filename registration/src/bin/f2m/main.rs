//! The `f2m` command line.
//!
//! `f2m train --stage warmup --dataset NAME --out CKPT_DIR` trains the registration
//! model on a Sim-RGBD dataset with ground-truth correspondences (resumable: rerun the
//! same command); `f2m register --checkpoint CKPT_DIR --dataset NAME --ref ID --src ID`
//! registers two frames with a checkpoint and prints `ref_from_src`; `f2m serve
//! --checkpoint CKPT_DIR` registers pair after pair for another program, as a worker of
//! bench's external-method protocol (`bench --external-worker`).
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
//!
//! `f2m doctor [--device DEVICE]` prints the libtorch release the binary links, whether
//! CUDA and cuDNN are available, and the device chosen.

mod doctor;
mod optimize;
mod register;
mod serve;
mod train;
mod unsupervised;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use anyhow::Result;
use clap::{Parser, Subcommand};
use rgbd::Registry;

use doctor::{DoctorArgs, run_doctor};
use optimize::{OptimizeArgs, run_optimize};
use register::{RegisterArgs, run_register};
use serve::{ServeArgs, run_serve};
use train::{TrainArgs, run_train};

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
    /// Register pairs read from standard input with a checkpoint, one answer line per
    /// pair on standard output (bench's external worker protocol).
    Serve(ServeArgs),
    /// Refine the keyframe poses of a sequence against a neural implicit field.
    OptimizePoses(OptimizeArgs),
    /// Print the libtorch this binary links, what it finds (CUDA, cuDNN, threads) and the
    /// device `--device` resolves to.
    Doctor(DoctorArgs),
}

fn main() -> ExitCode {
    registration::process::keep_freed_memory();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Train(args) => run_train(cli.datasets.as_deref(), args),
        Command::Register(args) => run_register(cli.datasets.as_deref(), args),
        Command::Serve(args) => run_serve(args),
        Command::OptimizePoses(args) => run_optimize(cli.datasets.as_deref(), args),
        Command::Doctor(args) => run_doctor(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The sequence `name` of registry dataset `dataset` (its first when `None`).
pub(crate) fn open_sequence(
    datasets: Option<&Path>,
    dataset: &str,
    name: Option<&str>,
) -> Result<rgbd::Sequence> {
    let registry = Registry::open(datasets)?;
    Ok(registration::pose_refinement::open_sequence(&registry, dataset, name)?.0)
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

    #[test]
    fn no_flag_value_reaches_a_panic_in_the_parser() {
        let probe = probe_parser(&super::Cli::command());
        assert!(probe.problems.is_empty(), "{}", probe.problems.join("\n"));
        assert!(probe.commands.len() >= 5, "{:?}", probe.commands);
        assert!(
            probe.runs >= 65 * HOSTILE_VALUES.len(),
            "f2m: {} runs",
            probe.runs
        );
    }
}
