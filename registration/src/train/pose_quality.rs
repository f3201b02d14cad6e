//! The quality of the poses the unsupervised stages trained on, **for reporting only**
//! (METHOD.md §8, the paper's pose-quality table: mean / median rotation and
//! translation error of keyframe pairs rotated more than 20 deg, and of all pairs).
//!
//! Pairs are every two keyframes `a < b` of a trained subsequence whose frames both
//! have ground truth; the error compares `a_from_b` of the recorded poses with the
//! ground truth's (`rgbd::geometry::pose_error`). "Rotated more than 20 deg" is by the
//! ground truth's relative rotation. Frame-to-model records give three rows per set of
//! pairs (untracked, tracked, mapped: the poses F trained on); frame-to-frame records one
//! (`chained`, F's own registrations, which it trained on). Skipped subsequences are left
//! out (they trained nothing).

use std::fmt::Write as _;
use std::path::Path;

use rgbd::Pose;
use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};

use super::Stage;
use super::unsupervised::SubsequenceRecord;
use crate::pose_refinement::mean_median;
use crate::train::error::Result;

/// Rotation of the ground truth above which a pair counts as "rotated" (degrees).
pub const ROTATED_DEG: f64 = 20.0;

/// Rotation (deg) and translation (m) errors of keyframe pairs.
type Errors = Vec<(f64, f64)>;

/// One row of `pose_quality.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseQualityRow {
    /// Subsequence index, or `all`.
    pub subsequence: String,
    /// Which poses: `untracked`, `tracked`, `mapped` or `chained`.
    pub poses: String,
    /// `all` or `rotated>20deg`.
    pub pairs: String,
    /// Number of keyframe pairs.
    pub count: usize,
    /// Mean rotation error, degrees.
    pub rotation_mean_deg: f64,
    /// Median rotation error, degrees.
    pub rotation_median_deg: f64,
    /// Mean translation error, centimetres.
    pub translation_mean_cm: f64,
    /// Median translation error, centimetres.
    pub translation_median_cm: f64,
}

/// The rows of `records` against the ground truth `gt(sequence, frame index)`: per
/// trained subsequence, then over all of them.
pub fn pose_quality(
    records: &[SubsequenceRecord],
    gt: &dyn Fn(&str, usize) -> Option<Pose>,
) -> Vec<PoseQualityRow> {
    let mut rows = Vec::new();
    // Errors (rotation deg, translation m) pooled over the subsequences, by (kind, subset).
    let mut pooled: Vec<(String, String, Errors)> = Vec::new();
    for r in records.iter().filter(|r| r.skipped.is_none()) {
        let kinds: Vec<(&str, &[Pose])> = match r.stage {
            Stage::F2m => vec![
                ("untracked", &r.untracked),
                ("tracked", &r.tracked),
                ("mapped", &r.mapped),
            ],
            _ => vec![("chained", &r.mapped)],
        };
        let truth: Vec<Option<Pose>> = r.keyframes.iter().map(|&f| gt(&r.sequence, f)).collect();
        for (kind, poses) in kinds {
            let mut all = Vec::new();
            let mut rotated = Vec::new();
            for a in 0..poses.len() {
                for b in a + 1..poses.len() {
                    let (Some(ga), Some(gb)) = (truth[a], truth[b]) else {
                        continue;
                    };
                    let g = Pose(ga.inverse().0 * gb.0);
                    let e = Pose(poses[a].inverse().0 * poses[b].0);
                    let err = (rotation_error_deg(&e, &g), translation_error_m(&e, &g));
                    all.push(err);
                    if g.angle_deg() > ROTATED_DEG {
                        rotated.push(err);
                    }
                }
            }
            if all.is_empty() {
                continue; // no ground truth for two of its keyframes
            }
            for (subset, errors) in [("all", all), ("rotated>20deg", rotated)] {
                rows.push(row(&r.index.to_string(), kind, subset, &errors));
                match pooled.iter_mut().find(|(k, s, _)| k == kind && s == subset) {
                    Some((_, _, v)) => v.extend(errors),
                    None => pooled.push((kind.into(), subset.into(), errors)),
                }
            }
        }
    }
    for (kind, subset, errors) in &pooled {
        rows.push(row("all", kind, subset, errors));
    }
    rows
}

fn row(subsequence: &str, kind: &str, subset: &str, errors: &[(f64, f64)]) -> PoseQualityRow {
    let r: Vec<f64> = errors.iter().map(|e| e.0).collect();
    let t: Vec<f64> = errors.iter().map(|e| 100.0 * e.1).collect();
    let (rm, rmed) = mean_median(&r);
    let (tm, tmed) = mean_median(&t);
    PoseQualityRow {
        subsequence: subsequence.into(),
        poses: kind.into(),
        pairs: subset.into(),
        count: errors.len(),
        rotation_mean_deg: rm,
        rotation_median_deg: rmed,
        translation_mean_cm: tm,
        translation_median_cm: tmed,
    }
}

/// Writes `rows` as CSV (atomically).
pub fn write_csv(path: &Path, rows: &[PoseQualityRow]) -> Result<()> {
    let mut out = String::from(
        "subsequence,poses,pairs,count,rotation_mean_deg,rotation_median_deg,translation_mean_cm,translation_median_cm\n",
    );
    for r in rows {
        writeln!(
            out,
            "{},{},{},{},{:.4},{:.4},{:.4},{:.4}",
            r.subsequence,
            r.poses,
            r.pairs,
            r.count,
            r.rotation_mean_deg,
            r.rotation_median_deg,
            r.translation_mean_cm,
            r.translation_median_cm
        )
        .expect("writing to a string");
    }
    rgbd::io::atomic_write_bytes(path, out.as_bytes())?;
    Ok(())
}

/// The pooled rows as a Markdown table (the paper's layout: mean / median).
pub fn markdown(rows: &[PoseQualityRow]) -> String {
    let mut out = String::from(
        "| poses | pairs | count | rotation (deg) mean / median | translation (cm) mean / median |\n|---|---|---|---|---|\n",
    );
    let pair = |count: usize, a: f64, b: f64| {
        if count == 0 {
            "-".to_string()
        } else {
            format!("{a:.2} / {b:.2}")
        }
    };
    for r in rows.iter().filter(|r| r.subsequence == "all") {
        writeln!(
            out,
            "| {} | {} | {} | {} | {} |",
            r.poses,
            r.pairs,
            r.count,
            pair(r.count, r.rotation_mean_deg, r.rotation_median_deg),
            pair(r.count, r.translation_mean_cm, r.translation_median_cm)
        )
        .expect("writing to a string");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn record(stage: Stage, poses: Vec<Pose>) -> SubsequenceRecord {
        SubsequenceRecord {
            index: 0,
            epoch: 0,
            sequence: "s".into(),
            keyframes: (0..poses.len()).map(|i| 10 * i).collect(),
            frame_ids: Vec::new(),
            stage,
            skipped: None,
            registrations: Vec::new(),
            untracked: poses.clone(),
            tracked: poses.clone(),
            mapped: poses,
            field: Vec::new(),
            steps: Vec::new(),
            seconds: 0.0,
            resident_mib: None,
        }
    }

    /// Ground truth turning 15 deg per keyframe about z; the estimate adds exactly
    /// 1 deg about x and 2 cm along x to the last keyframe only: pairs with it are off
    /// by those amounts, the others by nothing, and only pairs two or more keyframes
    /// apart are rotated more than 20 deg.
    #[test]
    fn errors_of_every_keyframe_pair_split_by_ground_truth_rotation() {
        let gt: Vec<Pose> = (0..4)
            .map(|i| {
                Pose::from_parts(
                    UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        (15.0 * i as f64).to_radians(),
                    ),
                    Vector3::new(0.1 * i as f64, 0.0, 0.0),
                )
            })
            .collect();
        let nudge = Pose::from_parts(
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1f64.to_radians()),
            Vector3::new(0.02, 0.0, 0.0),
        );
        let mut est = gt.clone();
        est[3] = Pose(gt[3].0 * nudge.0);
        let rows = pose_quality(&[record(Stage::F2f, est)], &|s, f| {
            assert_eq!(s, "s");
            Some(gt[f / 10])
        });
        let find = |sub: &str, pairs: &str| {
            rows.iter()
                .find(|r| r.subsequence == sub && r.pairs == pairs && r.poses == "chained")
                .unwrap()
                .clone()
        };
        let all = find("all", "all");
        assert_eq!(all.count, 6);
        // Three of six pairs include keyframe 3: 1 deg each.
        assert!((all.rotation_mean_deg - 0.5).abs() < 1e-9, "{all:?}");
        assert!((all.rotation_median_deg - 0.5).abs() < 1e-9, "{all:?}");
        assert!((all.translation_mean_cm - 1.0).abs() < 1e-9, "{all:?}");
        // Rotated > 20 deg: (0,2), (1,3), (0,3); two include keyframe 3.
        let rotated = find("all", "rotated>20deg");
        assert_eq!(rotated.count, 3);
        assert!(
            (rotated.rotation_median_deg - 1.0).abs() < 1e-9,
            "{rotated:?}"
        );
        assert!(
            (rotated.rotation_mean_deg - 2.0 / 3.0).abs() < 1e-9,
            "{rotated:?}"
        );
        // One subsequence: its own row equals the pooled one.
        let own = find("0", "all");
        assert_eq!(
            PoseQualityRow {
                subsequence: "all".into(),
                ..own
            },
            all
        );
        // Frame-to-model records give three kinds; skipped ones none.
        let mut skipped = record(Stage::F2m, gt.clone());
        skipped.skipped = Some("no".into());
        assert!(pose_quality(&[skipped], &|_, f| Some(gt[f / 10])).is_empty());
        let kinds: Vec<String> =
            pose_quality(&[record(Stage::F2m, gt.clone())], &|_, f| Some(gt[f / 10]))
                .into_iter()
                .filter(|r| r.subsequence == "all" && r.pairs == "all")
                .map(|r| r.poses)
                .collect();
        assert_eq!(kinds, ["untracked", "tracked", "mapped"]);
    }
}
