//! `f2m doctor`: what libtorch this binary links and what it finds on this machine (the
//! release, CUDA and cuDNN, threads) and the device `--device` resolves to. Exits with
//! an error, naming the probe, when that device cannot be had.

use anyhow::Result;
use clap::Args;
use field::device::{DeviceChoice, TorchReport};

/// `f2m doctor` flags.
#[derive(Args, Debug)]
pub struct DoctorArgs {
    /// Device to resolve: auto (CUDA when present, else the CPU), cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto", value_name = "DEVICE")]
    device: DeviceChoice,
}

pub fn run_doctor(args: &DoctorArgs) -> Result<()> {
    let report = TorchReport::probe();
    let yes = |b: bool| if b { "yes" } else { "no" };
    println!("libtorch   {} ({})", report.version, report.library);
    println!(
        "           OpenMP {}, MKL {}, {} intra-op threads",
        yes(report.openmp),
        yes(report.mkl),
        report.threads
    );
    println!(
        "cuda       {} (torch::cuda::is_available(); {} devices; libtorch_cuda loaded: {})",
        if report.cuda_available {
            "available"
        } else {
            "unavailable"
        },
        report.cuda_devices,
        yes(report.cuda_library_loaded)
    );
    let cudnn_built = if report.cudnn_version > 0 {
        format!("built with cuDNN {}", report.cudnn_version)
    } else {
        "libtorch reports no cuDNN release without a CUDA device".to_string()
    };
    println!(
        "cudnn      {} ({cudnn_built})",
        if report.cudnn_available {
            "available"
        } else {
            "unavailable"
        }
    );
    let device = args.device.resolve()?;
    println!("device     {device:?} (--device {})", args.device);
    Ok(())
}
