//! What an unsupervised run records per subsequence (`subsequences/NNNN.json`): F's
//! registrations, the untracked, tracked and mapped poses, the field's diagnostics and
//! F's steps; and reading them back.

use std::path::Path;

use field::optimize::KeyframeDiagnostics;
use rgbd::{Pose, Sequence};

use super::Subsequence;

use crate::train::error::{Result, TrainError};
use crate::train::{Stage, checkpoint};

/// F's registration of one keyframe onto the previous one.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct KeyframeRegistration {
    /// Keyframe index within the subsequence (its source; `index - 1` is the reference).
    pub index: usize,
    /// `prev_from_this`, when F found one.
    pub prev_from_this: Option<Pose>,
    /// Why not, when it did not.
    pub failure: Option<String>,
    /// Steps F had taken in this subsequence when it registered.
    pub model_steps: usize,
}

/// One Adam step of F on a batch.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct BatchStep {
    /// Global step (1-based).
    pub step: usize,
    /// Keyframe indices of the batch (consecutive members form the pairs).
    pub keyframes: Vec<usize>,
    /// Total loss.
    pub loss: f64,
    /// Circle loss.
    pub circle: f64,
    /// Correspondence loss, metres.
    pub corr: f64,
}

/// What a subsequence did (`subsequences/NNNN.json`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct SubsequenceRecord {
    /// Position in the plan.
    pub index: usize,
    /// Epoch (0-based).
    pub epoch: usize,
    /// Sequence name.
    pub sequence: String,
    /// Frame indices of the keyframes.
    pub keyframes: Vec<usize>,
    /// Their frame ids.
    pub frame_ids: Vec<String>,
    /// `frame-to-model` or `frame-to-frame`.
    pub stage: Stage,
    /// Why it was skipped, if it was (F is then as it was before it).
    pub skipped: Option<String>,
    /// F's registrations, in the order they were made.
    pub registrations: Vec<KeyframeRegistration>,
    /// `anchor_from_keyframe` before tracking (chained from F's registrations onto the
    /// previous mapped pose).
    pub untracked: Vec<Pose>,
    /// After tracking (frame-to-model; the untracked poses otherwise).
    pub tracked: Vec<Pose>,
    /// The poses F trained on: after mapping (frame-to-model), F's chain (frame-to-frame).
    pub mapped: Vec<Pose>,
    /// The field's record per keyframe after the anchor (frame-to-model; written, not
    /// read back: its unset losses are NaN, which JSON stores as null).
    #[serde(default, skip_deserializing)]
    pub field: Vec<KeyframeDiagnostics>,
    /// F's steps.
    pub steps: Vec<BatchStep>,
    /// Wall time, seconds.
    pub seconds: f64,
    /// The process's resident memory after it, and its peak so far, MiB (where the OS
    /// says).
    pub resident_mib: Option<(f64, f64)>,
}

impl SubsequenceRecord {
    /// The record of subsequence `sub` of `sequence` before it runs: number `global`
    /// of the run, in epoch `epoch`.
    pub fn new(
        global: usize,
        epoch: usize,
        sub: &Subsequence,
        sequence: &Sequence,
        stage: Stage,
    ) -> Self {
        SubsequenceRecord {
            index: global,
            epoch,
            sequence: sub.sequence.clone(),
            keyframes: sub.keyframes.clone(),
            frame_ids: sub
                .keyframes
                .iter()
                .map(|&i| sequence.records[i].id.clone())
                .collect(),
            stage,
            skipped: None,
            registrations: Vec::new(),
            untracked: Vec::new(),
            tracked: Vec::new(),
            mapped: Vec::new(),
            field: Vec::new(),
            steps: Vec::new(),
            seconds: 0.0,
            resident_mib: None,
        }
    }
}

/// The records of a checkpoint directory's completed subsequences, in order (a record
/// written by a run that stopped before saving the checkpoint after it is left out).
pub fn read_records(out: &Path) -> Result<Vec<SubsequenceRecord>> {
    let completed = checkpoint::read_state(out)?.map_or(0, |s| s.subsequences_completed);
    let dir = out.join("subsequences");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .map_err(|e| TrainError::io("reading", &dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths.truncate(completed);
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).map_err(|e| TrainError::io("reading", p, e))?;
            serde_json::from_str(&text).map_err(|e| TrainError::file("parsing", p, e))
        })
        .collect()
}
