//! SIFT (Lowe 2004) as OpenCV 4 computes it (`cv::SIFT::create()` with its defaults), so
//! that the paper's classic SIFT row can be reproduced without linking OpenCV: the
//! same grey conversion, doubled base image (first octave -1, assumed blur 0.5), Gaussian
//! pyramid of `layers + 3` images per octave, DoG extrema with the contrast and edge tests
//! after at most 5 sub-pixel steps, a 36-bin orientation histogram (peaks at 80 % of the
//! highest, one keypoint per peak) and the 4x4x8 descriptor with trilinear votes, a
//! clamp at 0.2 and bytes scaled to 512.
//!
//! Conventions are OpenCV's, since this module is compared with it
//! (`registration/reference/sift_reference.py`): pixel centres at integer coordinates,
//! images as `f32` grey levels in 0-255, `BORDER_REFLECT_101` at image borders, angles in
//! degrees measured as OpenCV's `KeyPoint::angle` (clockwise in the image, y down), sizes
//! as `KeyPoint::size` (a diameter) and the octave packed as `KeyPoint::octave`.
//! Keypoints come sorted and de-duplicated as `KeyPointsFilter::removeDuplicatedSorted`
//! leaves them.
//!
//! The one approximation OpenCV makes on purpose, `cv::fastAtan2` (about 0.3 deg error),
//! is reproduced, since the orientation bins round its output.
//!
//! Rooms: the grey image, blur and resampling (`image`), the scale-space pyramids,
//! extrema and orientations (`extrema`), and the descriptor (`descriptor`).

mod descriptor;
mod extrema;
mod image;

pub use self::image::{Plane, fast_atan2_deg, opencv_grey};
use descriptor::descriptor;
use extrema::{Pyramids, find_extrema};

/// Descriptor length: 4 x 4 cells x 8 orientations.
pub const SIFT_DESCRIPTOR_LEN: usize = 128;

pub(super) const INIT_SIGMA: f32 = 0.5;
pub(super) const IMG_BORDER: usize = 5;
pub(super) const MAX_INTERP_STEPS: usize = 5;
pub(super) const ORI_HIST_BINS: usize = 36;
pub(super) const ORI_SIG_FCTR: f32 = 1.5;
pub(super) const ORI_RADIUS: f32 = 3.0 * ORI_SIG_FCTR;
pub(super) const ORI_PEAK_RATIO: f32 = 0.8;
pub(super) const DESCR_WIDTH: usize = 4;
pub(super) const DESCR_HIST_BINS: usize = 8;
pub(super) const DESCR_SCL_FCTR: f32 = 3.0;
pub(super) const DESCR_MAG_THR: f32 = 0.2;
pub(super) const INT_DESCR_FCTR: f32 = 512.0;

/// SIFT's settings, OpenCV's defaults.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiftConfig {
    /// Keep the strongest this many keypoints (0: all), as OpenCV's `nfeatures`.
    pub max_features: usize,
    /// Scales per octave (3).
    pub octave_layers: usize,
    /// DoG contrast threshold (0.04), divided by `octave_layers` as in OpenCV.
    pub contrast_threshold: f32,
    /// Principal-curvature ratio bound (10).
    pub edge_threshold: f32,
    /// Blur of the first scale of each octave (1.6).
    pub sigma: f32,
}

impl Default for SiftConfig {
    fn default() -> Self {
        SiftConfig {
            max_features: 0,
            octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
        }
    }
}

/// One keypoint, in OpenCV's `cv::KeyPoint` conventions.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SiftKeypoint {
    /// Column, pixels (pixel centres at integers).
    pub x: f32,
    /// Row, pixels.
    pub y: f32,
    /// Diameter of the meaningful neighbourhood, pixels.
    pub size: f32,
    /// Orientation, degrees in [0, 360).
    pub angle_deg: f32,
    /// |DoG| at the interpolated extremum.
    pub response: f32,
    /// Octave + (layer << 8) + (sub-layer offset << 16), octave -1 for the doubled image.
    pub octave: i32,
}

/// OpenCV's `KeyPoint12_LessThan` order, then `removeDuplicatedSorted`.
fn sort_and_dedup(kps: &mut Vec<SiftKeypoint>) {
    use std::cmp::Ordering;
    let key = |a: &SiftKeypoint, b: &SiftKeypoint| -> Ordering {
        a.x.total_cmp(&b.x)
            .then(a.y.total_cmp(&b.y))
            .then(b.size.total_cmp(&a.size))
            .then(a.angle_deg.total_cmp(&b.angle_deg))
            .then(b.response.total_cmp(&a.response))
            .then(b.octave.cmp(&a.octave))
    };
    kps.sort_by(key);
    kps.dedup_by(|b, a| a.x == b.x && a.y == b.y && a.size == b.size && a.angle_deg == b.angle_deg);
}

/// Keypoints and their 128-value descriptors (integers 0-255 stored as `f32`, as
/// OpenCV's `CV_32F` SIFT descriptors) of a grey image.
pub fn detect_and_describe(
    grey: &Plane,
    config: &SiftConfig,
) -> (Vec<SiftKeypoint>, Vec<[f32; SIFT_DESCRIPTOR_LEN]>) {
    if grey.width < 2 || grey.height < 2 {
        return (Vec::new(), Vec::new());
    }
    let pyr = Pyramids::build(grey, config);
    let mut kps = find_extrema(&pyr, config);
    sort_and_dedup(&mut kps);
    if config.max_features > 0 && kps.len() > config.max_features {
        // `retainBest`: the strongest, keeping every keypoint tied with the last one kept.
        let mut responses: Vec<f32> = kps.iter().map(|k| k.response).collect();
        responses.sort_by(|a, b| b.total_cmp(a));
        let cut = responses[config.max_features - 1];
        kps.retain(|k| k.response >= cut);
    }
    let descriptors = kps
        .iter()
        .map(|kp| {
            let octave = (kp.octave & 255) as usize;
            let layer = ((kp.octave >> 8) & 255) as usize;
            let scale = 1.0 / (1u32 << octave) as f32;
            let mut angle = 360.0 - kp.angle_deg;
            if (angle - 360.0).abs() < f32::EPSILON {
                angle = 0.0;
            }
            descriptor(
                pyr.gauss(octave, layer),
                kp.x * scale,
                kp.y * scale,
                angle,
                kp.size * scale * 0.5,
            )
        })
        .collect();
    // Back from the doubled image (first octave -1) to input pixels.
    for kp in kps.iter_mut() {
        kp.octave = (kp.octave & !255) | ((kp.octave - 1) & 255);
        kp.x *= 0.5;
        kp.y *= 0.5;
        kp.size *= 0.5;
    }
    (kps, descriptors)
}

#[cfg(test)]
mod tests;
