//! Readers and writers for the RGB-D layouts users bring and other codebases read.
//! One adapter per file; [`Format`] names them and dispatches to them, so a new layout
//! is its file plus a variant here (and its paragraph in the registry's schema doc).

pub mod log;
pub mod redwood;
pub mod scannet;
pub mod scannetpp;
pub mod seven_scenes;
pub mod simple;
pub(crate) mod text;
pub mod tum;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::sequence::Sequence;

/// The on-disk layouts the toolkit reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// `color/ depth/ poses.txt intrinsics.txt` (the shared samples).
    Simple,
    /// TUM RGB-D (`rgb.txt depth.txt groundtruth.txt`).
    Tum,
    /// 7-Scenes (`seq-XX/frame-XXXXXX.*`).
    SevenScenes,
    /// 3DMatch RGB-D (the 7-Scenes layout plus `camera-intrinsics.txt`).
    ThreedmatchRgbd,
    /// ScanNet export (`color/ depth/ pose/ intrinsic/`).
    Scannet,
    /// Redwood / Open3D (`color|image/ depth/ trajectory.log`).
    Redwood,
    /// ScanNet++ iPhone streams (`iphone/{rgb,depth}/ pose_intrinsic_imu.json`).
    ScannetppIphone,
}

impl Format {
    /// The name used in `datasets.toml`.
    pub fn name(self) -> &'static str {
        match self {
            Format::Simple => "simple",
            Format::Tum => "tum",
            Format::SevenScenes => "seven-scenes",
            Format::ThreedmatchRgbd => "threedmatch-rgbd",
            Format::Scannet => "scannet",
            Format::Redwood => "redwood",
            Format::ScannetppIphone => "scannetpp-iphone",
        }
    }

    /// True when a scene folder holds several sequences (`seq-XX/`).
    pub fn has_subsequences(self) -> bool {
        matches!(self, Format::SevenScenes | Format::ThreedmatchRgbd)
    }

    /// Opens the sequence at `root` with this layout's reader.
    pub fn open(self, name: &str, root: &Path, options: &ReadOptions) -> Result<Sequence> {
        match self {
            Format::Simple => simple::open(name, root, options),
            Format::Tum => tum::open(name, root, options),
            Format::SevenScenes | Format::ThreedmatchRgbd => {
                seven_scenes::open(name, root, options)
            }
            Format::Scannet => scannet::open(name, root, options),
            Format::Redwood => redwood::open(name, root, options),
            Format::ScannetppIphone => scannetpp::open(name, root, options),
        }
    }

    /// The depth decoding the layout's reader uses at `root` when an entry overrides
    /// none of it; an entry's overrides replace its fields one by one.
    pub fn default_depth(self, root: &Path) -> Result<DepthEncoding> {
        Ok(match self {
            Format::Tum => DepthEncoding {
                scale: tum::DEPTH_SCALE,
                ..DepthEncoding::millimetres()
            },
            Format::SevenScenes | Format::ThreedmatchRgbd => seven_scenes::depth_encoding(),
            Format::Simple => simple::depth_encoding(root)?,
            Format::Scannet | Format::Redwood | Format::ScannetppIphone => {
                DepthEncoding::millimetres()
            }
        })
    }
}

/// Overrides a dataset entry gives a reader (each reader has its layout's defaults).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// Intrinsics to use instead of the layout's own file or default.
    pub intrinsics: Option<Intrinsics>,
    /// Depth decoding to use instead of the layout's default.
    pub depth: Option<DepthEncoding>,
    /// A layout-specific file to read poses from (relative to the sequence root), e.g.
    /// Redwood's `trajectory.log`.
    pub pose_file: Option<std::path::PathBuf>,
    /// Keep every frame with colour and depth, whatever its pose (missing, non-finite,
    /// not associated), instead of dropping frames without a usable one: the frames of
    /// an unposed sequence, so that which frames exist never depends on ground truth.
    /// The simple layout then lists its frames from `color/` and `depth/`, not from
    /// `poses.txt`.
    pub keep_unposed: bool,
}

/// What every writer of a one-camera layout checks of each frame it writes: colour and
/// depth of one size, and the intrinsics of the first frame (`first` holds them once
/// seen). The error names `root` and the frame.
pub(crate) fn check_writable(
    root: &Path,
    frame: &crate::frame::RgbdFrame,
    first: &mut Option<Intrinsics>,
) -> Result<()> {
    use crate::error::Error;
    frame
        .check_sizes()
        .map_err(|m| Error::invalid(root, format!("frame {}: {m}", frame.id)))?;
    match first {
        None => *first = Some(frame.intrinsics),
        Some(k) if *k != frame.intrinsics => {
            return Err(Error::invalid(
                root,
                format!(
                    "frame {}: intrinsics differ from the first frame's",
                    frame.id
                ),
            ));
        }
        Some(_) => {}
    }
    Ok(())
}
