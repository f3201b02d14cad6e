//! Training pairs: the pairs a dataset's layout defines (`pairs.txt`, as simgen writes
//! Sim-RGBD), loaded once and preprocessed to UR&R's 128x128 frames (the earlier frame
//! is the reference, the later the source, as in `bench`).

use crate::train::error::{Result, bail, ensure};
use rayon::prelude::*;
use rgbd::preprocess::preprocess_urr;
use rgbd::{DatasetEntry, FramePair};

/// One loaded pair.
#[derive(Clone, Debug)]
pub struct TrainPair {
    /// `sequence:ref_id:src_id`, as `bench` names pairs.
    pub id: String,
    /// The preprocessed frames with their ground truth.
    pub pair: FramePair,
}

/// The defined pairs of `split` of `entry` with poses on both frames, the first `limit`
/// of them (in sequence order) if given; `on_pair` ticks per loaded pair.
pub fn load_pairs(
    entry: &DatasetEntry,
    split: &str,
    limit: Option<usize>,
    on_pair: &(dyn Fn() + Sync),
) -> Result<Vec<TrainPair>> {
    let sequences = entry.sequences(Some(split))?;
    let mut jobs = Vec::new();
    for seq in &sequences {
        let Some(pairs) = &seq.defined_pairs else {
            bail!(
                "dataset {} split {split}: sequence {} lists no pairs (pairs.txt); the warm-up \
                 trains on Sim-RGBD pairs as simgen writes them",
                entry.name,
                seq.name
            );
        };
        for &(a, b) in pairs {
            if seq.records[a].world_from_camera.is_some()
                && seq.records[b].world_from_camera.is_some()
            {
                jobs.push((seq, a, b));
            }
        }
    }
    if let Some(n) = limit {
        jobs.truncate(n);
    }
    ensure!(
        !jobs.is_empty(),
        "dataset {} split {split}: no posed pairs",
        entry.name
    );
    jobs.par_iter()
        .map(|&(seq, a, b)| {
            let r = preprocess_urr(&seq.load(a)?);
            let s = preprocess_urr(&seq.load(b)?);
            let pair = FramePair::new(r, s);
            on_pair();
            Ok(TrainPair {
                id: format!("{}:{}:{}", seq.name, pair.ref_frame.id, pair.src_frame.id),
                pair,
            })
        })
        .collect()
}
