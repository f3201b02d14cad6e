//! The lines bench exchanges with external registration programs (bench's `--external`
//! and `--external-worker`, `bench export`, `f2m serve`): one [`PairLine`] per pair in,
//! one [`AnswerLine`] per pair out, each a JSON object on one line. Both sides of every
//! program the toolkit ships read and write them through these types.
//!
//! A pair line names the pair's four images (colour PNG; depth as a 16-bit PNG with
//! [`PairLine::depth_scale`] raw units per metre, 0 invalid), the intrinsics they share
//! and, in `bench export`'s lists only, the ground truth. Its keys are written sorted.
//! An answer carries `est_ref_from_src` (row-major 4x4, mapping source-camera points
//! into the reference camera, OpenCV axes, metres) or an `error`, and optionally the
//! method's own `seconds`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::image::{DepthEncoding, read_color, read_depth, write_color, write_depth_png};
use crate::{FramePair, Intrinsics, Pose, RgbdFrame};

/// One pair handed to a program.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairLine {
    /// The pair's id, repeated in its answer.
    pub pair_id: String,
    /// Reference colour image.
    pub ref_color: PathBuf,
    /// Reference depth image.
    pub ref_depth: PathBuf,
    /// Source colour image.
    pub src_color: PathBuf,
    /// Source depth image.
    pub src_depth: PathBuf,
    /// Raw depth units per metre.
    pub depth_scale: f64,
    /// Intrinsics of all four images.
    pub intrinsics: Intrinsics,
    /// Ground truth, in `bench export`'s lists only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_ref_from_src: Option<Pose>,
}

impl PairLine {
    /// Writes the frames of `pair` into `dir` (`{ref,src}_{color,depth}.png`, depth at
    /// `depth_scale`) and returns their line, without ground truth.
    pub fn write(dir: &Path, pair_id: &str, pair: &FramePair, depth_scale: f64) -> Result<Self> {
        let mut paths = Vec::new();
        for (tag, frame) in [("ref", &pair.ref_frame), ("src", &pair.src_frame)] {
            let color = dir.join(format!("{tag}_color.png"));
            let depth = dir.join(format!("{tag}_depth.png"));
            write_color(&color, &frame.color)?;
            write_depth_png(&depth, &frame.depth, depth_scale)?;
            paths.push((color, depth));
        }
        let [(ref_color, ref_depth), (src_color, src_depth)]: [(PathBuf, PathBuf); 2] =
            paths.try_into().expect("two frames");
        Ok(PairLine {
            pair_id: pair_id.to_string(),
            ref_color,
            ref_depth,
            src_color,
            src_depth,
            depth_scale,
            intrinsics: pair.src_frame.intrinsics,
            gt_ref_from_src: None,
        })
    }

    /// The line's JSON, keys sorted at every level, without a newline.
    pub fn to_json(&self) -> String {
        serde_json::to_value(self)
            .expect("serialisable")
            .to_string()
    }

    /// Loads the pair the line names: frames `ref` and `src`, without poses (so without
    /// ground truth).
    pub fn load(&self) -> Result<FramePair> {
        let encoding = DepthEncoding {
            scale: self.depth_scale,
            ..DepthEncoding::millimetres()
        };
        let frame = |id: &str, color: &Path, depth: &Path| -> Result<RgbdFrame> {
            let frame = RgbdFrame {
                id: id.to_string(),
                timestamp: None,
                color: read_color(color)?,
                depth: read_depth(depth, &encoding)?,
                intrinsics: self.intrinsics,
                world_from_camera: None,
            };
            frame
                .check_sizes()
                .map_err(|m| crate::Error::invalid(depth, m.to_string()))?;
            Ok(frame)
        };
        Ok(FramePair::new(
            frame("ref", &self.ref_color, &self.ref_depth)?,
            frame("src", &self.src_color, &self.src_depth)?,
        ))
    }
}

/// One program's answer for a pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnswerLine {
    /// The pair's id, as its line gave it.
    pub pair_id: String,
    /// The estimate (row-major 4x4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub est_ref_from_src: Option<[[f64; 4]; 4]>,
    /// Why there is no estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The method's own time, without process start-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
}

impl AnswerLine {
    /// An estimate for `pair_id`.
    pub fn estimate(pair_id: &str, est_ref_from_src: &Pose, seconds: f64) -> Self {
        let m = est_ref_from_src.row_major();
        AnswerLine {
            pair_id: pair_id.to_string(),
            est_ref_from_src: Some(std::array::from_fn(|r| {
                std::array::from_fn(|c| m[4 * r + c])
            })),
            error: None,
            seconds: Some(seconds),
        }
    }

    /// A failure for `pair_id`.
    pub fn failure(pair_id: &str, error: String, seconds: f64) -> Self {
        AnswerLine {
            pair_id: pair_id.to_string(),
            est_ref_from_src: None,
            error: Some(error),
            seconds: Some(seconds),
        }
    }

    /// The line's JSON, without a newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("serialisable")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::room_frame;

    /// A written pair loads back: depth to the 0.2 mm step of scale 5000, colour
    /// exactly, the intrinsics, and no ground truth; its JSON has sorted keys and
    /// parses back to the same line.
    #[test]
    fn a_written_pair_line_loads_back() {
        let dir = tempfile::tempdir().unwrap();
        let k = Intrinsics::PRIMESENSE_640X480.resized(32, 24);
        let pair = FramePair::new(room_frame(0, &k, 2.0), room_frame(3, &k, 2.0));
        let line = PairLine::write(dir.path(), "p:0:3", &pair, 5000.0).unwrap();
        let json = line.to_json();
        assert!(
            json.starts_with("{\"depth_scale\":5000.0,\"intrinsics\":{\"cx\":"),
            "{json}"
        );
        assert!(!json.contains("gt_ref_from_src"));
        assert_eq!(serde_json::from_str::<PairLine>(&json).unwrap(), line);
        let loaded = line.load().unwrap();
        assert_eq!(loaded.gt_ref_from_src, None);
        assert_eq!(loaded.src_frame.color, pair.src_frame.color);
        assert_eq!(loaded.ref_frame.intrinsics, k);
        let worst = (0..k.width * k.height)
            .map(|i| {
                let (u, v) = (i % k.width, i / k.width);
                (loaded.src_frame.depth.get(u, v) - pair.src_frame.depth.get(u, v)).abs()
            })
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4 + 1e-6, "{worst}");
        // A missing image is named.
        std::fs::remove_file(&line.src_depth).unwrap();
        let err = line.load().unwrap_err().to_string();
        assert!(err.contains("src_depth.png"), "{err}");
    }

    #[test]
    fn answers_carry_an_estimate_or_an_error() {
        let p = Pose::from_row_major(&[
            0.0, -1.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 1.0,
        ])
        .unwrap();
        let a = AnswerLine::estimate("x", &p, 0.5);
        // serde_json's default number parser may read a digit string 1 ULP off, so the
        // estimate comes back to 1e-12, not bit for bit.
        let back: AnswerLine = serde_json::from_str(&a.to_json()).unwrap();
        assert_eq!(
            (&back.pair_id, back.seconds, &back.error),
            (&a.pair_id, a.seconds, &a.error)
        );
        let m = Pose::try_from(back.est_ref_from_src.unwrap())
            .unwrap()
            .matrix();
        assert!((m - p.matrix()).abs().max() < 1e-12);
        assert_eq!(
            AnswerLine::failure("x", "no depth".into(), 0.0).to_json(),
            r#"{"pair_id":"x","error":"no depth","seconds":0.0}"#
        );
    }
}
