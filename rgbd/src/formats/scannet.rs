//! The ScanNet export layout (SensReader output), which UR&R, BYOC, LLT and PointMBF
//! load:
//!
//! ```text
//! <scene>/color/<i>.jpg                  colour (1296x968 in ScanNet)
//! <scene>/depth/<i>.png                  16-bit millimetres (640x480)
//! <scene>/pose/<i>.txt                   4x4 camera-to-world
//! <scene>/intrinsic/intrinsic_{color,depth}.txt, extrinsic_{color,depth}.txt (4x4)
//! ```
//!
//! The reader uses the depth intrinsics and resamples colour onto the depth grid on
//! load. Frames whose pose has non-finite entries (ScanNet's `-inf` poses) are dropped,
//! as UR&R does, and the count is noted. Frame ids are the integer file stems, in
//! numeric order. Whole datasets for UR&R are `<root>/{train,valid,test}/scans/<scene>`.

use std::path::Path;

use crate::error::{Error, Result};
use crate::formats::ReadOptions;
use crate::formats::text::{format_matrix, read_pose_matrix};
use crate::frame::RgbdFrame;
use crate::image::{DepthEncoding, write_color, write_depth_png};
use crate::intrinsics::Intrinsics;
use crate::io::atomic_write_bytes;
use crate::pose::Pose;
use crate::sequence::{ColorRegistration, FrameRecord, Sequence, list_files};

/// Opens the ScanNet-layout scene at `root`.
pub fn open(name: &str, root: &Path, options: &ReadOptions) -> Result<Sequence> {
    let depth_dir = root.join("depth");
    let mut depth_files: Vec<(u64, std::path::PathBuf)> = list_files(&depth_dir, &["png"])?
        .into_iter()
        .filter_map(|p| super::simple::stem(&p).parse::<u64>().ok().map(|i| (i, p)))
        .collect();
    depth_files.sort();
    let intrinsics = match options.intrinsics {
        Some(k) => k,
        None => {
            let (_, first) = depth_files
                .first()
                .ok_or_else(|| Error::invalid(&depth_dir, "no depth frames"))?;
            let (w, h) =
                image::image_dimensions(first).map_err(|e| Error::image(first, e.to_string()))?;
            Intrinsics::read_matrix(&root.join("intrinsic/intrinsic_depth.txt"), w, h)?
        }
    };
    let mut records = Vec::with_capacity(depth_files.len());
    let mut dropped = 0;
    for (i, depth_path) in depth_files {
        let color_path = ["jpg", "png"]
            .iter()
            .map(|e| root.join(format!("color/{i}.{e}")))
            .find(|p| p.is_file())
            .ok_or_else(|| Error::invalid(&depth_path, format!("frame {i} has no colour file")))?;
        let pose_path = root.join(format!("pose/{i}.txt"));
        let pose = if options.keep_unposed {
            pose_path
                .is_file()
                .then(|| read_pose_matrix(&pose_path).ok().flatten())
                .flatten()
        } else {
            if !pose_path.is_file() {
                return Err(Error::invalid(
                    &pose_path,
                    format!("frame {i} has no pose file"),
                ));
            }
            let Some(pose) = read_pose_matrix(&pose_path)? else {
                dropped += 1;
                continue;
            };
            Some(pose)
        };
        records.push(FrameRecord {
            id: i.to_string(),
            timestamp: None,
            color_path,
            depth_path,
            world_from_camera: pose,
        });
    }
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
    seq.note_dropped(dropped, "non-finite pose");
    Ok(seq)
}

/// Writes frames as one ScanNet-layout scene under `root` (every file atomically).
///
/// Colour is written as JPEG (quality 95) at the frame's resolution, so colour and depth
/// intrinsics are the same; depth as 16-bit millimetres; a frame without a pose gets
/// ScanNet's `-inf` pose, which readers drop. Frames are numbered 0, 1, ... in order.
pub fn write_scene<'a>(
    root: &Path,
    frames: impl IntoIterator<Item = &'a RgbdFrame>,
) -> Result<usize> {
    let mut count = 0;
    let mut intrinsics = None;
    for (i, frame) in frames.into_iter().enumerate() {
        super::check_writable(root, frame, &mut intrinsics)?;
        write_color(&root.join(format!("color/{i}.jpg")), &frame.color)?;
        write_depth_png(&root.join(format!("depth/{i}.png")), &frame.depth, 1000.0)?;
        let pose_text = match &frame.world_from_camera {
            Some(p) => format_matrix(p),
            None => "-inf -inf -inf -inf\n".repeat(4),
        };
        atomic_write_bytes(&root.join(format!("pose/{i}.txt")), pose_text.as_bytes())?;
        count += 1;
    }
    if let Some(k) = intrinsics {
        let mut m = Pose::identity().matrix();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&k.k_matrix());
        let k_text: String = (0..4)
            .map(|r| {
                let row: Vec<String> = (0..4).map(|c| format!("{:.6}", m[(r, c)])).collect();
                row.join(" ") + "\n"
            })
            .collect();
        let identity = format_matrix(&Pose::identity());
        for (file, text) in [
            ("intrinsic_color.txt", &k_text),
            ("intrinsic_depth.txt", &k_text),
            ("extrinsic_color.txt", &identity),
            ("extrinsic_depth.txt", &identity),
        ] {
            atomic_write_bytes(&root.join("intrinsic").join(file), text.as_bytes())?;
        }
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::room_frame;

    #[test]
    fn writer_round_trips_through_reader() {
        let dir = tempfile::tempdir().unwrap();
        let k = Intrinsics::PRIMESENSE_640X480.resized(80, 60);
        let mut frames: Vec<RgbdFrame> = (0..4).map(|i| room_frame(i, &k, 3.0)).collect();
        frames[2].world_from_camera = None; // written as -inf, dropped on read
        let root = dir.path().join("scene0000_00");
        assert_eq!(write_scene(&root, &frames).unwrap(), 4);
        let seq = open("scene0000_00", &root, &ReadOptions::default()).unwrap();
        assert_eq!(seq.len(), 3);
        assert_eq!(seq.notes, vec!["1 frames dropped: non-finite pose"]);
        assert!((seq.intrinsics.fx - k.fx).abs() < 1e-6 && (seq.intrinsics.cy - k.cy).abs() < 1e-6);
        for (loaded_index, original) in [(0, 0), (1, 1), (2, 3)] {
            let got = seq.load(loaded_index).unwrap();
            let want = &frames[original];
            assert_eq!(got.id, original.to_string());
            assert_eq!(got.depth, want.depth);
            let d = (got.world_from_camera.unwrap().matrix()
                - want.world_from_camera.unwrap().matrix())
            .abs()
            .max();
            assert!(d < 1e-9, "pose differs by {d}");
            let mean_abs: f64 = got
                .color
                .as_raw()
                .iter()
                .zip(want.color.as_raw())
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
                .sum::<f64>()
                / got.color.as_raw().len() as f64;
            assert!(mean_abs < 6.0, "JPEG colour error {mean_abs}");
        }
        // Unposed: the -inf frame stays, without a pose.
        let unposed = ReadOptions {
            keep_unposed: true,
            ..ReadOptions::default()
        };
        let seq = open("scene0000_00", &root, &unposed).unwrap();
        assert_eq!(seq.len(), 4);
        assert!(seq.notes.is_empty());
        assert!(seq.records[2].world_from_camera.is_none());
        assert!(seq.records[3].world_from_camera.is_some());
    }

    #[test]
    fn colour_at_another_resolution_is_resampled_to_depth() {
        let dir = tempfile::tempdir().unwrap();
        let k = Intrinsics::PRIMESENSE_640X480.resized(80, 60);
        let root = dir.path().join("s");
        write_scene(&root, &[room_frame(0, &k, 3.0)]).unwrap();
        let big = image::imageops::resize(
            &crate::image::read_color(&root.join("color/0.jpg")).unwrap(),
            162,
            121,
            image::imageops::FilterType::Triangle,
        );
        write_color(&root.join("color/0.jpg"), &big).unwrap();
        let frame = open("s", &root, &ReadOptions::default())
            .unwrap()
            .load(0)
            .unwrap();
        assert_eq!(frame.color.dimensions(), (80, 60));
    }
}
