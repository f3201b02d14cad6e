//! The ScanNet layout (SensReader export) as UR&R, BYOC, LLT and PointMBF read it:
//! `<folder>/scans/<scene>/{color/<i>.jpg, depth/<i>.png, depth/<i>_complete.png,
//! pose/<i>.txt, intrinsic/}` per split folder.
//!
//! `depth/<i>_complete.png` is what PointMBF's training reads (its `processed` mode;
//! it completes raw ScanNet depth with IP-Basic beforehand). simgen's depth is exact:
//! every pixel that sees a surface has its exact z-depth, and the only zeros are
//! pixels that see through a window onto the environment, where there is no surface
//! to complete. So the completed depth is the depth itself, byte for byte.

use std::path::Path;

use super::layouts::{SourceScene, SplitFolders, link_or_copy, load_frames, scenes_by_folder};

/// Writes every split folder; returns the frames written (linked copies not counted).
pub(crate) fn write(
    scenes: &[SourceScene],
    out: &Path,
    folders: &SplitFolders,
) -> rgbd::Result<usize> {
    let mut frames = 0;
    let mut written: std::collections::HashMap<&str, std::path::PathBuf> = Default::default();
    for (folder, list) in scenes_by_folder(scenes, folders)? {
        // The peers list `<folder>/scans`: it exists even when the split is empty.
        let scans = out.join(&folder).join("scans");
        std::fs::create_dir_all(&scans).map_err(|e| rgbd::Error::io(&scans, e))?;
        for scene in list {
            let dir = out.join(&folder).join("scans").join(&scene.record.name);
            if let Some(first) = written.get(scene.record.name.as_str()) {
                for rel in super::layouts::files_under(first)? {
                    link_or_copy(&first.join(&rel), &dir.join(&rel))?;
                }
                continue;
            }
            let loaded = load_frames(scene)?;
            frames += rgbd::formats::scannet::write_scene(&dir, loaded.iter())?;
            for i in 0..loaded.len() {
                let raw = dir.join(format!("depth/{i}.png"));
                let bytes = std::fs::read(&raw).map_err(|e| rgbd::Error::io(&raw, e))?;
                rgbd::io::atomic_write_bytes(&dir.join(format!("depth/{i}_complete.png")), &bytes)?;
            }
            written.insert(&scene.record.name, dir);
        }
    }
    Ok(frames)
}
