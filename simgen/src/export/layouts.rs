//! Writes a generated dataset in the layouts other registration code reads, so that
//! their own loaders and evaluators accept it as it is:
//!
//! - [`Layout::Scannet`]: ScanNet's SensReader export, `<split>/scans/<scene>/` with
//!   `color/<i>.jpg`, `depth/<i>.png` (uint16 mm), `depth/<i>_complete.png` (PointMBF's
//!   training input), `pose/<i>.txt` (camera-to-world) and `intrinsic/`; split folders
//!   `train/ valid/ test/` by default, what UR&R's, BYOC's, LLT's and PointMBF's
//!   dictionary scripts are called with.
//! - [`Layout::ThreedmatchRgbd`]: the 3DMatch RGB-D layout, `<scene>/seq-01/frame-XXXXXX.
//!   {color.png,depth.png,pose.txt}`, `<scene>/camera-intrinsics.txt` and
//!   `3dmatch_splits.txt` (`TRAIN, <scene>` lines, UR&R's split file).
//! - [`Layout::Threedmatch`]: the 3DMatch geometric registration benchmark, fragments
//!   `<scene>/cloud_bin_<k>.ply` (each in its own camera frame) and
//!   `<scene>-evaluation/{gt.log,gt.info}` (tab-separated), numbered so that every pair
//!   is one the benchmark's evaluators count (fragment indices more than 1 apart).
//!
//! The two RGB-D layouts need sequence-mode data (`simgen --mode sequence`): those
//! loaders pair frame `f[i]` with `f[i + S]` of a scene's frame list (S = 20 by default)
//! and drop the last possible pair, so a pairs-mode scene, whose frames are unrelated
//! pairs (0,1), (2,3), ..., gives no instance at their default spacing and fake pairs at
//! spacing 1, and a pair written as its own two-frame scene gives none at any spacing.
//! They refuse pairs-mode data with that reason. The fragment benchmark takes both
//! modes: a pairs-mode scene lists its pairs, a sequence-mode scene every pair of
//! fragments (every `fragment_every`-th frame) whose overlap exceeds `min_overlap`, as
//! the benchmark's own rule.
//!
//! Nothing half-written looks complete: the export is written into `<out>.partial`
//! (marked as the exporter's, so an interrupted one is replaced and a user's folder of
//! that name is refused) and renamed to `<out>` when every file is in place, with
//! `export.json` (format, options, the source manifest's SHA-256, counts). An `<out>`
//! that holds anything else is refused; the same export again is a no-op.
//!
//! Intrinsics are written as simgen states them (and ScanNet and 3DMatch do): pixel
//! centres at integer coordinates. UR&R and its followers back-project pixel `u` at
//! `u + 0.5` through them, half a pixel off, as they do on ScanNet.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rgbd::formats::ReadOptions;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::Mode;
use crate::manifest::{Manifest, SceneRecord};

/// The export formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// ScanNet (SensReader export) under `<split>/scans/<scene>/` (UR&R, BYOC, LLT,
    /// PointMBF; sequence mode only).
    Scannet,
    /// The 3DMatch geometric registration benchmark: PLY fragments and
    /// `<scene>-evaluation/{gt.log,gt.info}` (FCGF, PREDATOR, GeoTransformer, BYOC).
    Threedmatch,
    /// The 3DMatch RGB-D layout `<scene>/seq-01/frame-XXXXXX.*` (UR&R, BYOC, PointMBF;
    /// sequence mode only).
    ThreedmatchRgbd,
}

/// Which simgen split each output split folder holds (`folder=split`, in order).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitFolders(pub Vec<(String, String)>);

impl Default for SplitFolders {
    /// `train=train,valid=val,test=val`: the peers' scripts are called with `train`,
    /// `valid` and `test`; simgen's held-out scenes serve as both of the last two.
    fn default() -> Self {
        SplitFolders(
            [("train", "train"), ("valid", "val"), ("test", "val")]
                .iter()
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .collect(),
        )
    }
}

impl std::str::FromStr for SplitFolders {
    type Err = SplitFoldersError;

    fn from_str(s: &str) -> Result<Self, SplitFoldersError> {
        let mut out: Vec<(String, String)> = Vec::new();
        for item in s.split(',') {
            let (folder, split) = item
                .split_once('=')
                .ok_or_else(|| SplitFoldersError::Form(item.to_string()))?;
            let ok = |n: &str| {
                !n.is_empty()
                    && n.chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            };
            if !ok(folder) || !ok(split) {
                return Err(SplitFoldersError::Name(item.to_string()));
            }
            if out.iter().any(|(f, _)| f == folder) {
                return Err(SplitFoldersError::Twice(folder.to_string()));
            }
            out.push((folder.to_string(), split.to_string()));
        }
        Ok(SplitFolders(out))
    }
}

/// Why a `--split-folders` value is not `FOLDER=SPLIT,...`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SplitFoldersError {
    /// An item without `=`.
    #[error("{0:?}: expected FOLDER=SPLIT, e.g. valid=val")]
    Form(String),
    /// A name that is empty or not letters, digits, `_` and `-`.
    #[error("{0:?}: folder and split names are letters, digits, '_' or '-'")]
    Name(String),
    /// A folder given twice.
    #[error("folder {0:?} is named twice")]
    Twice(String),
}

/// How to export.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportOptions {
    /// The layout.
    pub layout: Layout,
    /// Split folders (ScanNet: `<folder>/scans/`; 3DMatch RGB-D: the split file's tags).
    pub split_folders: SplitFolders,
    /// Fragment benchmark, sequence mode: a fragment every this many frames.
    pub fragment_every: usize,
    /// Fragment benchmark, sequence mode: pairs whose overlap exceeds this.
    pub min_overlap: f64,
    /// Export the finished scenes of an incomplete dataset (and record what is missing).
    pub allow_incomplete: bool,
}

impl ExportOptions {
    /// The defaults for `layout`: [`SplitFolders::default`], a fragment every 5 frames,
    /// overlap above 0.3 (the 3DMatch benchmark's), complete datasets only.
    pub fn new(layout: Layout) -> Self {
        ExportOptions {
            layout,
            split_folders: SplitFolders::default(),
            fragment_every: 5,
            min_overlap: 0.3,
            allow_incomplete: false,
        }
    }
}

/// What an export wrote (also `export.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportRecord {
    /// `simgen-export/1`.
    pub format: String,
    /// The options.
    pub options: ExportOptions,
    /// SHA-256 of the source's `manifest.json`.
    pub source_manifest_sha256: String,
    /// Scenes exported.
    pub scenes: Vec<String>,
    /// Scenes of the source that were not finished (with `allow_incomplete`).
    pub missing_scenes: Vec<String>,
    /// Frames written (each file set once; linked split copies not counted).
    pub frames: usize,
    /// Pairs listed (fragment benchmark).
    pub pairs: usize,
}

/// A finished scene of the source.
pub(crate) struct SourceScene {
    pub record: SceneRecord,
    pub sequence: rgbd::Sequence,
}

fn invalid(path: &Path, message: impl Into<String>) -> rgbd::Error {
    rgbd::Error::invalid(path, message.into())
}

fn read_source(
    dataset: &Path,
    options: &ExportOptions,
) -> rgbd::Result<(Manifest, String, Vec<SourceScene>)> {
    let manifest_path = dataset.join("manifest.json");
    let bytes = std::fs::read(&manifest_path).map_err(|e| rgbd::Error::io(&manifest_path, e))?;
    let sha = format!("{:x}", Sha256::digest(&bytes));
    let m = Manifest::parse(&manifest_path, &bytes)?;
    if !m.complete && !options.allow_incomplete {
        return Err(invalid(
            &manifest_path,
            format!(
                "the dataset is not complete ({} scene(s) missing: {}); finish or resume the run, or pass --allow-incomplete to export the finished scenes",
                m.missing_scenes.len(),
                m.missing_scenes.join(", ")
            ),
        ));
    }
    let mut scenes = Vec::new();
    for s in &m.scenes {
        if s.name.is_empty() || s.name.contains(['/', '\\']) || s.name.starts_with('.') {
            return Err(invalid(
                &manifest_path,
                format!("scene name {:?} is not a folder name", s.name),
            ));
        }
        let root = dataset.join("scenes").join(&s.name);
        let p = root.join("scene.json");
        let t = std::fs::read_to_string(&p).map_err(|e| rgbd::Error::io(&p, e))?;
        let record: SceneRecord =
            serde_json::from_str(&t).map_err(|e| invalid(&p, format!("line {}: {e}", e.line())))?;
        let sequence = rgbd::formats::simple::open(&s.name, &root, &ReadOptions::default())?;
        if sequence.len() != record.frames as usize {
            return Err(invalid(
                &p,
                format!(
                    "records {} frames, the folder holds {}",
                    record.frames,
                    sequence.len()
                ),
            ));
        }
        scenes.push(SourceScene { record, sequence });
    }
    Ok((m, sha, scenes))
}

/// Exports `dataset` (a finished simgen output) to `out`; returns what was written.
/// With an existing `out` that holds the same export, nothing is written.
pub fn export(dataset: &Path, out: &Path, options: &ExportOptions) -> rgbd::Result<ExportRecord> {
    if options.fragment_every == 0 {
        return Err(invalid(out, "--fragment-every must be at least 1"));
    }
    if !(options.min_overlap.is_finite() && (0.0..1.0).contains(&options.min_overlap)) {
        return Err(invalid(
            out,
            format!("--min-overlap {} is not in [0, 1)", options.min_overlap),
        ));
    }
    let (manifest, sha, scenes) = read_source(dataset, options)?;
    if matches!(options.layout, Layout::Scannet | Layout::ThreedmatchRgbd)
        && manifest.mode == Mode::Pairs
    {
        return Err(invalid(
            &dataset.join("manifest.json"),
            format!(
                "{:?} is a layout of video sequences, and this dataset is in pairs mode: the loaders that read it (UR&R, BYOC, LLT, PointMBF) pair frame i with frame i + view_spacing of a scene and drop the last possible pair, so pairs-mode scenes give no pair at their default spacing and unrelated pairs at spacing 1. Generate with --mode sequence for them, or export pairs mode as --format threedmatch (its gt.log lists each pair)",
                options.layout
            ),
        ));
    }
    let out = &std::path::absolute(out).map_err(|e| rgbd::Error::io(out, e))?;
    let staging = staging_path(out)?;
    if let Some(previous) = existing_export(out)? {
        if previous.options == *options && previous.source_manifest_sha256 == sha {
            println!(
                "{} already holds this export; nothing written",
                out.display()
            );
            return Ok(previous);
        }
        return Err(invalid(
            out,
            "holds another export (export.json differs: other options or another source); remove it or choose another --out",
        ));
    }
    if staging.exists() {
        // Only a folder this exporter started (it holds the marker) is removed.
        if !staging.join(STAGING_MARKER).exists() {
            return Err(invalid(
                &staging,
                format!(
                    "exists and is not an interrupted simgen export (no {STAGING_MARKER}); move it away"
                ),
            ));
        }
        std::fs::remove_dir_all(&staging).map_err(|e| rgbd::Error::io(&staging, e))?;
    }
    std::fs::create_dir_all(&staging).map_err(|e| rgbd::Error::io(&staging, e))?;
    rgbd::io::atomic_write_bytes(
        &staging.join(STAGING_MARKER),
        b"an unfinished simgen export\n",
    )?;
    let mut record = ExportRecord {
        format: "simgen-export/1".into(),
        options: options.clone(),
        source_manifest_sha256: sha,
        scenes: scenes.iter().map(|s| s.record.name.clone()).collect(),
        missing_scenes: manifest.missing_scenes.clone(),
        frames: 0,
        pairs: 0,
    };
    match options.layout {
        Layout::Scannet => {
            record.frames = super::scannet::write(&scenes, &staging, &options.split_folders)?
        }
        Layout::ThreedmatchRgbd => {
            record.frames =
                super::threedmatch_rgbd::write(&scenes, &staging, &options.split_folders)?
        }
        Layout::Threedmatch => {
            let (frames, pairs) = super::threedmatch::write(&scenes, &staging, options)?;
            record.frames = frames;
            record.pairs = pairs;
        }
    }
    let text = serde_json::to_string_pretty(&record).expect("serialisable") + "\n";
    std::fs::remove_file(staging.join(STAGING_MARKER)).map_err(|e| rgbd::Error::io(&staging, e))?;
    rgbd::io::atomic_write_bytes(&staging.join("export.json"), text.as_bytes())?;
    if out.exists() {
        // Empty (checked by existing_export): make room for the rename.
        std::fs::remove_dir(out).map_err(|e| rgbd::Error::io(out, e))?;
    }
    std::fs::rename(&staging, out).map_err(|e| rgbd::Error::io(out, e))?;
    Ok(record)
}

/// The file that marks a staging folder as this exporter's.
const STAGING_MARKER: &str = ".simgen-export-partial";

/// `<out>.partial`, beside `out` (absolute).
fn staging_path(out: &Path) -> rgbd::Result<PathBuf> {
    let name = out
        .file_name()
        .ok_or_else(|| invalid(out, "--out must name a folder (not / or ..)"))?;
    let mut name = name.to_os_string();
    name.push(".partial");
    Ok(out.with_file_name(name))
}

/// The record of the export already at `out`; `None` when `out` is absent or an empty
/// folder; an error when it holds anything else.
fn existing_export(out: &Path) -> rgbd::Result<Option<ExportRecord>> {
    if !out.exists() {
        return Ok(None);
    }
    if !out.is_dir() {
        return Err(invalid(out, "exists and is not a folder"));
    }
    let mut entries = std::fs::read_dir(out).map_err(|e| rgbd::Error::io(out, e))?;
    if entries.next().is_none() {
        return Ok(None);
    }
    let path = out.join("export.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Err(invalid(
            out,
            "is not empty and holds no export.json: it is not a simgen export; choose an empty or new --out",
        ));
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| invalid(&path, format!("line {}: {e}", e.line())))
}

/// The scenes of each split folder, in order, from the scenes' simgen splits. A scene
/// whose split no folder names is an error (it would be left out silently); a folder
/// whose split has no scene is kept, empty, and logged.
pub(crate) fn scenes_by_folder<'a>(
    scenes: &'a [SourceScene],
    folders: &SplitFolders,
) -> rgbd::Result<BTreeMap<String, Vec<&'a SourceScene>>> {
    if let Some(s) = scenes
        .iter()
        .find(|s| !folders.0.iter().any(|(_, split)| split == &s.record.split))
    {
        return Err(invalid(
            &s.sequence.root.join("scene.json"),
            format!(
                "split {:?} is in no --split-folders entry ({})",
                s.record.split,
                folders
                    .0
                    .iter()
                    .map(|(f, s)| format!("{f}={s}"))
                    .collect::<Vec<_>>()
                    .join(",")
            ),
        ));
    }
    Ok(folders
        .0
        .iter()
        .map(|(folder, split)| {
            let list: Vec<_> = scenes.iter().filter(|s| &s.record.split == split).collect();
            if list.is_empty() {
                log::warn!("split folder {folder} ({split}) has no scene");
            }
            (folder.clone(), list)
        })
        .collect())
}

/// Writes `bytes` to `to`, or hard-links `to` to `from` when `from` holds them already
/// (the second split folder of the same scenes), falling back to a copy.
pub(crate) fn link_or_copy(from: &Path, to: &Path) -> rgbd::Result<()> {
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent).map_err(|e| rgbd::Error::io(parent, e))?;
    }
    if std::fs::hard_link(from, to).is_ok() {
        return Ok(());
    }
    std::fs::copy(from, to)
        .map(|_| ())
        .map_err(|e| rgbd::Error::io(to, e))
}

/// Every file under `dir`, relative to it, sorted.
pub(crate) fn files_under(dir: &Path) -> rgbd::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| rgbd::Error::io(&d, e))? {
            let p = e.map_err(|e| rgbd::Error::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).expect("under dir").to_path_buf());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The frames of a scene, with their ground-truth poses (every simgen frame has one).
pub(crate) fn load_frames(scene: &SourceScene) -> rgbd::Result<Vec<rgbd::RgbdFrame>> {
    (0..scene.sequence.len())
        .map(|i| {
            let f = scene.sequence.load(i)?;
            if f.world_from_camera.is_none() {
                return Err(invalid(
                    &scene.sequence.records[i].depth_path,
                    "frame has no pose in poses.txt",
                ));
            }
            Ok(f)
        })
        .collect()
}
