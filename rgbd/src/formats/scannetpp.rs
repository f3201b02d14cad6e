//! ScanNet++ iPhone streams, after the official `prepare_iphone_data.py`:
//!
//! ```text
//! <scene>/iphone/rgb/frame_NNNNNN.jpg        colour (1920x1440)
//! <scene>/iphone/depth/frame_NNNNNN.png      16-bit millimetres (256x192)
//! <scene>/iphone/pose_intrinsic_imu.json     {"frame_NNNNNN": {"aligned_pose": 4x4,
//!                                              "pose": 4x4, "intrinsic": 3x3, ...}}
//! ```
//!
//! `aligned_pose` (camera-to-world in the laser-scan frame, OpenCV axes) is the ground
//! truth. The intrinsics are for the colour image; depth has the same 4:3 field of view,
//! so the depth intrinsics are the colour ones resized to the depth grid, and colour is
//! resampled onto the depth grid on load. Frames without a depth file or a finite
//! aligned pose are dropped, and the count is noted.

use std::path::Path;

use serde_json::Value;

use crate::error::{Error, Result, read_text};
use crate::formats::ReadOptions;
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::pose::Pose;
use crate::sequence::{ColorRegistration, FrameRecord, Sequence, list_files};

/// Opens the scene at `root` (the folder holding `iphone/`).
pub fn open(name: &str, root: &Path, options: &ReadOptions) -> Result<Sequence> {
    let iphone = root.join("iphone");
    let json_path = iphone.join("pose_intrinsic_imu.json");
    let json: Value = serde_json::from_str(&read_text(&json_path)?)
        .map_err(|e| Error::parse(&json_path, e.line(), e.to_string()))?;
    let table = json
        .as_object()
        .ok_or_else(|| Error::invalid(&json_path, "expected an object keyed by frame"))?;
    let colors = list_files(&iphone.join("rgb"), &["jpg", "png"])?;
    let mut records = Vec::new();
    let mut dropped = 0;
    let mut color_intrinsics: Option<[f64; 4]> = None;
    for color_path in colors {
        let id = super::simple::stem(&color_path);
        let depth_path = iphone.join("depth").join(format!("{id}.png"));
        let entry = table.get(&id);
        let pose = entry
            .and_then(|e| e.get("aligned_pose"))
            .and_then(matrix4)
            .and_then(|m| Pose::from_row_major(&m).ok());
        if !depth_path.is_file() || (pose.is_none() && !options.keep_unposed) {
            dropped += 1;
            continue;
        }
        if color_intrinsics.is_none() {
            color_intrinsics = entry
                .and_then(|e| e.get("intrinsic"))
                .and_then(matrix3)
                .map(|k| [k[0], k[4], k[2], k[5]]);
        }
        records.push(FrameRecord {
            id,
            timestamp: entry
                .and_then(|e| e.get("timestamp"))
                .and_then(Value::as_f64),
            color_path,
            depth_path,
            world_from_camera: pose,
        });
    }
    let intrinsics = match options.intrinsics {
        Some(k) => k,
        None => {
            let [fx, fy, cx, cy] = color_intrinsics
                .ok_or_else(|| Error::invalid(&json_path, "no frame has an `intrinsic` matrix"))?;
            let first = records
                .first()
                .ok_or_else(|| Error::invalid(root, "sequence has no frames"))?;
            let (cw, ch) = image::image_dimensions(&first.color_path)
                .map_err(|e| Error::image(&first.color_path, e.to_string()))?;
            let (dw, dh) = image::image_dimensions(&first.depth_path)
                .map_err(|e| Error::image(&first.depth_path, e.to_string()))?;
            Intrinsics {
                fx,
                fy,
                cx,
                cy,
                width: cw,
                height: ch,
            }
            .resized(dw, dh)
        }
    };
    let mut seq = Sequence::new(
        name,
        root,
        intrinsics,
        options
            .depth
            .clone()
            .unwrap_or_else(DepthEncoding::millimetres),
        ColorRegistration::ResampleToDepth,
        records,
    )?;
    seq.note_dropped(dropped, "no depth file or no finite aligned_pose");
    Ok(seq)
}

fn numbers(v: &Value) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    for row in v.as_array()? {
        match row {
            Value::Array(r) => {
                for x in r {
                    out.push(x.as_f64()?);
                }
            }
            x => out.push(x.as_f64()?),
        }
    }
    Some(out)
}

fn matrix4(v: &Value) -> Option<[f64; 16]> {
    numbers(v)?.try_into().ok()
}

fn matrix3(v: &Value) -> Option<[f64; 9]> {
    numbers(v)?.try_into().ok()
}

/// Writes frames as one ScanNet++ iPhone scene under `root` (`root/iphone/`), every file
/// atomically: `rgb/frame_NNNNNN.jpg` (JPEG at the frame's resolution), `depth/`
/// (16-bit millimetres) and `pose_intrinsic_imu.json`, one frame per line, with its
/// `aligned_pose` (camera-to-world; none for a frame without a pose, which readers
/// drop) and `intrinsic` (the frame's: colour and depth share its grid). Frames are
/// numbered 0, 1, ... in order and must share the first one's intrinsics. Returns the
/// frames written.
pub fn write_scene<'a>(
    root: &Path,
    frames: impl IntoIterator<Item = &'a crate::frame::RgbdFrame>,
) -> Result<usize> {
    let iphone = root.join("iphone");
    let mut first = None;
    let mut entries = Vec::new();
    for (i, frame) in frames.into_iter().enumerate() {
        super::check_writable(root, frame, &mut first)?;
        let id = format!("frame_{i:06}");
        crate::image::write_color(&iphone.join(format!("rgb/{id}.jpg")), &frame.color)?;
        crate::image::write_depth_png(
            &iphone.join(format!("depth/{id}.png")),
            &frame.depth,
            1000.0,
        )?;
        let k = frame.intrinsics;
        let mut entry = serde_json::json!({
            "intrinsic": [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]],
        });
        if let Some(pose) = &frame.world_from_camera {
            let m = pose.row_major();
            entry["aligned_pose"] = (0..4).map(|r| m[4 * r..4 * r + 4].to_vec()).collect();
        }
        entries.push(format!("{}: {entry}", Value::from(id)));
    }
    let text = format!("{{\n{}\n}}\n", entries.join(",\n"));
    crate::io::atomic_write_bytes(&iphone.join("pose_intrinsic_imu.json"), text.as_bytes())?;
    Ok(entries.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{write_color, write_depth_png};
    use crate::synthetic::room_frame;

    /// What `write_scene` writes, `open` reads back: the posed frames, depth to the
    /// millimetre, the intrinsics and the poses to 1e-9; the unposed frame is dropped.
    #[test]
    fn written_scenes_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("0a5c013435");
        let k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
        let mut frames: Vec<_> = (0..3).map(|i| room_frame(i, &k, 2.0)).collect();
        frames[1].world_from_camera = None;
        assert_eq!(write_scene(&root, &frames).unwrap(), 3);
        let json = std::fs::read_to_string(root.join("iphone/pose_intrinsic_imu.json")).unwrap();
        assert_eq!(json.lines().count(), 5, "one frame per line: {json}");
        let seq = open("0a5c013435", &root, &ReadOptions::default()).unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.notes.len(), 1);
        assert_eq!(seq.intrinsics, k);
        for (loaded, written) in [(0, &frames[0]), (1, &frames[2])] {
            let f = seq.load(loaded).unwrap();
            assert_eq!(f.depth, written.depth);
            let (a, b) = (
                f.world_from_camera.unwrap(),
                written.world_from_camera.unwrap(),
            );
            assert!((a.matrix() - b.matrix()).abs().max() < 1e-9);
        }
    }

    #[test]
    fn reads_frames_with_aligned_poses_and_scaled_intrinsics() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("0a5c013435");
        let depth_k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
        let color_k = depth_k.resized(192, 144);
        let mut json = serde_json::Map::new();
        for i in 0..3 {
            let f = room_frame(i, &depth_k, 2.0);
            let id = format!("frame_{i:06}");
            let big =
                image::imageops::resize(&f.color, 192, 144, image::imageops::FilterType::Triangle);
            write_color(&root.join(format!("iphone/rgb/{id}.jpg")), &big).unwrap();
            if i != 1 {
                write_depth_png(
                    &root.join(format!("iphone/depth/{id}.png")),
                    &f.depth,
                    1000.0,
                )
                .unwrap();
            }
            let m = f.world_from_camera.unwrap().matrix();
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|r| (0..4).map(|c| m[(r, c)]).collect())
                .collect();
            json.insert(
                id,
                serde_json::json!({
                    "aligned_pose": rows,
                    "intrinsic": [[color_k.fx, 0.0, color_k.cx], [0.0, color_k.fy, color_k.cy], [0.0, 0.0, 1.0]],
                    "timestamp": i as f64 * 0.0167,
                }),
            );
        }
        std::fs::write(
            root.join("iphone/pose_intrinsic_imu.json"),
            Value::Object(json).to_string(),
        )
        .unwrap();
        let seq = open("0a5c013435", &root, &ReadOptions::default()).unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.notes.len(), 1);
        assert!((seq.intrinsics.fx - depth_k.fx).abs() < 1e-9);
        assert!((seq.intrinsics.cx - depth_k.cx).abs() < 1e-9);
        let f = seq.load(1).unwrap();
        assert_eq!(f.id, "frame_000002");
        assert_eq!(f.color.dimensions(), (64, 48));
        assert_eq!(f.depth, room_frame(2, &depth_k, 2.0).depth);
    }
}
