//! The `.log` format of Redwood / Open3D trajectories and 3DMatch `gt.log` pair files:
//! items of one metadata line (three integers) followed by a 4x4 matrix.
//!
//! - Trajectory (`trajectory.log`): metadata `i i n` or `i i i+1`; the matrix is the
//!   camera-to-world pose of frame `i` (Redwood: the third number is the 1-based frame).
//! - Pairs (`gt.log`): metadata `i j n` for fragments `i` and `j` of `n`; the matrix
//!   `T_ji` aligns fragment `j` to fragment `i`, i.e. it is `ref_from_src` with
//!   `ref = i`, `src = j`. The 3DMatch benchmark separates every field with a tab,
//!   and its evaluators split lines on tabs, so [`write_gt_log`] does; the readers
//!   accept any whitespace.
//! - Pair information (`gt.info`, beside `gt.log`): metadata `i j n`, then the 6x6
//!   information matrix of the pair in the benchmark's parameter order (translation,
//!   then the quaternion's vector part), see [`information_matrix`].

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Error, Result, read_text};
use crate::formats::text::{data_lines, format_matrix, parse_numbers};
use crate::io::atomic_write_bytes;
use crate::pose::Pose;

/// One item of a `.log` file.
#[derive(Clone, Debug, PartialEq)]
pub struct LogEntry {
    /// The three metadata integers.
    pub meta: [i64; 3],
    /// The transform.
    pub pose: Pose,
}

/// Reads a `.log` file. Every matrix must be a rigid transform; a non-finite or
/// malformed item is an error naming its line.
pub fn read_log(path: &Path) -> Result<Vec<LogEntry>> {
    let text = read_text(path)?;
    let lines: Vec<(usize, &str)> = data_lines(&text).collect();
    if !lines.len().is_multiple_of(5) {
        let n = lines.last().map_or(1, |l| l.0);
        return Err(Error::parse(
            path,
            n,
            format!(
                "expected items of 5 lines (metadata + 4x4), found {} lines",
                lines.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(lines.len() / 5);
    for item in lines.chunks(5) {
        let (meta_line, meta_text) = item[0];
        let meta: Vec<i64> = meta_text
            .split_whitespace()
            .map(|f| f.parse::<i64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::parse(path, meta_line, "metadata must be three integers"))?;
        let meta: [i64; 3] = meta
            .try_into()
            .map_err(|_| Error::parse(path, meta_line, "metadata must be three integers"))?;
        let mut flat = [0f64; 16];
        for (r, (n, row)) in item[1..].iter().enumerate() {
            let v = parse_numbers(path, *n, row)?;
            if v.len() != 4 {
                return Err(Error::parse(path, *n, "a matrix row must have 4 numbers"));
            }
            flat[r * 4..r * 4 + 4].copy_from_slice(&v);
        }
        let pose = Pose::from_row_major(&flat)
            .map_err(|e| Error::parse(path, meta_line + 1, e.to_string()))?;
        out.push(LogEntry { meta, pose });
    }
    Ok(out)
}

/// Writes a `.log` file atomically.
pub fn write_log(path: &Path, entries: &[LogEntry]) -> Result<()> {
    let mut s = String::new();
    for e in entries {
        let _ = writeln!(s, "{} {} {}", e.meta[0], e.meta[1], e.meta[2]);
        s.push_str(&format_matrix(&e.pose));
    }
    atomic_write_bytes(path, s.as_bytes())
}

/// One ground-truth pair of a 3DMatch-style `gt.log`.
#[derive(Clone, Debug, PartialEq)]
pub struct GtLogPair {
    /// Reference fragment (`i`).
    pub ref_index: i64,
    /// Source fragment (`j`).
    pub src_index: i64,
    /// Number of fragments in the scene.
    pub fragment_count: i64,
    /// The transform aligning the source onto the reference.
    pub gt_ref_from_src: Pose,
}

/// Writes a 3DMatch `gt.log`, tab-separated as the benchmark's own files.
pub fn write_gt_log(path: &Path, pairs: &[GtLogPair]) -> Result<()> {
    let mut s = String::new();
    for p in pairs {
        let _ = writeln!(s, "{}\t{}\t{}", p.ref_index, p.src_index, p.fragment_count);
        let m = p.gt_ref_from_src.row_major();
        for r in 0..4 {
            let row: Vec<String> = (0..4).map(|c| format!("{:.12e}", m[r * 4 + c])).collect();
            s.push_str(&row.join("\t"));
            s.push('\n');
        }
    }
    atomic_write_bytes(path, s.as_bytes())
}

/// One pair of a 3DMatch `gt.info`: the information matrix of the pair's alignment.
#[derive(Clone, Debug, PartialEq)]
pub struct GtInfoPair {
    /// Reference fragment (`i`).
    pub ref_index: i64,
    /// Source fragment (`j`).
    pub src_index: i64,
    /// Number of fragments in the scene.
    pub fragment_count: i64,
    /// Row-major 6x6 information matrix, see [`information_matrix`].
    pub information: [f64; 36],
}

/// The 3DMatch / Redwood information matrix of an alignment, from the source points
/// (source frame) that have a counterpart in the reference under the ground truth.
///
/// The benchmark scores an estimate `T_est` of a pair with ground truth `T_gt` by
/// `e^T I e / I[0][0]`, where `Δ = T_gt^-1 T_est` (a motion of the source frame) is
/// written `e = (t, q_xyz)`: its translation and the vector part of its unit
/// quaternion (`w >= 0`). Each point `p` contributes `A^T A` with
/// `A = [I_3 | -2 [p]_x]`: to first order `Δ p - p = t + 2 q_xyz x p = A e`, so the
/// score is the mean squared displacement of the points (metres squared; the
/// benchmark's threshold is 0.2 m, i.e. 0.04), and `I[0][0]` is the number of points.
pub fn information_matrix(points: impl IntoIterator<Item = [f64; 3]>) -> [f64; 36] {
    let mut info = [0f64; 36];
    for [x, y, z] in points {
        // Rows of A: [1 0 0 | 0 2z -2y], [0 1 0 | -2z 0 2x], [0 0 1 | 2y -2x 0].
        let a = [
            [1.0, 0.0, 0.0, 0.0, 2.0 * z, -2.0 * y],
            [0.0, 1.0, 0.0, -2.0 * z, 0.0, 2.0 * x],
            [0.0, 0.0, 1.0, 2.0 * y, -2.0 * x, 0.0],
        ];
        for row in &a {
            for r in 0..6 {
                for c in 0..6 {
                    info[r * 6 + c] += row[r] * row[c];
                }
            }
        }
    }
    info
}

/// Writes a 3DMatch `gt.info` (tab-separated).
pub fn write_gt_info(path: &Path, pairs: &[GtInfoPair]) -> Result<()> {
    let mut s = String::new();
    for p in pairs {
        let _ = writeln!(s, "{}\t{}\t{}", p.ref_index, p.src_index, p.fragment_count);
        for r in 0..6 {
            let row: Vec<String> = (0..6)
                .map(|c| format!("{:.12e}", p.information[r * 6 + c]))
                .collect();
            s.push_str(&row.join("\t"));
            s.push('\n');
        }
    }
    atomic_write_bytes(path, s.as_bytes())
}

/// Reads a 3DMatch `gt.info`; a malformed item is an error naming its line.
pub fn read_gt_info(path: &Path) -> Result<Vec<GtInfoPair>> {
    let text = read_text(path)?;
    let lines: Vec<(usize, &str)> = data_lines(&text).collect();
    if !lines.len().is_multiple_of(7) {
        let n = lines.last().map_or(1, |l| l.0);
        return Err(Error::parse(
            path,
            n,
            format!(
                "expected items of 7 lines (metadata + 6x6), found {} lines",
                lines.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(lines.len() / 7);
    for item in lines.chunks(7) {
        let (meta_line, meta_text) = item[0];
        let meta: Vec<i64> = meta_text
            .split_whitespace()
            .map(|f| f.parse::<i64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::parse(path, meta_line, "metadata must be three integers"))?;
        let [ref_index, src_index, fragment_count]: [i64; 3] = meta
            .try_into()
            .map_err(|_| Error::parse(path, meta_line, "metadata must be three integers"))?;
        let mut information = [0f64; 36];
        for (r, (n, row)) in item[1..].iter().enumerate() {
            let v = parse_numbers(path, *n, row)?;
            if v.len() != 6 {
                return Err(Error::parse(
                    path,
                    *n,
                    "an information row must have 6 numbers",
                ));
            }
            information[r * 6..r * 6 + 6].copy_from_slice(&v);
        }
        out.push(GtInfoPair {
            ref_index,
            src_index,
            fragment_count,
            information,
        });
    }
    Ok(out)
}

/// Reads a 3DMatch-style `gt.log`.
pub fn read_gt_log(path: &Path) -> Result<Vec<GtLogPair>> {
    Ok(read_log(path)?
        .into_iter()
        .map(|e| GtLogPair {
            ref_index: e.meta[0],
            src_index: e.meta[1],
            fragment_count: e.meta[2],
            gt_ref_from_src: e.pose,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn gt_log_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gt.log");
        let pairs: Vec<GtLogPair> = (0..5)
            .map(|i| GtLogPair {
                ref_index: i,
                src_index: i + 2,
                fragment_count: 7,
                gt_ref_from_src: Pose::from_parts(
                    UnitQuaternion::from_euler_angles(0.1 * i as f64, -0.3, 0.7),
                    Vector3::new(0.1, -2.0, i as f64),
                ),
            })
            .collect();
        write_gt_log(&path, &pairs).unwrap();
        let back = read_gt_log(&path).unwrap();
        assert_eq!(back.len(), pairs.len());
        for (a, b) in pairs.iter().zip(&back) {
            assert_eq!(
                (a.ref_index, a.src_index, a.fragment_count),
                (b.ref_index, b.src_index, b.fragment_count)
            );
            assert!(
                (a.gt_ref_from_src.matrix() - b.gt_ref_from_src.matrix())
                    .abs()
                    .max()
                    < 1e-11
            );
        }
    }

    #[test]
    fn gt_log_and_info_are_tab_separated_as_the_benchmark_splits_them() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("gt.log");
        let pair = GtLogPair {
            ref_index: 0,
            src_index: 3,
            fragment_count: 4,
            gt_ref_from_src: Pose::from_parts(
                UnitQuaternion::from_euler_angles(0.1, -0.3, 0.7),
                Vector3::new(0.1, -2.0, 0.5),
            ),
        };
        write_gt_log(&log, std::slice::from_ref(&pair)).unwrap();
        let text = std::fs::read_to_string(&log).unwrap();
        // Every line splits on tabs into its fields, as the evaluators read it.
        let fields: Vec<usize> = text.lines().map(|l| l.split('\t').count()).collect();
        assert_eq!(fields, vec![3, 4, 4, 4, 4], "{text}");
        assert!(!text.contains(' '), "{text}");
        let info = dir.path().join("gt.info");
        let item = GtInfoPair {
            ref_index: 0,
            src_index: 3,
            fragment_count: 4,
            information: information_matrix([[0.5, -0.2, 2.0], [1.0, 0.3, 1.5]]),
        };
        write_gt_info(&info, std::slice::from_ref(&item)).unwrap();
        let text = std::fs::read_to_string(&info).unwrap();
        let fields: Vec<usize> = text.lines().map(|l| l.split('\t').count()).collect();
        assert_eq!(fields, vec![3, 6, 6, 6, 6, 6, 6], "{text}");
        let back = read_gt_info(&info).unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!((back[0].ref_index, back[0].src_index), (0, 3));
        for (a, b) in back[0].information.iter().zip(&item.information) {
            assert!((a - b).abs() <= 1e-11 * b.abs().max(1.0), "{a} vs {b}");
        }
        std::fs::write(&info, "0\t1\t2\n1\t2\n").unwrap();
        let msg = read_gt_info(&info).unwrap_err().to_string();
        assert!(msg.contains("gt.info"), "{msg}");
    }

    /// The benchmark's score of a small error motion, computed as its evaluators do
    /// (translation and quaternion vector part against `gt.info`, over `I[0][0]`),
    /// equals the mean squared displacement of the points, computed directly.
    #[test]
    fn the_information_matrix_scores_an_error_as_the_points_mean_squared_motion() {
        let points: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let t = i as f64;
                [
                    (0.37 * t).sin() * 1.5,
                    (0.11 * t).cos() - 0.2,
                    1.0 + 0.05 * t,
                ]
            })
            .collect();
        let info = information_matrix(points.iter().copied());
        assert_eq!(info[0], 50.0);
        let delta = Pose::from_parts(
            UnitQuaternion::from_euler_angles(0.0004, -0.0007, 0.0002),
            Vector3::new(0.001, -0.0004, 0.0006),
        );
        let q = delta.0.rotation.quaternion();
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        let t = delta.0.translation.vector;
        let e = [t.x, t.y, t.z, sign * q.i, sign * q.j, sign * q.k];
        let mut score = 0.0;
        for r in 0..6 {
            for c in 0..6 {
                score += e[r] * info[r * 6 + c] * e[c];
            }
        }
        score /= info[0];
        let direct: f64 = points
            .iter()
            .map(|&[x, y, z]| {
                let p = nalgebra::Point3::new(x, y, z);
                (delta.transform_point(&p) - p).norm_squared()
            })
            .sum::<f64>()
            / points.len() as f64;
        assert!(direct > 1e-7, "the motion must be visible: {direct}");
        // First order in the motion: equal to a few parts in 1e4.
        assert!(
            (score - direct).abs() < 2e-3 * direct,
            "benchmark score {score} vs direct {direct}"
        );
    }

    #[test]
    fn malformed_items_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.log");
        std::fs::write(&path, "0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n").unwrap();
        let msg = read_log(&path).unwrap_err().to_string();
        assert!(
            msg.contains("bad.log:2") && msg.contains("non-finite"),
            "{msg}"
        );
        std::fs::write(&path, "0 0 1\n1 0 0 0\n0 1 0 0\n").unwrap();
        assert!(read_log(&path).is_err());
    }
}
