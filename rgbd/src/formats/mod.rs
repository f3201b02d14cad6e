//! Readers and writers for the RGB-D layouts users bring and other codebases read.
//! One adapter per file.

pub mod log;
pub mod redwood;
pub mod scannet;
pub mod scannetpp;
pub mod seven_scenes;
pub mod simple;
pub(crate) mod text;
pub mod tum;

use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;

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
