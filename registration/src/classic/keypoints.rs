//! SIFT keypoints lifted to 3-D: [`super::sift`] features of both grey images, brute-force
//! L2 nearest neighbours with Lowe's ratio test, and the matched pixels back-projected
//! with their depth. The caller runs RANSAC on the 3-D matches and a Kabsch refit on the
//! inliers.
//!
//! (An ORB/BRIEF front end lived here until SIFT replaced it: on ICL-NUIM's 20 pairs at
//! 20 frames it scored 80 % at 5 deg against SIFT's 100 %, and 23.5 % against 52.9 % on
//! the 17 pairs at 50 frames.)

use nalgebra::Point3;
use rgbd::image::is_valid_depth;
use rgbd::{Correspondence, RgbdFrame};

/// Settings of the SIFT front end.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiftMatchConfig {
    /// The detector and descriptor (OpenCV's defaults).
    pub sift: super::sift::SiftConfig,
    /// Lowe's ratio between the best and second-best L2 distances.
    pub ratio: f32,
    /// Fewer depth-backed matches than this is a failure (METHOD-SOURCES.md §11: 6).
    pub min_matches: usize,
}

impl Default for SiftMatchConfig {
    fn default() -> Self {
        SiftMatchConfig {
            sift: super::sift::SiftConfig::default(),
            ratio: 0.8,
            min_matches: 6,
        }
    }
}

/// SIFT features of a frame whose keypoint (rounded to its pixel) has a valid depth,
/// with that 3-D point.
fn sift_features(
    frame: &RgbdFrame,
    config: &super::sift::SiftConfig,
) -> Vec<(Point3<f32>, [f32; super::sift::SIFT_DESCRIPTOR_LEN])> {
    let grey = super::sift::opencv_grey(&frame.color);
    let (kps, descriptors) = super::sift::detect_and_describe(&grey, config);
    let (w, h) = (frame.depth.width as f32, frame.depth.height as f32);
    kps.iter()
        .zip(descriptors)
        .filter_map(|(kp, d)| {
            let (u, v) = (kp.x.round_ties_even(), kp.y.round_ties_even());
            if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
                return None;
            }
            let z = frame.depth.get(u as u32, v as u32);
            is_valid_depth(z).then(|| {
                let p = frame
                    .intrinsics
                    .backproject(f64::from(u), f64::from(v), f64::from(z));
                (p.cast(), d)
            })
        })
        .collect()
}

/// Depth-backed SIFT matches from `src` to `reference` that pass the ratio test (brute
/// force, as OpenCV's `BFMatcher(NORM_L2).knnMatch(k = 2)`). The weight is
/// `1 - best / second`.
pub fn match_sift(
    reference: &RgbdFrame,
    src: &RgbdFrame,
    config: &SiftMatchConfig,
) -> Vec<Correspondence> {
    let fr = sift_features(reference, &config.sift);
    let fs = sift_features(src, &config.sift);
    let sq =
        |a: &[f32], b: &[f32]| -> f32 { a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum() };
    fs.iter()
        .filter_map(|(ps, ds)| {
            let mut best = (f32::INFINITY, usize::MAX);
            let mut second = f32::INFINITY;
            for (j, (_, dr)) in fr.iter().enumerate() {
                let d = sq(ds, dr);
                if d < best.0 {
                    second = best.0;
                    best = (d, j);
                } else if d < second {
                    second = d;
                }
            }
            let (d1, d2) = (best.0.sqrt(), second.sqrt());
            (best.1 != usize::MAX && d1 < config.ratio * d2).then(|| Correspondence {
                src: *ps,
                reference: fr[best.1].0,
                weight: 1.0 - d1 / d2.max(f32::MIN_POSITIVE),
            })
        })
        .collect()
}
