//! Where libtorch tensors live: the `--device auto|cpu|cuda[:N]` choice of the learning
//! commands, resolved against what libtorch finds at run time, and the facts `f2m doctor`
//! prints (release, CUDA and cuDNN, threads).
//!
//! `auto` is the first CUDA device when libtorch reports one, else the CPU. An explicit
//! `cuda[:N]` that cannot be had is an error naming the probe that failed
//! ([`DeviceError`]), never a panic in a worker thread.

use std::fmt;
use std::str::FromStr;

/// libtorch's device, which every tensor of the crate lives on.
pub use tch::Device;

/// The libtorch release this build links (from `LIBTORCH`'s `version.py` at build time,
/// e.g. `2.13.0+cu130`).
pub const LIBTORCH_VERSION: &str = env!("F2M_LIBTORCH_VERSION");

/// The libtorch library folder this build links and finds at run time through its rpath.
pub const LIBTORCH_LIB: &str = env!("F2M_LIBTORCH_LIB");

/// A `--device` value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// The first CUDA device when libtorch reports one, else the CPU.
    #[default]
    Auto,
    /// The CPU.
    Cpu,
    /// CUDA device `N` (`cuda` alone is device 0).
    Cuda(usize),
}

/// A `--device` value that is none of `auto`, `cpu`, `cuda`, `cuda:N`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown device '{0}': expected auto, cpu, cuda or cuda:N (N a device index, 0 first)")]
pub struct ParseDeviceError(String);

impl FromStr for DeviceChoice {
    type Err = ParseDeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|n| n.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| ParseDeviceError(s.to_string())),
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

/// An explicit CUDA device that this machine cannot give, with the probe that said so.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// libtorch reports no usable CUDA (no GPU, no driver, or no CUDA in this libtorch).
    #[error(
        "--device {asked}: CUDA is unavailable (torch::cuda::is_available() returned false; \
         {why}); use --device cpu or auto"
    )]
    NoCuda {
        /// The value given.
        asked: DeviceChoice,
        /// What the process can tell about why: whether `libtorch_cuda` is loaded.
        why: String,
    },
    /// The index is past the devices libtorch counts.
    #[error(
        "--device {asked}: no such CUDA device (torch::cuda::device_count() is {count}, \
         indices start at 0)"
    )]
    NoSuchDevice {
        /// The value given.
        asked: DeviceChoice,
        /// The devices libtorch counts.
        count: usize,
    },
}

impl DeviceChoice {
    /// The libtorch device this choice names on this machine.
    pub fn resolve(self) -> Result<Device, DeviceError> {
        match self {
            Self::Cpu => Ok(Device::Cpu),
            Self::Auto => Ok(if tch::Cuda::is_available() {
                Device::Cuda(0)
            } else {
                Device::Cpu
            }),
            Self::Cuda(index) => {
                if !tch::Cuda::is_available() {
                    let why = if cuda_library_loaded() {
                        "libtorch_cuda is loaded: no GPU or driver was found".to_string()
                    } else {
                        "libtorch_cuda is not loaded in this process: the binary was linked \
                         without it"
                            .to_string()
                    };
                    return Err(DeviceError::NoCuda { asked: self, why });
                }
                let count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
                if index >= count {
                    return Err(DeviceError::NoSuchDevice { asked: self, count });
                }
                Ok(Device::Cuda(index))
            }
        }
    }
}

/// Whether `libtorch_cuda.so` is mapped into this process (read from `/proc/self/maps`;
/// false where that cannot be read).
pub fn cuda_library_loaded() -> bool {
    std::fs::read_to_string("/proc/self/maps")
        .map(|maps| maps.contains("/libtorch_cuda.so"))
        .unwrap_or(false)
}

/// What libtorch reports about this machine, for `f2m doctor`.
#[derive(Debug, Clone, PartialEq)]
pub struct TorchReport {
    /// [`LIBTORCH_VERSION`].
    pub version: &'static str,
    /// [`LIBTORCH_LIB`].
    pub library: &'static str,
    /// Whether `libtorch_cuda.so` is mapped into the process.
    pub cuda_library_loaded: bool,
    /// `torch::cuda::is_available()`.
    pub cuda_available: bool,
    /// `torch::cuda::device_count()`.
    pub cuda_devices: i64,
    /// `torch::cuda::cudnn_is_available()`.
    pub cudnn_available: bool,
    /// The cuDNN release libtorch was built with (`CUDNN_VERSION`, e.g. 92000); 0 where
    /// libtorch has no CUDA device to ask.
    pub cudnn_version: i64,
    /// libtorch's intra-op threads.
    pub threads: i32,
    /// Whether libtorch was built with OpenMP.
    pub openmp: bool,
    /// Whether libtorch was built with MKL.
    pub mkl: bool,
}

impl TorchReport {
    /// Probes libtorch in this process.
    pub fn probe() -> Self {
        let cuda_available = tch::Cuda::is_available();
        Self {
            version: LIBTORCH_VERSION,
            library: LIBTORCH_LIB,
            cuda_library_loaded: cuda_library_loaded(),
            cuda_available,
            cuda_devices: tch::Cuda::device_count(),
            cudnn_available: tch::Cuda::cudnn_is_available(),
            cudnn_version: if tch::utils::has_cuda() {
                tch::utils::version_cudnn()
            } else {
                0
            },
            threads: tch::get_num_threads(),
            openmp: tch::utils::has_openmp(),
            mkl: tch::utils::has_mkl(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_values_parse_and_print_back() {
        for (text, choice) in [
            ("auto", DeviceChoice::Auto),
            ("cpu", DeviceChoice::Cpu),
            ("cuda", DeviceChoice::Cuda(0)),
            ("cuda:0", DeviceChoice::Cuda(0)),
            ("cuda:3", DeviceChoice::Cuda(3)),
        ] {
            assert_eq!(text.parse::<DeviceChoice>(), Ok(choice), "{text}");
        }
        assert_eq!(DeviceChoice::Cuda(3).to_string(), "cuda:3");
        for bad in [
            "", "gpu", "cuda:", "cuda:-1", "cuda:x", "cuda:+1", "CPU", "cuda0",
        ] {
            let err = bad.parse::<DeviceChoice>().unwrap_err();
            assert!(err.to_string().contains(&format!("'{bad}'")), "{err}");
        }
    }

    #[test]
    fn cpu_resolves_and_holds_a_tensor() {
        let device = DeviceChoice::Cpu.resolve().unwrap();
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]).to_device(device);
        assert_eq!(t.sum(tch::Kind::Float).double_value(&[]), 6.0);
    }

    /// On a machine without a GPU (CI's), `auto` is the CPU and an explicit CUDA device is
    /// an error that names the probe; on one with a GPU, both find it.
    #[test]
    fn cuda_is_found_or_refused_with_the_probe_named() {
        let report = TorchReport::probe();
        assert!(report.version.starts_with("2.13.0"), "{report:?}");
        if report.cuda_available {
            assert_eq!(DeviceChoice::Auto.resolve(), Ok(Device::Cuda(0)));
            let past = DeviceChoice::Cuda(report.cuda_devices as usize);
            let err = past.resolve().unwrap_err();
            assert!(err.to_string().contains("device_count()"), "{err}");
        } else {
            assert_eq!(DeviceChoice::Auto.resolve(), Ok(Device::Cpu));
            let err = DeviceChoice::Cuda(0).resolve().unwrap_err().to_string();
            assert!(
                err.contains("torch::cuda::is_available() returned false"),
                "{err}"
            );
            assert!(err.contains("--device cuda:0"), "{err}");
        }
    }
}
