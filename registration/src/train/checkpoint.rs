//! Checkpoint directories. A checkpoint is a folder:
//!
//! - `config.json`: the resolved training configuration (model included);
//! - `provenance.json`: dataset, registry, git revision, toolkit version, start time;
//! - `steps.csv`, `epochs.csv`: the training log (one row per step / epoch);
//! - `last/`: `model.bpk` (burnpack weights), `optimizer.bpk` (Adam state) and
//!   `state.json` (epochs and steps completed, finished or not).
//!
//! `last/` is replaced atomically: a new one is written as `last.tmp/`, the old one is
//! moved to `last.old/`, the new one renamed into place, the old one removed. A reader
//! that finds no `last/` but a `last.old/` (a crash between the two renames) uses that.
//! The logs are cut back to the saved state on resume, so a resumed run writes the same
//! rows an uninterrupted one would.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;

use crate::model::RegistrationModel;

use super::TrainConfig;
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

/// Loads a checkpoint's model on `device`.
pub fn load_model(dir: &Path, device: &Device) -> Result<(RegistrationModel, TrainConfig)> {
    let config = read_config(dir)?;
    let last = last_dir(dir).ok_or_else(|| {
        TrainError::invalid(format!(
            "{}: no saved weights yet (last/state.json missing; the run has not finished an epoch)",
            dir.display()
        ))
    })?;
    let path = last.join("model.bpk");
    let model = RegistrationModel::new(&config.model, device)
        .try_load_file(&path)
        .map_err(|e| TrainError::file("loading", &path, format!("{e:?}")))?;
    Ok((model, config))
}

/// Loads the optimiser state saved with the model.
pub fn load_optimizer(dir: &Path, optimizer: ModuleOptimizer) -> Result<ModuleOptimizer> {
    let last = last_dir(dir).ok_or_else(|| TrainError::invalid("no saved state"))?;
    let path = last.join("optimizer.bpk");
    optimizer
        .load(&path)
        .map_err(|e| TrainError::file("loading", &path, format!("{e:?}")))
}

/// A burnpack with its tensors in name order. burn 0.22.1 writes the optimiser's
/// tensors in the order of a `HashMap`, which differs from process to process: the same
/// training gave different `optimizer.bpk` bytes, so a resumed run could not be told
/// from an uninterrupted one by its files.
fn in_name_order(bytes: burn_pack::Bytes) -> Result<Vec<u8>, burn_pack::Error> {
    let reader = burn_pack::Reader::from_bytes(bytes)?;
    let (scalars, metadata) = (reader.scalars().clone(), reader.metadata().clone());
    let mut tensors = reader.into_tensors()?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (k, v) in &scalars {
        writer = writer.with_scalar(k, *v);
    }
    for (k, v) in &metadata {
        writer = writer.with_metadata(k, v);
    }
    Ok(writer.into_bytes()?.to_vec())
}

/// Saves model, optimiser and state as the new `last/`.
pub fn save(
    dir: &Path,
    model: &RegistrationModel,
    optimizer: &ModuleOptimizer,
    state: &TrainState,
) -> Result<()> {
    let tmp = dir.join("last.tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| TrainError::io("removing", &tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io("creating", &tmp, e))?;
    model
        .clone()
        .save_file(tmp.join("model.bpk"))
        .map_err(|e| TrainError::file("writing", &tmp.join("model.bpk"), format!("{e:?}")))?;
    let optimizer_path = tmp.join("optimizer.bpk");
    let bytes = optimizer
        .into_bytes()
        .map_err(|e| TrainError::file("writing", &optimizer_path, format!("{e:?}")))?;
    let bytes = in_name_order(bytes)
        .map_err(|e| TrainError::file("writing", &optimizer_path, format!("{e:?}")))?;
    rgbd::io::atomic_write_bytes(&optimizer_path, &bytes)?;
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
