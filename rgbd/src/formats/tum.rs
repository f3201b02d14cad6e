//! TUM RGB-D: `rgb.txt`, `depth.txt` (`timestamp path` lines), `groundtruth.txt`
//! (`timestamp tx ty tz qx qy qz qw`, camera-to-world of the colour camera's optical
//! centre, Hamilton quaternion scalar last), depth scale 5000.
//!
//! Colour and depth are associated one-to-one by nearest timestamps within
//! [`MAX_TIME_DIFF_S`], greedily by increasing time difference (the rule of TUM's
//! `associate.py`). When `groundtruth.txt` exists each frame takes the pose nearest in
//! time within the same bound, and frames with none are dropped (the count is noted).
//! The same text form is what evo reads; [`write_trajectory`] writes it.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Error, Result, read_text};
use crate::formats::ReadOptions;
use crate::formats::text::{data_lines, parse_numbers};
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::io::atomic_write_bytes;
use crate::pose::Pose;
use crate::sequence::{ColorRegistration, FrameRecord, Sequence};

/// Largest timestamp difference for an association, seconds (TUM's default).
pub const MAX_TIME_DIFF_S: f64 = 0.02;

/// TUM's depth scale: 5000 units per metre.
pub const DEPTH_SCALE: f64 = 5000.0;

/// Opens the TUM sequence at `root`.
pub fn open(name: &str, root: &Path, options: &ReadOptions) -> Result<Sequence> {
    let rgb = read_file_list(&root.join("rgb.txt"))?;
    let depth = read_file_list(&root.join("depth.txt"))?;
    let matches = associate(
        &rgb.iter().map(|e| e.0).collect::<Vec<_>>(),
        &depth.iter().map(|e| e.0).collect::<Vec<_>>(),
        MAX_TIME_DIFF_S,
    );
    let gt_path = root.join("groundtruth.txt");
    let gt = if gt_path.exists() {
        let mut gt = read_trajectory(&gt_path)?;
        gt.sort_by(|a, b| a.0.total_cmp(&b.0));
        Some(gt)
    } else {
        None
    };
    let gt_times: Vec<f64> = gt.iter().flatten().map(|(t, _)| *t).collect();
    let mut records = Vec::with_capacity(matches.len());
    let mut without_pose = 0;
    for (ri, di) in matches {
        let (t_rgb, rgb_file) = &rgb[ri];
        let (_, depth_file) = &depth[di];
        let color_path = root.join(rgb_file);
        let depth_path = root.join(depth_file);
        for p in [&color_path, &depth_path] {
            if !p.is_file() {
                return Err(Error::invalid(
                    p,
                    "file listed in rgb.txt/depth.txt is missing",
                ));
            }
        }
        let pose = match &gt {
            None => None,
            Some(gt) => match nearest(&gt_times, *t_rgb, MAX_TIME_DIFF_S) {
                Some(k) => Some(gt[k].1),
                None if options.keep_unposed => None,
                None => {
                    without_pose += 1;
                    continue;
                }
            },
        };
        records.push(FrameRecord {
            id: format!("{t_rgb:.6}"),
            timestamp: Some(*t_rgb),
            color_path,
            depth_path,
            world_from_camera: pose,
        });
    }
    let intrinsics = match options.intrinsics {
        Some(k) => k,
        None => default_intrinsics(root).ok_or_else(|| {
            Error::invalid(
                root,
                "cannot tell the TUM camera (freiburg1/2/3) from the folder name; give intrinsics in the dataset entry",
            )
        })?,
    };
    let encoding = options.depth.clone().unwrap_or(DepthEncoding {
        scale: DEPTH_SCALE,
        invalid: vec![0],
        max_depth_m: None,
    });
    let mut seq = Sequence::new(
        name,
        root,
        intrinsics,
        encoding,
        ColorRegistration::SameSize,
        records,
    )
    .map_err(|e| match e {
        Error::Invalid { path, .. } if without_pose > 0 => Error::invalid(
            path,
            format!("no frame has a ground-truth pose within {MAX_TIME_DIFF_S} s"),
        ),
        other => other,
    })?;
    seq.note_dropped(
        without_pose,
        &format!("no ground-truth pose within {MAX_TIME_DIFF_S} s"),
    );
    Ok(seq)
}

/// TUM's calibrated colour intrinsics per camera, told by `freiburgN` in the path.
pub fn default_intrinsics(root: &Path) -> Option<Intrinsics> {
    let name = root.to_string_lossy();
    let k = |fx, fy, cx, cy| Intrinsics {
        fx,
        fy,
        cx,
        cy,
        width: 640,
        height: 480,
    };
    if name.contains("freiburg1") {
        Some(k(517.3, 516.5, 318.6, 255.3))
    } else if name.contains("freiburg2") {
        Some(k(520.9, 521.0, 325.1, 249.7))
    } else if name.contains("freiburg3") {
        Some(k(535.4, 539.2, 320.1, 247.6))
    } else {
        None
    }
}

/// Reads a `timestamp path` list (`rgb.txt`, `depth.txt`).
pub fn read_file_list(path: &Path) -> Result<Vec<(f64, String)>> {
    let text = read_text(path)?;
    data_lines(&text)
        .map(|(n, line)| {
            let mut f = line.split_whitespace();
            let (Some(t), Some(file)) = (f.next(), f.next()) else {
                return Err(Error::parse(path, n, "expected `timestamp filename`"));
            };
            let t: f64 = t
                .parse()
                .map_err(|_| Error::parse(path, n, format!("bad timestamp {t:?}")))?;
            Ok((t, file.to_string()))
        })
        .collect()
}

/// Reads a TUM trajectory (`timestamp tx ty tz qx qy qz qw`).
pub fn read_trajectory(path: &Path) -> Result<Vec<(f64, Pose)>> {
    let text = read_text(path)?;
    data_lines(&text)
        .map(|(n, line)| {
            let v = parse_numbers(path, n, line)?;
            if v.len() != 8 {
                return Err(Error::parse(
                    path,
                    n,
                    format!(
                        "expected 8 numbers (timestamp tx ty tz qx qy qz qw), found {}",
                        v.len()
                    ),
                ));
            }
            let pose = Pose::from_tum([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]])
                .map_err(|e| Error::parse(path, n, e.to_string()))?;
            Ok((v[0], pose))
        })
        .collect()
}

/// Writes a TUM trajectory atomically (what evo reads).
pub fn write_trajectory(path: &Path, poses: &[(f64, Pose)]) -> Result<()> {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (t, pose) in poses {
        let (tr, q) = pose.to_tum();
        let _ = writeln!(
            s,
            "{t:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            tr[0], tr[1], tr[2], q[0], q[1], q[2], q[3]
        );
    }
    atomic_write_bytes(path, s.as_bytes())
}

/// One-to-one association of two sorted-or-not timestamp lists: returns index pairs
/// `(i, j)` with `|a[i] - b[j]| < max_diff`, chosen greedily by increasing difference,
/// sorted by `i`.
pub fn associate(a: &[f64], b: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut b_sorted: Vec<(f64, usize)> = b.iter().copied().zip(0..).collect();
    b_sorted.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut candidates = Vec::new();
    for (i, &ta) in a.iter().enumerate() {
        let lo = b_sorted.partition_point(|(t, _)| *t <= ta - max_diff);
        for &(tb, j) in &b_sorted[lo..] {
            if tb >= ta + max_diff {
                break;
            }
            candidates.push(((ta - tb).abs(), i, j));
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used_a = vec![false; a.len()];
    let mut used_b = vec![false; b.len()];
    let mut out = Vec::new();
    for (_, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            out.push((i, j));
        }
    }
    out.sort_unstable();
    out
}

/// Index of the value in sorted `times` nearest to `t`, if within `max_diff`.
fn nearest(times: &[f64], t: f64, max_diff: f64) -> Option<usize> {
    let k = times.partition_point(|x| *x < t);
    [k.checked_sub(1), (k < times.len()).then_some(k)]
        .into_iter()
        .flatten()
        .min_by(|x, y| (times[*x] - t).abs().total_cmp(&(times[*y] - t).abs()))
        .filter(|k| (times[*k] - t).abs() < max_diff)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_is_one_to_one_and_bounded() {
        let a = [1.0, 1.03, 1.2, 2.0];
        let b = [1.005, 1.011, 1.19, 3.0];
        assert_eq!(associate(&a, &b, 0.02), vec![(0, 0), (1, 1), (2, 2)]);
    }

    #[test]
    fn nearest_time_within_bound() {
        let t = [0.0, 0.01, 0.05];
        assert_eq!(nearest(&t, 0.012, 0.02), Some(1));
        assert_eq!(nearest(&t, 0.03, 0.02), Some(1));
        assert_eq!(nearest(&t, 0.5, 0.02), None);
    }
}

#[cfg(test)]
mod fixture_tests {
    use super::*;
    use crate::image::{write_color, write_depth_png};
    use crate::synthetic::room_frame;

    #[test]
    fn trajectory_writer_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traj.txt");
        let poses: Vec<(f64, Pose)> = (0..6)
            .map(|i| {
                (
                    1305031102.175304 + i as f64 * 0.033,
                    crate::synthetic::room_pose(i, 7.0),
                )
            })
            .collect();
        write_trajectory(&path, &poses).unwrap();
        let back = read_trajectory(&path).unwrap();
        assert_eq!(back.len(), poses.len());
        for ((ta, pa), (tb, pb)) in poses.iter().zip(&back) {
            assert!((ta - tb).abs() < 1e-6);
            assert!((pa.matrix() - pb.matrix()).abs().max() < 1e-8);
        }
    }

    #[test]
    fn reader_associates_timestamps_and_scales_depth() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("rgbd_dataset_freiburg1_xyz");
        let k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
        let (mut rgb, mut depth, mut gt) = (String::new(), String::new(), String::new());
        for i in 0..5 {
            let f = room_frame(i, &k, 2.0);
            let t = 100.0 + i as f64 * 0.1;
            write_color(&root.join(format!("rgb/{t:.6}.png")), &f.color).unwrap();
            write_depth_png(
                &root.join(format!("depth/{:.6}.png", t + 0.007)),
                &f.depth,
                5000.0,
            )
            .unwrap();
            rgb.push_str(&format!("{t:.6} rgb/{t:.6}.png\n"));
            depth.push_str(&format!("{:.6} depth/{:.6}.png\n", t + 0.007, t + 0.007));
            if i != 3 {
                let (tr, q) = f.world_from_camera.unwrap().to_tum();
                gt.push_str(&format!(
                    "{:.4} {} {} {} {} {} {} {}\n",
                    t + 0.004,
                    tr[0],
                    tr[1],
                    tr[2],
                    q[0],
                    q[1],
                    q[2],
                    q[3]
                ));
            }
        }
        std::fs::write(root.join("rgb.txt"), format!("# rgb\n{rgb}")).unwrap();
        std::fs::write(root.join("depth.txt"), depth).unwrap();
        std::fs::write(root.join("groundtruth.txt"), gt).unwrap();
        let options = ReadOptions {
            intrinsics: Some(k),
            ..Default::default()
        };
        let seq = open("xyz", &root, &options).unwrap();
        assert_eq!(seq.len(), 4, "frame 3 has no ground truth");
        assert_eq!(seq.notes.len(), 1);
        let unposed = ReadOptions {
            keep_unposed: true,
            ..options.clone()
        };
        let all = open("xyz", &root, &unposed).unwrap();
        assert_eq!(all.len(), 5, "unposed: frame 3 stays");
        assert!(all.records[3].world_from_camera.is_none() && all.notes.is_empty());
        let f = seq.load(3).unwrap();
        let want = room_frame(4, &k, 2.0);
        assert_eq!(f.depth, want.depth);
        assert!(
            (f.world_from_camera.unwrap().matrix() - want.world_from_camera.unwrap().matrix())
                .abs()
                .max()
                < 1e-6
        );
        // The folder name tells the camera when the entry gives no intrinsics.
        assert_eq!(default_intrinsics(&root).unwrap().fx, 517.3);
    }

    #[test]
    fn a_listed_file_outside_the_sequence_folder_is_refused_naming_the_root() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("seq");
        let f = room_frame(0, &Intrinsics::PRIMESENSE_640X480.resized(8, 6), 2.0);
        write_color(&dir.path().join("stolen.png"), &f.color).unwrap();
        write_depth_png(&dir.path().join("stolen_depth.png"), &f.depth, DEPTH_SCALE).unwrap();
        write_color(&root.join("rgb/1.png"), &f.color).unwrap();
        write_depth_png(&root.join("depth/1.png"), &f.depth, DEPTH_SCALE).unwrap();
        let options = ReadOptions {
            intrinsics: Some(Intrinsics::PRIMESENSE_640X480.resized(8, 6)),
            ..Default::default()
        };
        std::fs::write(root.join("depth.txt"), "1.0 depth/1.png\n").unwrap();
        std::fs::write(root.join("rgb.txt"), "1.0 rgb/1.png\n").unwrap();
        assert!(open("x", &root, &options).is_ok());
        for listed in ["../stolen.png", "rgb/../../stolen.png"] {
            std::fs::write(root.join("rgb.txt"), format!("1.0 {listed}\n")).unwrap();
            let msg = open("x", &root, &options).unwrap_err().to_string();
            assert!(
                msg.contains("stolen.png") && msg.contains("outside its allowed root"),
                "{msg}"
            );
        }
        std::fs::write(root.join("rgb.txt"), "1.0 rgb/1.png\n").unwrap();
        std::os::unix::fs::symlink(
            dir.path().join("stolen_depth.png"),
            root.join("depth/2.png"),
        )
        .unwrap();
        std::fs::write(root.join("depth.txt"), "1.0 depth/2.png\n").unwrap();
        let msg = open("x", &root, &options).unwrap_err().to_string();
        assert!(
            msg.contains("resolves to") && msg.contains("stolen_depth.png"),
            "{msg}"
        );
    }

    #[test]
    fn a_listed_file_that_is_missing_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::write(root.join("rgb.txt"), "1.0 rgb/1.png\n").unwrap();
        std::fs::write(root.join("depth.txt"), "1.0 depth/1.png\n").unwrap();
        let options = ReadOptions {
            intrinsics: Some(Intrinsics::PRIMESENSE_640X480),
            ..Default::default()
        };
        let msg = open("x", root, &options).unwrap_err().to_string();
        assert!(
            msg.contains("rgb/1.png") && msg.contains("missing"),
            "{msg}"
        );
    }
}
