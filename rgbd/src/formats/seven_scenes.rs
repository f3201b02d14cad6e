//! 7-Scenes and 3DMatch RGB-D: a scene folder of `seq-XX/` sequences holding
//! `frame-XXXXXX.color.png`, `frame-XXXXXX.depth.png` (16-bit millimetres; 0 and 65535
//! invalid) and `frame-XXXXXX.pose.txt` (4x4 camera-to-world). Intrinsics come from the
//! scene's `camera-intrinsics.txt` (3DMatch) or default to 585/585/320/240 (7-Scenes).
//!
//! Rotations are re-orthonormalised (7-Scenes poses drift from orthonormal); frames
//! with a non-finite pose are dropped, as UR&R does, and the count is noted.

use std::path::Path;

use crate::error::{Error, Result};
use crate::formats::ReadOptions;
use crate::formats::text::read_pose_matrix;
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::sequence::{ColorRegistration, FrameRecord, Sequence, list_files};

/// The intrinsics usually shipped for 7-Scenes (and by 3DMatch for its 7-Scenes scenes).
pub const SEVEN_SCENES_INTRINSICS: Intrinsics = Intrinsics {
    fx: 585.0,
    fy: 585.0,
    cx: 320.0,
    cy: 240.0,
    width: 640,
    height: 480,
};

/// The default depth decoding: millimetres, 0 and 65535 invalid.
pub fn depth_encoding() -> DepthEncoding {
    DepthEncoding {
        scale: 1000.0,
        invalid: vec![0, 65535],
        max_depth_m: None,
    }
}

/// The `seq-XX` folders of a scene, sorted.
pub fn sequence_names(scene_root: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(scene_root)
        .map_err(|e| Error::io(scene_root, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("seq-"))
        .collect();
    names.sort();
    Ok(names)
}

/// Opens one sequence folder `seq_root` (its parent is the scene folder).
pub fn open(name: &str, seq_root: &Path, options: &ReadOptions) -> Result<Sequence> {
    let scene_root = seq_root.parent().unwrap_or(seq_root);
    let intrinsics = match options.intrinsics {
        Some(k) => k,
        None => {
            let file = scene_root.join("camera-intrinsics.txt");
            if file.exists() {
                Intrinsics::read_matrix(&file, 640, 480)?
            } else {
                SEVEN_SCENES_INTRINSICS
            }
        }
    };
    let mut records = Vec::new();
    let mut dropped = 0;
    for color_path in list_files(seq_root, &["png", "jpg"])? {
        let file = color_path.file_name().unwrap_or_default().to_string_lossy();
        let Some(stem) = file
            .strip_suffix(".color.png")
            .or_else(|| file.strip_suffix(".color.jpg"))
        else {
            continue;
        };
        let depth_path = seq_root.join(format!("{stem}.depth.png"));
        let pose_path = seq_root.join(format!("{stem}.pose.txt"));
        let required: &[&std::path::PathBuf] = if options.keep_unposed {
            &[&depth_path]
        } else {
            &[&depth_path, &pose_path]
        };
        for p in required {
            if !p.is_file() {
                return Err(Error::invalid(
                    p,
                    format!("missing; {} has no matching file", color_path.display()),
                ));
            }
        }
        let pose = if options.keep_unposed {
            pose_path
                .is_file()
                .then(|| read_pose_matrix(&pose_path).ok().flatten())
                .flatten()
        } else {
            let Some(pose) = read_pose_matrix(&pose_path)? else {
                dropped += 1;
                continue;
            };
            Some(pose)
        };
        let id = stem.strip_prefix("frame-").unwrap_or(stem).to_string();
        records.push(FrameRecord {
            id,
            timestamp: None,
            color_path,
            depth_path,
            world_from_camera: pose,
        });
    }
    let mut seq = Sequence::new(
        name,
        seq_root,
        intrinsics,
        options.depth.clone().unwrap_or_else(depth_encoding),
        ColorRegistration::SameSize,
        records,
    )?;
    seq.note_dropped(dropped, "non-finite pose");
    Ok(seq)
}

/// Writes frames as one sequence folder `seq_root` (`<scene>/seq-XX`) of the 7-Scenes
/// and 3DMatch RGB-D layout, every file atomically: `frame-XXXXXX.color.png`,
/// `frame-XXXXXX.depth.png` (16-bit millimetres, 0 where invalid) and
/// `frame-XXXXXX.pose.txt` (4x4 camera-to-world; a frame without a pose gets `-inf`
/// rows, which readers drop). Frames are numbered 0, 1, ... in order and must share
/// the first one's intrinsics, which the layout does not store: give them in the
/// registry (or a 640x480 scene's `camera-intrinsics.txt`). Returns the frames written.
pub fn write_sequence<'a>(
    seq_root: &Path,
    frames: impl IntoIterator<Item = &'a crate::frame::RgbdFrame>,
) -> Result<usize> {
    let scale = depth_encoding().scale;
    let mut first = None;
    let mut count = 0;
    for (i, frame) in frames.into_iter().enumerate() {
        super::check_writable(seq_root, frame, &mut first)?;
        let file = |kind: &str| seq_root.join(format!("frame-{i:06}.{kind}"));
        crate::image::write_color(&file("color.png"), &frame.color)?;
        crate::image::write_depth_png(&file("depth.png"), &frame.depth, scale)?;
        let pose = match &frame.world_from_camera {
            Some(p) => crate::formats::text::format_matrix(p),
            None => "-inf -inf -inf -inf\n".repeat(4),
        };
        crate::io::atomic_write_bytes(&file("pose.txt"), pose.as_bytes())?;
        count += 1;
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{write_color, write_depth_png};
    use crate::synthetic::room_frame;

    /// What `write_sequence` writes, `open` reads back: the frames with poses, their
    /// depth to the millimetre, colour exactly (PNG) and poses to 1e-9; the unposed
    /// frame is dropped with its note. Frames of other intrinsics are refused.
    #[test]
    fn written_sequences_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let seq_root = dir.path().join("chess/seq-01");
        let k = SEVEN_SCENES_INTRINSICS.resized(64, 48);
        let mut frames: Vec<_> = (0..3).map(|i| room_frame(i, &k, 2.0)).collect();
        frames[1].world_from_camera = None;
        assert_eq!(write_sequence(&seq_root, &frames).unwrap(), 3);
        let options = ReadOptions {
            intrinsics: Some(k),
            ..ReadOptions::default()
        };
        let seq = open("chess/seq-01", &seq_root, &options).unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.notes, vec!["1 frames dropped: non-finite pose"]);
        for (loaded, written) in [(0, &frames[0]), (1, &frames[2])] {
            let f = seq.load(loaded).unwrap();
            assert_eq!(f.depth, written.depth);
            assert_eq!(f.color, written.color);
            let (a, b) = (
                f.world_from_camera.unwrap(),
                written.world_from_camera.unwrap(),
            );
            assert!((a.matrix() - b.matrix()).abs().max() < 1e-9);
        }
        let other = room_frame(3, &k.resized(32, 24), 2.0);
        let err = write_sequence(&dir.path().join("x"), [&frames[0], &other]).unwrap_err();
        assert!(
            err.to_string()
                .contains("intrinsics differ from the first frame's"),
            "{err}"
        );
    }

    #[test]
    fn reads_sequences_drops_inf_poses_and_reorthonormalises() {
        let dir = tempfile::tempdir().unwrap();
        let seq_root = dir.path().join("chess/seq-01");
        let k = SEVEN_SCENES_INTRINSICS;
        let small = k.resized(64, 48);
        for i in 0..3 {
            let f = room_frame(i, &small, 2.0);
            let mut depth = f.depth.clone();
            depth.set(0, 0, 65.535); // raw 65535: invalid in 7-Scenes
            // Write at 640x480 as the layout is; upscale by nearest.
            let big_depth = crate::image::DepthImage {
                width: 640,
                height: 480,
                data: (0..640 * 480)
                    .map(|j| depth.get((j % 640) / 10, (j / 640) / 10))
                    .collect(),
            };
            let big_color =
                image::imageops::resize(&f.color, 640, 480, image::imageops::FilterType::Nearest);
            write_color(
                &seq_root.join(format!("frame-{i:06}.color.png")),
                &big_color,
            )
            .unwrap();
            write_depth_png(
                &seq_root.join(format!("frame-{i:06}.depth.png")),
                &big_depth,
                1000.0,
            )
            .unwrap();
            let text = if i == 1 {
                "-inf -inf -inf -inf\n".repeat(4)
            } else {
                // A rotation with 1e-4 scale noise, as 7-Scenes poses have.
                let m = f.world_from_camera.unwrap().matrix();
                (0..4)
                    .map(|r| {
                        (0..4)
                            .map(|c| {
                                let s = if r < 3 && c < 3 { 1.0001 } else { 1.0 };
                                format!("{:.9}", m[(r, c)] * s)
                            })
                            .collect::<Vec<_>>()
                            .join("\t")
                            + "\n"
                    })
                    .collect()
            };
            std::fs::write(seq_root.join(format!("frame-{i:06}.pose.txt")), text).unwrap();
        }
        assert_eq!(
            sequence_names(&dir.path().join("chess")).unwrap(),
            vec!["seq-01"]
        );
        let seq = open("chess/seq-01", &seq_root, &ReadOptions::default()).unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.records[1].id, "000002");
        assert_eq!(seq.notes, vec!["1 frames dropped: non-finite pose"]);
        let f = seq.load(1).unwrap();
        assert_eq!(f.depth.get(0, 0), 0.0, "65535 is invalid");
        let r = f.world_from_camera.unwrap().rotation_matrix();
        assert!(crate::pose::orthonormality_deviation(&r) < 1e-12);
        assert_eq!(f.intrinsics, k);
        // Unposed: every frame, the one with -inf and one without a pose file too.
        std::fs::remove_file(seq_root.join("frame-000002.pose.txt")).unwrap();
        let unposed = ReadOptions {
            keep_unposed: true,
            ..ReadOptions::default()
        };
        let seq = open("chess/seq-01", &seq_root, &unposed).unwrap();
        assert_eq!(seq.len(), 3);
        assert!(seq.notes.is_empty());
        let poses: Vec<bool> = seq
            .records
            .iter()
            .map(|r| r.world_from_camera.is_some())
            .collect();
        assert_eq!(poses, [true, false, false]);
        let msg = open("chess/seq-01", &seq_root, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(msg.contains("frame-000002.pose.txt"), "{msg}");
    }
}
