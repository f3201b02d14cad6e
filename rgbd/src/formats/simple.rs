//! The simple layout of the samples in `../shared/data`:
//!
//! ```text
//! color/NNNNNN.{jpg,png}   8-bit colour
//! depth/NNNNNN.png         16-bit depth, `depth_scale` units per metre
//! intrinsics.txt           fx fy cx cy width height depth_scale
//! poses.txt                optional: index + 16 numbers (row-major camera-to-world)
//! pairs.txt                optional: "a b" per line, the only meaningful pairs
//! ```
//!
//! With `poses.txt`, the frames are exactly those it lists, in its order, and each
//! must have its colour and depth file. Without it, the frames are the depth files.
//!
//! [`write_intrinsics`], [`write_poses`] and [`write_pairs`] write the text files (the
//! images are the caller's: `image::write_color`, `image::write_depth_png`), each
//! atomically, with each pose's 16 numbers written to the last bit.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result, read_text};
use crate::formats::ReadOptions;
use crate::formats::text::{data_lines, read_indexed_poses};
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::pose::Pose;
use crate::sequence::{ColorRegistration, FrameRecord, Sequence, list_files};

/// The depth decoding at `root`: millimetre conventions with the scale of
/// `intrinsics.txt` when it gives one (1000 units per metre otherwise).
pub fn depth_encoding(root: &Path) -> Result<DepthEncoding> {
    let p = root.join("intrinsics.txt");
    let scale = if p.exists() {
        Intrinsics::read_simple(&p)?.1.unwrap_or(1000.0)
    } else {
        1000.0
    };
    Ok(DepthEncoding {
        scale,
        ..DepthEncoding::millimetres()
    })
}

/// Writes `root/intrinsics.txt`: `fx fy cx cy width height depth_scale`, each number
/// as Rust prints it (the shortest text that reads back to the same value).
pub fn write_intrinsics(root: &Path, k: &Intrinsics, depth_scale: f64) -> Result<()> {
    let text = format!(
        "{} {} {} {} {} {} {}\n",
        k.fx, k.fy, k.cx, k.cy, k.width, k.height, depth_scale
    );
    crate::io::atomic_write_bytes(&root.join("intrinsics.txt"), text.as_bytes())
}

/// Writes `root/poses.txt`: a comment line, then per frame its id (the stem of its
/// colour and depth files) and the 16 numbers of its `world_from_camera`, row-major,
/// in `{:.17e}`, which reads back to the same numbers.
pub fn write_poses<'a>(
    root: &Path,
    frames: impl IntoIterator<Item = (&'a str, &'a Pose)>,
) -> Result<()> {
    let mut text =
        String::from("# frame, then row-major world_from_camera (OpenCV axes, metres)\n");
    for (id, pose) in frames {
        text.push_str(id);
        for x in pose.row_major() {
            text.push_str(&format!(" {x:.17e}"));
        }
        text.push('\n');
    }
    crate::io::atomic_write_bytes(&root.join("poses.txt"), text.as_bytes())
}

/// Writes `root/pairs.txt`: a comment line, then `reference source` frame ids per line.
pub fn write_pairs<'a>(
    root: &Path,
    pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
) -> Result<()> {
    let mut text = String::from("# reference source\n");
    for (reference, source) in pairs {
        text.push_str(&format!("{reference} {source}\n"));
    }
    crate::io::atomic_write_bytes(&root.join("pairs.txt"), text.as_bytes())
}

/// Opens the sequence at `root`.
pub fn open(name: &str, root: &Path, options: &ReadOptions) -> Result<Sequence> {
    let intrinsics_path = root.join("intrinsics.txt");
    let (file_k, file_scale) = if options.intrinsics.is_some() && !intrinsics_path.exists() {
        (None, None)
    } else {
        let (k, s) = Intrinsics::read_simple(&intrinsics_path)?;
        (Some(k), s)
    };
    let intrinsics = options
        .intrinsics
        .or(file_k)
        .expect("either options or the file give intrinsics");
    let depth_encoding = options.depth.clone().unwrap_or_else(|| DepthEncoding {
        scale: file_scale.unwrap_or(1000.0),
        ..DepthEncoding::millimetres()
    });

    let color_dir = root.join("color");
    let depth_dir = root.join("depth");
    let poses_path = root.join("poses.txt");
    let records = if poses_path.exists() && !options.keep_unposed {
        let depth_files = FilesByStem::new(&depth_dir, &["png"])?;
        let color_files = FilesByStem::new(&color_dir, &["jpg", "png", "jpeg"])?;
        read_indexed_poses(&poses_path)?
            .into_iter()
            .map(|(id, pose, line)| {
                let depth_path = depth_files.find(&id).ok_or_else(|| {
                    Error::parse(
                        &poses_path,
                        line,
                        format!(
                            "frame {id}: missing depth file {}/{id}.png",
                            depth_dir.display()
                        ),
                    )
                })?;
                let color_path = color_files.find(&id).ok_or_else(|| {
                    Error::parse(
                        &poses_path,
                        line,
                        format!(
                            "frame {id}: missing colour file {}/{id}.{{jpg,png}}",
                            color_dir.display()
                        ),
                    )
                })?;
                Ok(FrameRecord {
                    id: stem(&depth_path),
                    timestamp: None,
                    color_path,
                    depth_path,
                    world_from_camera: Some(pose),
                })
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        list_files(&depth_dir, &["png"])?
            .into_iter()
            .map(|depth_path| {
                let id = stem(&depth_path);
                let color_path = find_color(&color_dir, &id).ok_or_else(|| {
                    Error::invalid(&depth_path, format!("frame {id} has no colour file"))
                })?;
                Ok(FrameRecord {
                    id,
                    timestamp: None,
                    color_path,
                    depth_path,
                    world_from_camera: None,
                })
            })
            .collect::<Result<Vec<_>>>()?
    };
    let mut seq = Sequence::new(
        name,
        root,
        intrinsics,
        depth_encoding,
        ColorRegistration::SameSize,
        records,
    )?;
    let pairs_path = root.join("pairs.txt");
    if pairs_path.exists() {
        seq.defined_pairs = Some(read_pairs(&pairs_path, &seq)?);
    }
    Ok(seq)
}

/// Reads "a b" frame-id pairs, resolved to indices into `seq`.
pub fn read_pairs(path: &Path, seq: &Sequence) -> Result<Vec<(usize, usize)>> {
    let text = read_text(path)?;
    data_lines(&text)
        .map(|(n, line)| {
            let ids: Vec<&str> = line.split_whitespace().collect();
            if ids.len() != 2 {
                return Err(Error::parse(path, n, "expected two frame ids"));
            }
            let find = |id: &str| {
                seq.index_of(id)
                    .ok_or_else(|| Error::parse(path, n, format!("unknown frame id {id:?}")))
            };
            Ok((find(ids[0])?, find(ids[1])?))
        })
        .collect()
}

/// The files of a folder by stem; a numeric id also finds a zero-padded stem
/// (`poses.txt` says `7`, the file is `000007.png`).
struct FilesByStem {
    by_stem: std::collections::HashMap<String, PathBuf>,
    by_number: std::collections::HashMap<u64, PathBuf>,
}

impl FilesByStem {
    fn new(dir: &Path, extensions: &[&str]) -> Result<Self> {
        let mut by_stem = std::collections::HashMap::new();
        let mut by_number = std::collections::HashMap::new();
        if dir.is_dir() {
            for p in list_files(dir, extensions)? {
                let s = stem(&p);
                if let Ok(n) = s.parse::<u64>() {
                    by_number.entry(n).or_insert_with(|| p.clone());
                }
                by_stem.entry(s).or_insert(p);
            }
        }
        Ok(FilesByStem { by_stem, by_number })
    }

    fn find(&self, id: &str) -> Option<PathBuf> {
        self.by_stem
            .get(id)
            .or_else(|| id.parse::<u64>().ok().and_then(|n| self.by_number.get(&n)))
            .cloned()
    }
}

fn find_color(dir: &Path, id: &str) -> Option<PathBuf> {
    ["jpg", "png", "jpeg"]
        .iter()
        .map(|ext| dir.join(format!("{id}.{ext}")))
        .find(|p| p.is_file())
}

pub(crate) fn stem(path: &Path) -> String {
    path.file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{write_color, write_depth_png};
    use crate::synthetic::room_frame;

    /// Writes `n` synthetic frames in the simple layout and returns the intrinsics.
    fn fixture(root: &Path, n: usize) -> Intrinsics {
        let k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
        let mut poses = Vec::new();
        for i in 0..n {
            let f = room_frame(i, &k, 2.0);
            write_color(&root.join(format!("color/{i:06}.jpg")), &f.color).unwrap();
            write_depth_png(&root.join(format!("depth/{i:06}.png")), &f.depth, 1000.0).unwrap();
            // Ids in poses.txt are zero-padded like the file names.
            poses.push((format!("{i:06}"), f.world_from_camera.unwrap()));
        }
        write_intrinsics(root, &k, 1000.0).unwrap();
        write_poses(root, poses.iter().map(|(id, p)| (id.as_str(), p))).unwrap();
        k
    }

    #[test]
    fn what_is_written_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let k = fixture(dir.path(), 3);
        write_pairs(dir.path(), [("000000", "000002"), ("000001", "000000")]).unwrap();
        let seq = open("s", dir.path(), &ReadOptions::default()).unwrap();
        assert_eq!(seq.intrinsics, k);
        assert_eq!(seq.defined_pairs, Some(vec![(0, 2), (1, 0)]));
        let poses = std::fs::read_to_string(dir.path().join("poses.txt")).unwrap();
        for i in 0..3 {
            let written = room_frame(i, &k, 2.0).world_from_camera.unwrap();
            // The text holds the matrix to the last bit; the pose made from it (a
            // quaternion) is within rounding of the one written.
            let numbers: Vec<f64> = poses
                .lines()
                .nth(i + 1)
                .unwrap()
                .split_whitespace()
                .skip(1)
                .map(|v| v.parse().unwrap())
                .collect();
            assert_eq!(numbers, written.row_major());
            let read = seq.load(i).unwrap().world_from_camera.unwrap();
            let gap = (read.matrix() - written.matrix()).abs().max();
            assert!(gap < 1e-12, "frame {i}: {gap}");
        }
        // The format simgen has always written (its datasets stay byte-identical).
        let text = std::fs::read_to_string(dir.path().join("intrinsics.txt")).unwrap();
        assert_eq!(
            text,
            format!("{} {} {} {} 64 48 1000\n", k.fx, k.fy, k.cx, k.cy)
        );
        let poses = std::fs::read_to_string(dir.path().join("poses.txt")).unwrap();
        assert!(poses.starts_with("# frame, then row-major world_from_camera"));
        assert!(poses.lines().nth(1).unwrap().starts_with("000000 "));
    }

    #[test]
    fn reads_frames_poses_and_pairs() {
        let dir = tempfile::tempdir().unwrap();
        let k = fixture(dir.path(), 3);
        std::fs::write(dir.path().join("pairs.txt"), "# pairs\n000000 000002\n").unwrap();
        let seq = open("s", dir.path(), &ReadOptions::default()).unwrap();
        assert_eq!(seq.len(), 3);
        assert_eq!(seq.intrinsics, k);
        assert_eq!(seq.defined_pairs, Some(vec![(0, 2)]));
        let f = seq.load(1).unwrap();
        assert_eq!(f.depth, room_frame(1, &k, 2.0).depth);
    }

    #[test]
    fn a_frame_missing_from_disk_names_the_index_line() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path(), 3);
        std::fs::remove_file(dir.path().join("depth/000001.png")).unwrap();
        let msg = crate::error::expect_err(open("s", dir.path(), &ReadOptions::default()));
        assert!(
            msg.contains("poses.txt:3") && msg.contains("000001.png"),
            "{msg}"
        );
    }

    #[test]
    fn non_finite_pose_names_its_line() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path(), 3);
        let p = dir.path().join("poses.txt");
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        lines[2] = lines[2].replacen(' ', " nan ", 1);
        lines[2] = lines[2].rsplit_once(" ").unwrap().0.to_string();
        std::fs::write(&p, lines.join("\n")).unwrap();
        let msg = crate::error::expect_err(open("s", dir.path(), &ReadOptions::default()));
        assert!(
            msg.contains("poses.txt:3") && msg.contains("non-finite"),
            "{msg}"
        );
        lines[2] = lines[2].replace("nan", "inf");
        std::fs::write(&p, lines.join("\n")).unwrap();
        let msg = crate::error::expect_err(open("s", dir.path(), &ReadOptions::default()));
        assert!(msg.contains("poses.txt:3"), "{msg}");
    }

    #[test]
    fn empty_sequence_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path(), 1);
        std::fs::write(dir.path().join("poses.txt"), "# nothing\n").unwrap();
        let msg = crate::error::expect_err(open("s", dir.path(), &ReadOptions::default()));
        assert!(msg.contains("no frames"), "{msg}");
    }

    #[test]
    fn colour_and_depth_of_different_sizes_is_an_error_on_load() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path(), 2);
        write_color(
            &dir.path().join("color/000001.jpg"),
            &crate::ColorImage::new(32, 24),
        )
        .unwrap();
        let seq = open("s", dir.path(), &ReadOptions::default()).unwrap();
        assert!(seq.load(0).is_ok());
        let msg = crate::error::expect_err(seq.load(1));
        assert!(msg.contains("000001.jpg") && msg.contains("32x24"), "{msg}");
    }

    #[test]
    fn corrupt_jpeg_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path(), 1);
        let p = dir.path().join("color/000000.jpg");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
        let seq = open("s", dir.path(), &ReadOptions::default()).unwrap();
        let msg = crate::error::expect_err(seq.load(0));
        assert!(msg.contains("000000.jpg"), "{msg}");
        std::fs::write(&p, b"not an image at all").unwrap();
        let seq = open("s", dir.path(), &ReadOptions::default()).unwrap();
        assert!(crate::error::expect_err(seq.load(0)).contains("000000.jpg"));
    }
}
