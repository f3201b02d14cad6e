//! Writes a generated dataset in the layouts other registration code reads:
//! ScanNet's SensReader export (`<split>/scans/<scene>/{color,depth,pose,intrinsic}`,
//! what UR&R, BYOC, LLT and PointMBF load) and 3DMatch-style fragments (one PLY per
//! frame in its camera frame, `cloud_bin_<i>.ply`, and `gt.log` with each pair's
//! `gt_ref_from_src`).

use std::path::Path;

use rgbd::formats::ReadOptions;
use rgbd::formats::log::{GtLogPair, write_gt_log};

use crate::generate::SceneRecord;

/// The export formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// ScanNet (SensReader export) under `<split>/scans/<scene>/`.
    Scannet,
    /// 3DMatch-style fragments with `gt.log`, one folder per scene.
    Threedmatch,
}

fn scenes(dataset: &Path) -> rgbd::Result<Vec<SceneRecord>> {
    let manifest_path = dataset.join("manifest.json");
    let text =
        std::fs::read_to_string(&manifest_path).map_err(|e| rgbd::Error::io(&manifest_path, e))?;
    let m: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| rgbd::Error::invalid(&manifest_path, format!("line {}: {e}", e.line())))?;
    if m["complete"] != serde_json::Value::Bool(true) {
        return Err(rgbd::Error::invalid(
            &manifest_path,
            "the dataset is not complete (finish or resume the run first)",
        ));
    }
    let mut out = Vec::new();
    for s in m["scenes"].as_array().into_iter().flatten() {
        let name = s["name"].as_str().unwrap_or_default();
        let p = dataset.join("scenes").join(name).join("scene.json");
        let t = std::fs::read_to_string(&p).map_err(|e| rgbd::Error::io(&p, e))?;
        out.push(
            serde_json::from_str(&t)
                .map_err(|e| rgbd::Error::invalid(&p, format!("line {}: {e}", e.line())))?,
        );
    }
    Ok(out)
}

/// Exports `dataset` (a finished simgen output) to `out` in `layout`; returns the
/// number of frames written.
pub fn export(dataset: &Path, layout: Layout, out: &Path) -> rgbd::Result<usize> {
    let mut frames = 0;
    for s in scenes(dataset)? {
        let root = dataset.join("scenes").join(&s.name);
        let seq = rgbd::formats::simple::open(&s.name, &root, &ReadOptions::default())?;
        match layout {
            Layout::Scannet => {
                let loaded: Vec<_> = (0..seq.len())
                    .map(|i| seq.load(i))
                    .collect::<rgbd::Result<_>>()?;
                frames += rgbd::formats::scannet::write_scene(
                    &out.join(&s.split).join("scans").join(&s.name),
                    loaded.iter(),
                )?;
            }
            Layout::Threedmatch => {
                let dir = out.join(&s.name);
                for i in 0..seq.len() {
                    let f = seq.load(i)?;
                    f.point_cloud()
                        .write_ply(&dir.join(format!("cloud_bin_{i}.ply")))?;
                    frames += 1;
                }
                let pairs: Vec<GtLogPair> = s
                    .pairs
                    .iter()
                    .map(|p| GtLogPair {
                        ref_index: i64::from(p.reference),
                        src_index: i64::from(p.source),
                        fragment_count: seq.len() as i64,
                        gt_ref_from_src: rgbd::Pose::from_row_major(&p.gt_ref_from_src)
                            .expect("stored poses are rigid"),
                    })
                    .collect();
                write_gt_log(&dir.join("gt.log"), &pairs)?;
            }
        }
    }
    Ok(frames)
}
