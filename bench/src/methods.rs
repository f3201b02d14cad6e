//! The methods the bench can run, built from their names: `identity`, `oracle`,
//! `icp`, `fpfh`, `fpfh-svd`, `keypoints`, and external programs (see [`crate::external`]).

use registration::classic::{FpfhMethod, FpfhSvdMethod, IcpMethod, KeypointMethod};
use rgbd::{Estimate, FramePair, MethodError, Pose, RegistrationMethod};

use crate::external::ExternalMethod;

/// A method, by name, as the command line and result files spell it.
#[derive(Clone, Debug, PartialEq)]
pub enum MethodSpec {
    /// Always the identity (what "no registration" scores).
    Identity,
    /// Always the ground truth (the harness's sanity check: 100 % everywhere).
    Oracle,
    /// Point-to-plane ICP from the identity.
    Icp,
    /// FPFH + RANSAC + ICP.
    Fpfh,
    /// FPFH + the F2M pose estimator (mutual top-k, randomised weighted SVD, RANSAC) + ICP.
    FpfhSvd,
    /// Visual keypoints + depth + RANSAC.
    Keypoints,
    /// An external program.
    External {
        /// Name used in tables.
        name: String,
        /// Shell command (see [`crate::external`]).
        command: String,
        /// Per-pair timeout, seconds.
        timeout_s: f64,
    },
}

impl MethodSpec {
    /// Parses a built-in method name.
    pub fn builtin(name: &str) -> Result<MethodSpec, String> {
        Ok(match name {
            "identity" => MethodSpec::Identity,
            "oracle" => MethodSpec::Oracle,
            "icp" => MethodSpec::Icp,
            "fpfh" => MethodSpec::Fpfh,
            "fpfh-svd" => MethodSpec::FpfhSvd,
            "keypoints" => MethodSpec::Keypoints,
            other => {
                return Err(format!(
                    "unknown method {other:?} (built in: identity, oracle, icp, fpfh, fpfh-svd, keypoints; \
                     add programs with --external NAME=COMMAND)"
                ));
            }
        })
    }

    /// Parses `NAME=COMMAND`.
    pub fn external(arg: &str, timeout_s: f64) -> Result<MethodSpec, String> {
        let (name, command) = arg
            .split_once('=')
            .ok_or_else(|| format!("--external expects NAME=COMMAND, got {arg:?}"))?;
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(format!(
                "external method name {name:?} must be [A-Za-z0-9._-]+"
            ));
        }
        Ok(MethodSpec::External {
            name: name.into(),
            command: command.into(),
            timeout_s,
        })
    }

    /// The name in tables and files.
    pub fn name(&self) -> &str {
        match self {
            MethodSpec::Identity => "identity",
            MethodSpec::Oracle => "oracle",
            MethodSpec::Icp => "icp",
            MethodSpec::Fpfh => "fpfh",
            MethodSpec::FpfhSvd => "fpfh-svd",
            MethodSpec::Keypoints => "keypoints",
            MethodSpec::External { name, .. } => name,
        }
    }

    /// What the method's estimates depend on: its kind, settings and toolkit version.
    /// A resumed run refuses estimates made under another fingerprint.
    pub fn fingerprint(&self) -> serde_json::Value {
        let classic = || {
            serde_json::to_value(registration::classic::ClassicConfig::default()).expect("config")
        };
        let settings = match self {
            MethodSpec::Identity | MethodSpec::Oracle => serde_json::Value::Null,
            MethodSpec::Icp | MethodSpec::Fpfh | MethodSpec::Keypoints => classic(),
            MethodSpec::FpfhSvd => {
                let m = FpfhSvdMethod::default();
                serde_json::json!({ "classic": classic(), "matching": m.matching })
            }
            MethodSpec::External {
                command, timeout_s, ..
            } => {
                serde_json::json!({ "command": command, "timeout_s": timeout_s })
            }
        };
        serde_json::json!({
            "method": self.name(),
            "settings": settings,
            "toolkit": env!("CARGO_PKG_VERSION"),
        })
    }

    /// A fresh instance (one per worker thread).
    pub fn build(&self, work_dir: &std::path::Path) -> Box<dyn RegistrationMethod> {
        match self {
            MethodSpec::Identity => Box::new(Identity),
            MethodSpec::Oracle => Box::new(Oracle),
            MethodSpec::Icp => Box::new(IcpMethod::default()),
            MethodSpec::Fpfh => Box::new(FpfhMethod::default()),
            MethodSpec::FpfhSvd => Box::new(FpfhSvdMethod::default()),
            MethodSpec::Keypoints => Box::new(KeypointMethod::default()),
            MethodSpec::External {
                name,
                command,
                timeout_s,
            } => Box::new(ExternalMethod::new(
                name,
                command,
                std::time::Duration::from_secs_f64(*timeout_s),
                work_dir.join("external").join(name),
            )),
        }
    }
}

/// The identity estimate.
pub struct Identity;

impl RegistrationMethod for Identity {
    fn name(&self) -> &str {
        "identity"
    }
    fn register(&mut self, _pair: &FramePair) -> Result<Estimate, MethodError> {
        Ok(Estimate::new(Pose::identity()))
    }
}

/// The ground truth as the estimate.
pub struct Oracle;

impl RegistrationMethod for Oracle {
    fn name(&self) -> &str {
        "oracle"
    }
    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        pair.gt_ref_from_src
            .map(Estimate::new)
            .ok_or_else(|| MethodError::InsufficientData("pair has no ground truth".into()))
    }
}
