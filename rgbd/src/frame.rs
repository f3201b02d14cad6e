//! One RGB-D frame.

use crate::cloud::PointCloud;
use crate::geometry::backproject::backproject;
use crate::image::{ColorImage, DepthImage};
use crate::intrinsics::Intrinsics;
use crate::pose::Pose;

/// A registered colour + depth frame.
///
/// Colour and depth have the same size, and `intrinsics` describe both. Readers of
/// layouts whose colour is stored at another resolution (ScanNet) resample the colour to
/// the depth grid when they load a frame.
#[derive(Clone, Debug)]
pub struct RgbdFrame {
    /// Identifier within its sequence (a frame number or a timestamp, as text).
    pub id: String,
    /// Seconds, if the layout records time.
    pub timestamp: Option<f64>,
    /// 8-bit sRGB colour.
    pub color: ColorImage,
    /// Z-depth in metres, 0 = invalid.
    pub depth: DepthImage,
    /// Camera intrinsics of both images.
    pub intrinsics: Intrinsics,
    /// Camera-to-world pose, if known.
    pub world_from_camera: Option<Pose>,
}

/// Why a frame's images and intrinsics do not fit together ([`RgbdFrame::check_sizes`]);
/// sizes are `[width, height]` in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SizeMismatch {
    /// Colour and depth differ in size.
    #[error(
        "colour is {}x{} but depth is {}x{}; they must be registered at the same size",
        .color[0], .color[1], .depth[0], .depth[1]
    )]
    ColorDepth {
        /// The colour image's size.
        color: [u32; 2],
        /// The depth image's size.
        depth: [u32; 2],
    },
    /// The intrinsics are for another image size.
    #[error(
        "depth is {}x{} but the intrinsics are for {}x{}",
        .depth[0], .depth[1], .intrinsics[0], .intrinsics[1]
    )]
    DepthIntrinsics {
        /// The depth image's size.
        depth: [u32; 2],
        /// The size the intrinsics are for.
        intrinsics: [u32; 2],
    },
}

impl RgbdFrame {
    /// Checks the sizes of colour, depth and intrinsics agree.
    pub fn check_sizes(&self) -> Result<(), SizeMismatch> {
        let (cw, ch) = self.color.dimensions();
        let depth = [self.depth.width, self.depth.height];
        if [cw, ch] != depth {
            return Err(SizeMismatch::ColorDepth {
                color: [cw, ch],
                depth,
            });
        }
        let intrinsics = [self.intrinsics.width, self.intrinsics.height];
        if depth != intrinsics {
            return Err(SizeMismatch::DepthIntrinsics { depth, intrinsics });
        }
        Ok(())
    }

    /// The valid-depth pixels back-projected into the camera frame, with colours.
    pub fn point_cloud(&self) -> PointCloud {
        backproject(&self.depth, &self.intrinsics, Some(&self.color))
    }
}
