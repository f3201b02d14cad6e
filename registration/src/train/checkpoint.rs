//! Checkpoint directories. A checkpoint is a folder:
//!
//! - `config.json`: the resolved training configuration (model included);
//! - `provenance.json`: dataset, registry, git revision, toolkit version, start time;
//! - `steps.csv`, `epochs.csv`: the training log (one row per step / epoch);
//! - `last/`: `model.safetensors` (the weights under their PyTorch names, see
//!   [`crate::model::params`]), `optimizer.safetensors` (Adam's moments by parameter
//!   name) and `state.json` (epochs and steps completed, finished or not).
//!
//! `last/` is replaced atomically: a new one is written as `last.tmp/`, the old one is
//! moved to `last.old/`, the new one renamed into place, the old one removed. A reader
//! that finds no `last/` but a `last.old/` (a crash between the two renames) uses that.
//! The logs are cut back to the saved state on resume, so a resumed run writes the same
//! rows an uninterrupted one would.
//!
//! Checkpoints of the toolkit's burn era (`model.bpk`) are refused with a message: their
//! weights are burn's own format, which nothing here reads any more.

use std::path::{Path, PathBuf};

use tch::{Device, Tensor};

use crate::model::RegistrationModel;

use super::TrainConfig;
use super::optimizer::Optimizer;
use crate::train::error::{Result, TrainError, bail};

/// What `state.json` records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TrainState {
    /// Epochs completed.
    pub epochs_completed: usize,
    /// Optimiser steps taken.
    pub steps: usize,
    /// Whether the run reached its last epoch.
    pub finished: bool,
    /// Subsequences completed over all epochs (the unsupervised stages).
    #[serde(default)]
    pub subsequences_completed: usize,
}

/// The folder holding the last saved state.
pub fn last_dir(dir: &Path) -> Option<PathBuf> {
    [dir.join("last"), dir.join("last.old")]
        .into_iter()
        .find(|d| d.join("state.json").is_file())
}

/// Reads a checkpoint's configuration.
pub fn read_config(dir: &Path) -> Result<TrainConfig> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        TrainError::file(
            "reading",
            &path,
            format!("{e} (is {} a checkpoint?)", dir.display()),
        )
    })?;
    serde_json::from_str(&text).map_err(|e| TrainError::file("parsing", &path, e))
}

/// Opens `dir` for the run of `config`: an existing `config.json` must hold the same
/// run (else an error naming the folder), the configuration is (re)written, the
/// provenance is written once; returns the saved state when the run resumes.
pub fn open_run(
    dir: &Path,
    config: &TrainConfig,
    provenance: &serde_json::Value,
) -> Result<Option<TrainState>> {
    let config_path = dir.join("config.json");
    let state = if config_path.exists() {
        let saved = read_config(dir)?;
        if !saved.same_run(config) {
            let differences = json_differences(
                &serde_json::to_value(&saved).expect("serialisable"),
                &serde_json::to_value(config).expect("serialisable"),
            );
            bail!(
                "{} holds a run with another configuration ({}); give the same settings to resume it, or choose a new --out",
                dir.display(),
                differences.join("; ")
            );
        }
        read_state(dir)?
    } else {
        None
    };
    let json = serde_json::to_string_pretty(config).expect("serialisable");
    rgbd::io::atomic_write_bytes(&config_path, json.as_bytes())?;
    if !dir.join("provenance.json").exists() {
        let p = serde_json::to_string_pretty(provenance).expect("serialisable");
        rgbd::io::atomic_write_bytes(&dir.join("provenance.json"), p.as_bytes())?;
    }
    Ok(state)
}

/// Where `saved` and `now` differ, as `path: saved X, now Y` (at most five; `epochs`,
/// which a resumed run may raise, left out).
fn json_differences(saved: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let sub = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    let null = serde_json::Value::Null;
                    walk(
                        &sub,
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        out,
                    );
                }
            }
            _ if a != b && path != "epochs" => out.push(format!("{path}: saved {a}, now {b}")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", saved, now, &mut out);
    if out.len() > 5 {
        let more = out.len() - 5;
        out.truncate(5);
        out.push(format!("{more} more"));
    }
    out
}

/// Reads the saved state, if any.
pub fn read_state(dir: &Path) -> Result<Option<TrainState>> {
    let Some(last) = last_dir(dir) else {
        return Ok(None);
    };
    let path = last.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(|e| TrainError::io("reading", &path, e))?;
    Ok(Some(
        serde_json::from_str(&text).map_err(|e| TrainError::file("parsing", &path, e))?,
    ))
}

/// The weights file of a saved state.
pub const MODEL_FILE: &str = "model.safetensors";
/// The optimiser file of a saved state.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// Loads a checkpoint's model on `device`.
pub fn load_model(dir: &Path, device: Device) -> Result<(RegistrationModel, TrainConfig)> {
    let config = read_config(dir)?;
    let last = last_dir(dir).ok_or_else(|| {
        TrainError::invalid(format!(
            "{}: no saved weights yet (last/state.json missing; the run has not finished an epoch)",
            dir.display()
        ))
    })?;
    let path = last.join(MODEL_FILE);
    if !path.exists() && last.join("model.bpk").exists() {
        bail!(
            "{}: a checkpoint of the toolkit's burn era (last/model.bpk, burn's own format), which \
             this version does not read; retrain it with `f2m train` and the settings in its \
             config.json (weights are now last/model.safetensors, loadable by PyTorch)",
            dir.display()
        );
    }
    let tensors =
        Tensor::read_safetensors(&path).map_err(|e| TrainError::file("reading", &path, e))?;
    let mut model = RegistrationModel::new(&config.model, device);
    model
        .params_mut()
        .load(tensors)
        .map_err(|e| TrainError::file("loading", &path, e))?;
    Ok((model, config))
}

/// Loads the optimiser state saved with the model.
pub fn load_optimizer(
    dir: &Path,
    config: &TrainConfig,
    model: &RegistrationModel,
) -> Result<Optimizer> {
    let last = last_dir(dir).ok_or_else(|| TrainError::invalid("no saved state"))?;
    Optimizer::load(config, model, &last.join(OPTIMIZER_FILE))
}

/// Writes `model`'s tensors to `path` (safetensors, on the CPU, PyTorch names).
pub fn write_weights(model: &RegistrationModel, path: &Path) -> Result<()> {
    let tensors: Vec<(String, Tensor)> = model
        .params()
        .named()
        .map(|(n, t)| (n.to_string(), t.detach().to_device(Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&tensors, path).map_err(|e| TrainError::file("writing", path, e))
}

/// Saves model, optimiser and state as the new `last/`.
pub fn save(
    dir: &Path,
    model: &RegistrationModel,
    optimizer: &Optimizer,
    state: &TrainState,
) -> Result<()> {
    let tmp = dir.join("last.tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| TrainError::io("removing", &tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io("creating", &tmp, e))?;
    write_weights(model, &tmp.join(MODEL_FILE))?;
    optimizer.save(model, &tmp.join(OPTIMIZER_FILE))?;
    let json = serde_json::to_string_pretty(state).expect("serialisable");
    rgbd::io::atomic_write_bytes(&tmp.join("state.json"), json.as_bytes())?;
    let (last, old) = (dir.join("last"), dir.join("last.old"));
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| TrainError::io("removing", &old, e))?;
    }
    if last.exists() {
        std::fs::rename(&last, &old).map_err(|e| TrainError::io("moving", &last, e))?;
    }
    std::fs::rename(&tmp, &last).map_err(|e| TrainError::io("moving", &tmp, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| TrainError::io("removing", &old, e))?;
    }
    Ok(())
}

/// Keeps the header and the rows of `path` (a CSV log) whose first field, a counter, is
/// at most `keep` (atomic rewrite); a missing file is left missing.
pub fn truncate_log(path: &Path, keep: usize) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        let counter = line.split(',').next().and_then(|f| f.parse::<usize>().ok());
        if i == 0 || counter.is_some_and(|c| c <= keep) {
            out.push_str(line);
            out.push('\n');
        }
    }
    rgbd::io::atomic_write_bytes(path, out.as_bytes())?;
    Ok(())
}
