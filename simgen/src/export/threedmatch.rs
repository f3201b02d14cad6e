//! The 3DMatch geometric registration benchmark layout, as its evaluators read it
//! (FCGF, PREDATOR, GeoTransformer, BYOC): per scene, fragments
//! `<scene>/cloud_bin_<k>.ply` (binary PLY, each in its own camera frame, metres) and
//! `<scene>-evaluation/gt.log` and `gt.info` (tab-separated; `gt.log`'s matrix for
//! `i j n` aligns fragment `j` onto fragment `i`; `gt.info` holds each pair's
//! information matrix, [`rgbd::formats::log::information_matrix`], over the source
//! voxels that overlap the reference).
//!
//! The evaluators count only pairs whose fragment indices differ by more than 1 (they
//! treat neighbours as trivial). A pairs-mode scene's frames are numbered so that none
//! of its pairs are neighbours: the pairs' reference frames first, then their source
//! frames, so pair `p` of `P` is `(p, P + p)` (a scene needs two pairs for that). A
//! sequence-mode scene's fragments are every `fragment_every`-th frame, and its pairs
//! every pair of fragments whose overlap (source onto reference,
//! [`rgbd::geometry::overlap`]) exceeds `min_overlap`, the benchmark's own rule;
//! neighbours are listed, as in the benchmark's files, and left uncounted by the
//! evaluators.

use std::path::Path;

use rayon::prelude::*;
use rgbd::Pose;
use rgbd::formats::log::{GtInfoPair, GtLogPair, information_matrix, write_gt_info, write_gt_log};
use rgbd::geometry::overlap::{
    OverlapParams, PreparedCloud, overlap_prepared, overlapping_source_voxels,
};

use super::layouts::{ExportOptions, SourceScene, load_frames};

/// One pair, in fragment indices.
struct Pair {
    reference: usize,
    source: usize,
    gt_ref_from_src: Pose,
}

/// Writes every scene; returns (fragments, pairs).
pub(crate) fn write(
    scenes: &[SourceScene],
    out: &Path,
    options: &ExportOptions,
) -> rgbd::Result<(usize, usize)> {
    let (mut fragments, mut pairs) = (0, 0);
    for scene in scenes {
        let (f, p) = write_scene(scene, out, options)?;
        fragments += f;
        pairs += p;
    }
    Ok((fragments, pairs))
}

/// One scene's fragments and its `-evaluation/` files; returns the counts of both.
fn write_scene(
    scene: &SourceScene,
    out: &Path,
    options: &ExportOptions,
) -> rgbd::Result<(usize, usize)> {
    let params = OverlapParams::default();
    let frames = load_frames(scene)?;
    let name = &scene.record.name;
    let scene_json = scene.sequence.root.join("scene.json");
    // Fragment k is frame order[k].
    let (order, list) = fragment_order(scene, frames.len(), options.fragment_every)?;
    let prepared: Vec<PreparedCloud> = order
        .par_iter()
        .map(|&f| PreparedCloud::new(&frames[f].point_cloud(), &params))
        .collect();
    let pose = |k: usize| {
        frames[order[k]]
            .world_from_camera
            .expect("load_frames checks")
    };
    let relative = |i: usize, j: usize| Pose(pose(i).0.inverse() * pose(j).0);
    let candidates: Vec<(usize, usize)> = match scene.record.pairs.is_empty() {
        true => (0..order.len())
            .flat_map(|i| (i + 1..order.len()).map(move |j| (i, j)))
            .collect(),
        false => list,
    };
    let sequence = scene.record.pairs.is_empty();
    let kept: Vec<(Pair, [f64; 36])> = candidates
        .par_iter()
        .filter_map(|&(i, j)| {
            let gt = relative(i, j);
            if sequence
                && overlap_prepared(&prepared[i], &prepared[j], &gt, &params) <= options.min_overlap
            {
                return None;
            }
            let points = overlapping_source_voxels(&prepared[i], &prepared[j], &gt, &params);
            let info = information_matrix(
                points
                    .iter()
                    .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)]),
            );
            Some((
                Pair {
                    reference: i,
                    source: j,
                    gt_ref_from_src: gt,
                },
                info,
            ))
        })
        .collect();
    if let Some((p, _)) = kept.iter().find(|(_, info)| info[0] == 0.0) {
        return Err(rgbd::Error::invalid(
            &scene_json,
            format!(
                "frames {} and {}: no source voxel overlaps the reference under the ground truth, so the benchmark could not score the pair (its information matrix would be zero)",
                order[p.reference], order[p.source]
            ),
        ));
    }
    let dir = out.join(name);
    for (k, &f) in order.iter().enumerate() {
        frames[f]
            .point_cloud()
            .write_ply(&dir.join(format!("cloud_bin_{k}.ply")))?;
    }
    let n = order.len() as i64;
    let log: Vec<GtLogPair> = kept
        .iter()
        .map(|(p, _)| GtLogPair {
            ref_index: p.reference as i64,
            src_index: p.source as i64,
            fragment_count: n,
            gt_ref_from_src: p.gt_ref_from_src,
        })
        .collect();
    let info: Vec<GtInfoPair> = kept
        .iter()
        .map(|(p, info)| GtInfoPair {
            ref_index: p.reference as i64,
            src_index: p.source as i64,
            fragment_count: n,
            information: *info,
        })
        .collect();
    let eval = out.join(format!("{name}-evaluation"));
    write_gt_log(&eval.join("gt.log"), &log)?;
    write_gt_info(&eval.join("gt.info"), &info)?;
    if sequence && kept.is_empty() {
        log::warn!(
            "{name}: no pair of fragments (every {} frames) overlaps by more than {}",
            options.fragment_every,
            options.min_overlap
        );
    }
    Ok((order.len(), kept.len()))
}

/// Fragment k's frame, and a pairs dataset's pairs as fragment indices.
type FragmentOrder = (Vec<usize>, Vec<(usize, usize)>);

/// The frames that become fragments (fragment k is frame `order[k]`) and, for a pairs
/// dataset, its pairs as fragment indices: every `every`-th frame of a sequence of
/// `frames`, or each pair's reference then each pair's source.
fn fragment_order(scene: &SourceScene, frames: usize, every: usize) -> rgbd::Result<FragmentOrder> {
    let scene_json = scene.sequence.root.join("scene.json");
    if scene.record.pairs.is_empty() {
        let order: Vec<usize> = (0..frames).step_by(every).collect();
        return Ok((order, Vec::new()));
    }
    let refs: Vec<usize> = scene
        .record
        .pairs
        .iter()
        .map(|p| p.reference as usize)
        .collect();
    let srcs: Vec<usize> = scene
        .record
        .pairs
        .iter()
        .map(|p| p.source as usize)
        .collect();
    let order: Vec<usize> = refs.iter().chain(&srcs).copied().collect();
    let n = refs.len();
    let mut sorted = order.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != order.len() || order.iter().any(|&f| f >= frames) {
        return Err(rgbd::Error::invalid(
            &scene_json,
            "pairs share frames or name frames the scene lacks",
        ));
    }
    if n < 2 {
        return Err(rgbd::Error::invalid(
            &scene_json,
            "one pair: the 3DMatch evaluators count only pairs whose fragment indices differ by more than 1, which a scene of two fragments cannot give (generate at least 2 pairs per scene)",
        ));
    }
    Ok((order, (0..n).map(|p| (p, n + p)).collect()))
}
