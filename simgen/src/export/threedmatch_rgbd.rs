//! The 3DMatch RGB-D layout as UR&R's, BYOC's and PointMBF's 3DMatch loaders read it:
//! `<scene>/camera-intrinsics.txt` (3x3), `<scene>/seq-01/frame-XXXXXX.color.png`,
//! `.depth.png` (uint16 mm) and `.pose.txt` (4x4 camera-to-world), and at the root
//! `3dmatch_splits.txt`, one `TAG, <scene>` line per scene and split folder (the tag is
//! the folder's name in capitals: `TRAIN`, `VALID`, `TEST`), UR&R's split file.

use std::fmt::Write as _;
use std::path::Path;

use super::layouts::{SourceScene, SplitFolders, load_frames, scenes_by_folder};

/// Writes every scene once and the split file; returns the frames written.
pub(crate) fn write(
    scenes: &[SourceScene],
    out: &Path,
    folders: &SplitFolders,
) -> rgbd::Result<usize> {
    let mut frames = 0;
    let mut splits = String::new();
    for (folder, list) in scenes_by_folder(scenes, folders)? {
        for scene in list {
            let _ = writeln!(splits, "{}, {}", folder.to_uppercase(), scene.record.name);
        }
    }
    for scene in scenes {
        let dir = out.join(&scene.record.name);
        let loaded = load_frames(scene)?;
        let k = scene.sequence.intrinsics.k_matrix();
        let mut text = String::new();
        for r in 0..3 {
            let row: Vec<String> = (0..3).map(|c| format!("{:.6}", k[(r, c)])).collect();
            let _ = writeln!(text, "{}", row.join(" "));
        }
        rgbd::io::atomic_write_bytes(&dir.join("camera-intrinsics.txt"), text.as_bytes())?;
        for (i, f) in loaded.iter().enumerate() {
            let stem = dir.join("seq-01").join(format!("frame-{i:06}"));
            let with = |ext: &str| {
                let mut p = stem.clone().into_os_string();
                p.push(ext);
                std::path::PathBuf::from(p)
            };
            rgbd::image::write_color(&with(".color.png"), &f.color)?;
            rgbd::image::write_depth_png(&with(".depth.png"), &f.depth, 1000.0)?;
            let m = f.world_from_camera.expect("load_frames checks").row_major();
            let mut pose = String::new();
            for r in 0..4 {
                let row: Vec<String> = (0..4).map(|c| format!("{:.12e}", m[r * 4 + c])).collect();
                let _ = writeln!(pose, "{}", row.join(" "));
            }
            rgbd::io::atomic_write_bytes(&with(".pose.txt"), pose.as_bytes())?;
            frames += 1;
        }
    }
    rgbd::io::atomic_write_bytes(&out.join("3dmatch_splits.txt"), splits.as_bytes())?;
    Ok(frames)
}
