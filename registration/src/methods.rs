//! The registration methods this crate provides, by the names that command lines and
//! result files use: the classic baselines (`icp`, `fpfh`, `fpfh-svd`, `sift`) and
//! trained checkpoints (`f2m:CKPT_DIR`). A [`Method`] is a description (cheap to
//! clone, compared by value); [`Method::build`] makes a runnable instance, one per
//! worker thread, and [`Method::settings`] says what its estimates depend on.
//!
//! Checkpoints are loaded here, so that the tools that run methods (`bench`) do not
//! depend on the tensor library.

use std::path::{Path, PathBuf};

use rgbd::{Estimate, FramePair, MethodError, RegistrationMethod};
use tch::Device;

/// The device a checkpoint runs on, as `--device` gives it (`auto`, `cpu`, `cuda[:N]`).
pub use field::device::DeviceChoice;

use crate::classic::{self, ClassicConfig};
use crate::train::TrainError;
use crate::train::checkpoint::{load_model, read_config, read_state};

/// The names of the classic methods, as [`Method::classic`] reads them.
pub const CLASSIC_NAMES: [&str; 4] = ["icp", "fpfh", "fpfh-svd", "sift"];

/// One of this crate's registration methods.
#[derive(Clone, Debug, PartialEq)]
pub enum Method {
    /// Point-to-plane ICP from the identity.
    Icp,
    /// FPFH + RANSAC + ICP.
    Fpfh,
    /// FPFH + the F2M pose estimator (mutual top-k, randomised weighted SVD, RANSAC) + ICP.
    FpfhSvd,
    /// SIFT (OpenCV's, reimplemented) + depth + RANSAC: the paper's classic SIFT row.
    Sift,
    /// A checkpoint of the registration model (`f2m:CKPT_DIR`).
    Learned {
        /// Name used in tables: `f2m-` and the checkpoint folder's name.
        name: String,
        /// The checkpoint folder.
        checkpoint: PathBuf,
        /// The libtorch device it runs on.
        device: Device,
    },
}

impl Method {
    /// The classic method called `name`, if there is one.
    pub fn classic(name: &str) -> Option<Method> {
        Some(match name {
            "icp" => Method::Icp,
            "fpfh" => Method::Fpfh,
            "fpfh-svd" => Method::FpfhSvd,
            "sift" => Method::Sift,
            _ => return None,
        })
    }

    /// The checkpoint in `dir`, run on `device`, checked now (the device resolves, the
    /// configuration and weights load on the CPU) so that a bad path or an unavailable
    /// GPU fails before any pair runs. `table_name` turns the folder's name into the
    /// name used in tables (`f2m-` is put before it).
    pub fn learned(
        dir: &Path,
        table_name: impl Fn(&str) -> String,
        device: DeviceChoice,
    ) -> Result<Method, TrainError> {
        let device = device
            .resolve()
            .map_err(|e| TrainError::invalid(format!("--device {device}: {e}")))?;
        load_model(dir, Device::Cpu)?;
        let base = dir
            .file_name()
            .map(|n| table_name(&n.to_string_lossy()))
            .unwrap_or_else(|| "checkpoint".into());
        Ok(Method::Learned {
            name: format!("f2m-{base}"),
            checkpoint: dir.to_path_buf(),
            device,
        })
    }

    /// The name in tables and files.
    pub fn name(&self) -> &str {
        match self {
            Method::Icp => "icp",
            Method::Fpfh => "fpfh",
            Method::FpfhSvd => "fpfh-svd",
            Method::Sift => "sift",
            Method::Learned { name, .. } => name,
        }
    }

    /// The settings its estimates depend on: the classic configuration (with the
    /// matching of `fpfh-svd`), or the checkpoint's folder, configuration and training
    /// state.
    pub fn settings(&self) -> serde_json::Value {
        match self {
            Method::Icp | Method::Fpfh | Method::Sift => classic_settings(),
            Method::FpfhSvd => {
                let matching = classic::fpfh_svd_matching(&ClassicConfig::default());
                serde_json::json!({ "classic": classic_settings(), "matching": matching })
            }
            Method::Learned { checkpoint, .. } => serde_json::json!({
                "checkpoint": checkpoint,
                "config": read_config(checkpoint).ok(),
                "state": read_state(checkpoint).ok().flatten(),
            }),
        }
    }

    /// A fresh instance. A checkpoint that no longer loads gives a method that records
    /// every pair as failed with the reason, so that a run goes on with the others.
    pub fn build(&self) -> Box<dyn RegistrationMethod> {
        match self {
            Method::Icp => Box::new(classic::icp(&ClassicConfig::default())),
            Method::Fpfh => Box::new(classic::fpfh(&ClassicConfig::default())),
            Method::FpfhSvd => {
                let config = ClassicConfig::default();
                Box::new(classic::fpfh_svd(
                    &config,
                    &classic::fpfh_svd_matching(&config),
                ))
            }
            Method::Sift => Box::new(classic::sift(&ClassicConfig::default())),
            Method::Learned {
                name,
                checkpoint,
                device,
            } => match crate::learned::load(name, checkpoint, *device) {
                Ok(m) => Box::new(m),
                Err(e) => Box::new(Unavailable {
                    name: name.clone(),
                    why: format!("{e:#}"),
                }),
            },
        }
    }
}

/// The classic methods' configuration, as their settings.
pub fn classic_settings() -> serde_json::Value {
    serde_json::to_value(ClassicConfig::default()).expect("config")
}

/// A method that could not be built (a checkpoint that stopped loading after the run
/// started): every pair is recorded as failed with the reason.
pub struct Unavailable {
    name: String,
    why: String,
}

impl RegistrationMethod for Unavailable {
    fn name(&self) -> &str {
        &self.name
    }

    fn register(&mut self, _pair: &FramePair) -> Result<Estimate, MethodError> {
        Err(MethodError::Other(self.why.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classic_names_round_trip_and_a_missing_checkpoint_is_refused_by_name() {
        for name in CLASSIC_NAMES {
            let m = Method::classic(name).unwrap();
            assert_eq!(m.name(), name);
            assert_eq!(m.build().name(), name);
        }
        assert_eq!(Method::classic("identity"), None);
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-checkpoint");
        let e = Method::learned(&missing, str::to_string, DeviceChoice::Cpu).unwrap_err();
        assert!(e.to_string().contains("no-such-checkpoint"), "{e}");
        // The unavailable stand-in fails every pair with its reason.
        let mut u = Unavailable {
            name: "f2m-x".into(),
            why: "weights gone".into(),
        };
        let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(32, 24);
        let frame = |i| rgbd::synthetic::room_frame(i, &k, 2.0);
        let pair = FramePair::new(frame(0), frame(1));
        assert!(matches!(u.register(&pair), Err(MethodError::Other(w)) if w == "weights gone"));
    }
}
