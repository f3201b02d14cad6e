//! The methods the bench can run, built from their names: `identity` and `oracle`
//! (the harness's own), `registration`'s methods ([`registration::methods`]: `icp`,
//! `fpfh`, `fpfh-svd`, `sift` and trained checkpoints `f2m:CKPT_DIR`), and external
//! programs (see [`crate::external`]); any of them followed by `+icp` is refined by
//! `fpfh`'s ICP ([`registration::classic::refine`]).

use registration::classic::refine::IcpRefined;
use registration::methods::{CLASSIC_NAMES, DeviceChoice, Method, classic_settings};
use rgbd::{Estimate, FramePair, MethodError, Pose, RegistrationMethod};

use crate::external::{ExternalMethod, Invocation};

/// A method, by name, as the command line and result files spell it.
#[derive(Clone, Debug, PartialEq)]
pub enum MethodSpec {
    /// Always the identity (what "no registration" scores).
    Identity,
    /// Always the ground truth (the harness's sanity check: 100 % everywhere).
    Oracle,
    /// One of `registration`'s methods: a classic baseline or a checkpoint.
    Registration(Method),
    /// Another method followed by `fpfh`'s ICP (`METHOD+icp`).
    Refined {
        /// `<inner>+icp`.
        name: String,
        /// The method refined.
        inner: Box<MethodSpec>,
    },
    /// An external program.
    External {
        /// Name used in tables.
        name: String,
        /// Shell command (see [`crate::external`]).
        command: String,
        /// One process per pair, or one worker process per bench thread.
        invocation: Invocation,
        /// Per-pair timeout, seconds.
        timeout_s: f64,
    },
}

/// Why a `--methods` or `--external` entry names no method.
#[derive(Debug, thiserror::Error)]
pub enum MethodParseError {
    /// The removed ORB/BRIEF method.
    #[error(
        "method \"keypoints\" (ORB/BRIEF) was replaced by \"sift\", the paper's \
         keypoint baseline, which beat it on every set measured"
    )]
    Replaced,
    /// No method of that name.
    #[error(
        "unknown method {0:?} (built in: identity, oracle, {classic}; \
         checkpoints as f2m:CKPT_DIR; add programs with --external NAME=COMMAND \
         or --external-worker NAME=COMMAND; \
         METHOD+icp refines any of them with ICP)",
        classic = CLASSIC_NAMES.join(", ")
    )]
    Unknown(String),
    /// `f2m:DIR` whose checkpoint does not load.
    #[error("f2m:{}: {error}", dir.display())]
    Checkpoint {
        /// The checkpoint folder.
        dir: std::path::PathBuf,
        /// Why it does not load.
        error: registration::train::TrainError,
    },
    /// `--external` or `--external-worker` without `=`.
    #[error("--external and --external-worker expect NAME=COMMAND, got {0:?}")]
    ExternalForm(String),
    /// An external name that is not `[A-Za-z0-9._-]+`.
    #[error("external method name {0:?} must be [A-Za-z0-9._-]+")]
    ExternalName(String),
}

impl MethodSpec {
    /// Parses a `--methods` entry: a built-in name, `f2m:CKPT_DIR`, or either of them,
    /// or the name of one of `externals`, followed by `+icp`.
    /// Checkpoints run on `device`.
    pub fn parse(
        name: &str,
        externals: &[MethodSpec],
        device: DeviceChoice,
    ) -> Result<MethodSpec, MethodParseError> {
        if let Some(base) = name.strip_suffix("+icp") {
            let inner = match externals.iter().find(|e| e.name() == base) {
                Some(e) => e.clone(),
                None => MethodSpec::builtin(base, device)?,
            };
            return Ok(MethodSpec::refined(inner));
        }
        MethodSpec::builtin(name, device)
    }

    /// `inner` followed by ICP.
    pub fn refined(inner: MethodSpec) -> MethodSpec {
        MethodSpec::Refined {
            name: format!("{}+icp", inner.name()),
            inner: Box::new(inner),
        }
    }

    /// Parses a built-in method name (checkpoints run on `device`).
    pub fn builtin(name: &str, device: DeviceChoice) -> Result<MethodSpec, MethodParseError> {
        if let Some(dir) = name.strip_prefix("f2m:") {
            return MethodSpec::learned(std::path::Path::new(dir), device);
        }
        match name {
            "identity" => Ok(MethodSpec::Identity),
            "oracle" => Ok(MethodSpec::Oracle),
            "keypoints" => Err(MethodParseError::Replaced),
            other => Method::classic(other)
                .map(MethodSpec::Registration)
                .ok_or_else(|| MethodParseError::Unknown(other.to_string())),
        }
    }

    /// A checkpoint on `device`, checked now (the device resolves, its configuration and
    /// weights load) so a bad path fails before any pair runs.
    pub fn learned(
        dir: &std::path::Path,
        device: DeviceChoice,
    ) -> Result<MethodSpec, MethodParseError> {
        Method::learned(dir, crate::external::sanitize, device)
            .map(MethodSpec::Registration)
            .map_err(|error| MethodParseError::Checkpoint {
                dir: dir.to_path_buf(),
                error,
            })
    }

    /// Parses `NAME=COMMAND`, a program started as `invocation` says.
    pub fn external(
        arg: &str,
        invocation: Invocation,
        timeout_s: f64,
    ) -> Result<MethodSpec, MethodParseError> {
        let (name, command) = arg
            .split_once('=')
            .ok_or_else(|| MethodParseError::ExternalForm(arg.to_string()))?;
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(MethodParseError::ExternalName(name.to_string()));
        }
        Ok(MethodSpec::External {
            name: name.into(),
            command: command.into(),
            invocation,
            timeout_s,
        })
    }

    /// The name in tables and files.
    pub fn name(&self) -> &str {
        match self {
            MethodSpec::Identity => "identity",
            MethodSpec::Oracle => "oracle",
            MethodSpec::Registration(m) => m.name(),
            MethodSpec::External { name, .. } | MethodSpec::Refined { name, .. } => name,
        }
    }

    /// What the method's estimates depend on: its kind, settings and toolkit version.
    /// A resumed run refuses estimates made under another fingerprint.
    pub fn fingerprint(&self) -> serde_json::Value {
        let settings = match self {
            MethodSpec::Identity | MethodSpec::Oracle => serde_json::Value::Null,
            MethodSpec::Registration(m) => m.settings(),
            MethodSpec::External {
                command,
                invocation,
                timeout_s,
                ..
            } => {
                let mut settings =
                    serde_json::json!({ "command": command, "timeout_s": timeout_s });
                // Per-pair programs keep the fingerprint they had before workers existed.
                if *invocation == Invocation::Worker {
                    settings["invocation"] = "worker".into();
                }
                settings
            }
            MethodSpec::Refined { inner, .. } => {
                serde_json::json!({ "inner": inner.fingerprint(), "icp": classic_settings() })
            }
        };
        serde_json::json!({
            "method": self.name(),
            "settings": settings,
            "toolkit": env!("CARGO_PKG_VERSION"),
        })
    }

    /// The watchdog's per-pair limit for this method under the run's `timeout`: an
    /// external program keeps its own timeout (it kills the process) plus 10 s of grace,
    /// so that its own answer comes first.
    pub fn watchdog_timeout(&self, timeout: std::time::Duration) -> std::time::Duration {
        match self {
            MethodSpec::External { timeout_s, .. } => {
                std::time::Duration::from_secs_f64(*timeout_s) + std::time::Duration::from_secs(10)
            }
            MethodSpec::Refined { inner, .. } => inner.watchdog_timeout(timeout),
            _ => timeout,
        }
    }

    /// A fresh instance (one per worker thread).
    pub fn build(&self, work_dir: &std::path::Path) -> Box<dyn RegistrationMethod> {
        match self {
            MethodSpec::Identity => Box::new(Identity),
            MethodSpec::Oracle => Box::new(Oracle),
            MethodSpec::Registration(m) => m.build(),
            MethodSpec::Refined { inner, .. } => Box::new(IcpRefined::new(inner.build(work_dir))),
            MethodSpec::External {
                name,
                command,
                invocation,
                timeout_s,
            } => Box::new(ExternalMethod::new(
                name,
                command,
                *invocation,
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn refinement_parses_for_builtins_and_externals_and_names_its_inner_method() {
        let ext = MethodSpec::external("mine=python3 x.py", Invocation::PerPair, 30.0).unwrap();
        let externals = [ext.clone()];
        let r = MethodSpec::parse("sift+icp", &externals, DeviceChoice::Auto).unwrap();
        assert_eq!(r.name(), "sift+icp");
        assert_eq!(
            r,
            MethodSpec::refined(MethodSpec::Registration(Method::Sift))
        );
        let r = MethodSpec::parse("mine+icp", &externals, DeviceChoice::Auto).unwrap();
        assert_eq!(r.name(), "mine+icp");
        assert_eq!(r, MethodSpec::refined(ext));
        // The refined external keeps its own timeout and grace under the watchdog.
        assert_eq!(
            r.watchdog_timeout(Duration::from_secs(5)),
            Duration::from_secs(40)
        );
        assert_eq!(
            MethodSpec::Registration(Method::Icp).watchdog_timeout(Duration::from_secs(5)),
            Duration::from_secs(5)
        );
        let err = MethodSpec::parse("nope+icp", &externals, DeviceChoice::Auto).unwrap_err();
        assert!(
            matches!(&err, MethodParseError::Unknown(n) if n == "nope"),
            "{err}"
        );
        assert!(
            err.to_string()
                .starts_with("unknown method \"nope\" (built in: "),
            "{err}"
        );
        // The removed ORB/BRIEF method says what replaced it.
        let err = MethodSpec::parse("keypoints", &externals, DeviceChoice::Auto).unwrap_err();
        assert!(err.to_string().contains("replaced by \"sift\""), "{err}");
        // The fingerprint names the inner method, so a resumed run notices a change.
        assert_ne!(
            MethodSpec::refined(MethodSpec::Registration(Method::Icp)).fingerprint(),
            MethodSpec::refined(MethodSpec::Registration(Method::Fpfh)).fingerprint()
        );
        assert_eq!(
            MethodSpec::refined(MethodSpec::Registration(Method::Icp))
                .build(std::path::Path::new("."))
                .name(),
            "icp+icp"
        );
    }

    /// A per-pair program's fingerprint is the one it had before worker programs
    /// existed (runs made then still resume); the same command as a worker differs.
    #[test]
    fn an_external_fingerprint_names_a_worker_only() {
        let per_pair = MethodSpec::external("m=prog", Invocation::PerPair, 30.0).unwrap();
        let worker = MethodSpec::external("m=prog", Invocation::Worker, 30.0).unwrap();
        assert_eq!(
            per_pair.fingerprint()["settings"],
            serde_json::json!({ "command": "prog", "timeout_s": 30.0 })
        );
        assert_eq!(worker.fingerprint()["settings"]["invocation"], "worker");
        assert_ne!(per_pair.fingerprint(), worker.fingerprint());
        let err = MethodSpec::external("prog", Invocation::Worker, 30.0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "--external and --external-worker expect NAME=COMMAND, got \"prog\""
        );
    }
}
