//! Dataset inspection: load every frame of a sequence, validate it, summarise it.

use std::fmt::Write as _;

use rayon::prelude::*;
use rgbd::geometry::pose_error::translation_error_m;
use rgbd::image::is_valid_depth;
use rgbd::{Pose, Sequence};

/// Depths beyond this are flagged: almost surely a wrong depth scale.
pub const IMPLAUSIBLE_DEPTH_M: f32 = 20.0;

/// Frame spacings whose mean motion the summary reports (the UR&R protocols).
pub const MOTION_SPACINGS: [usize; 2] = [20, 50];

/// What one frame looked like.
#[derive(Clone, Debug, Default, PartialEq)]
struct FrameStats {
    valid: usize,
    pixels: usize,
    min_m: f32,
    max_m: f32,
    median_m: f32,
}

/// Mean relative motion between frames `spacing` apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    /// Frame spacing.
    pub spacing: usize,
    /// Number of posed pairs averaged.
    pub pairs: usize,
    /// Mean translation, metres.
    pub mean_translation_m: f64,
    /// Mean rotation, degrees.
    pub mean_rotation_deg: f64,
}

/// The summary of one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceReport {
    /// Sequence name.
    pub name: String,
    /// Frames listed.
    pub frames: usize,
    /// Depth-grid resolution.
    pub resolution: (u32, u32),
    /// Frames that loaded and passed every check.
    pub frames_ok: usize,
    /// Frames with a pose.
    pub posed: usize,
    /// Smallest valid depth over all frames, metres.
    pub depth_min_m: f32,
    /// Median of the per-frame median depths, metres.
    pub depth_median_m: f32,
    /// Largest valid depth, metres.
    pub depth_max_m: f32,
    /// Fraction of pixels without depth, over all frames.
    pub hole_fraction: f64,
    /// Path length of the camera centres, metres.
    pub trajectory_length_m: f64,
    /// Mean motion per spacing in [`MOTION_SPACINGS`] (absent when too few frames).
    pub motion: Vec<Motion>,
    /// Everything wrong, one line each (file named); empty means clean.
    pub problems: Vec<String>,
    /// The reader's notes (frames dropped, and why).
    pub notes: Vec<String>,
}

impl SequenceReport {
    /// True when every frame loaded and passed.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Loads and checks every frame of `seq` (in parallel; `on_frame` is called once per
/// frame, from any thread, for progress).
pub fn check_sequence(seq: &Sequence, on_frame: &(dyn Fn() + Sync)) -> SequenceReport {
    let results: Vec<Result<FrameStats, FrameProblem>> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let r = check_frame(seq, i);
            on_frame();
            r
        })
        .collect();
    let mut problems = Vec::new();
    let mut stats = Vec::new();
    for r in results {
        match r {
            Ok(s) => stats.push(s),
            Err(e) => problems.push(e.to_string()),
        }
    }
    let poses = seq.poses();
    let posed = poses.iter().filter(|p| p.is_some()).count();
    let (valid, pixels) = stats
        .iter()
        .fold((0usize, 0usize), |(v, p), s| (v + s.valid, p + s.pixels));
    let mut medians: Vec<f32> = stats
        .iter()
        .filter(|s| s.valid > 0)
        .map(|s| s.median_m)
        .collect();
    medians.sort_by(f32::total_cmp);
    let fold = |init: f32, f: fn(f32, f32) -> f32, get: fn(&FrameStats) -> f32| {
        stats.iter().filter(|s| s.valid > 0).map(get).fold(init, f)
    };
    SequenceReport {
        name: seq.name.clone(),
        frames: seq.len(),
        resolution: (seq.intrinsics.width, seq.intrinsics.height),
        frames_ok: stats.len(),
        posed,
        depth_min_m: fold(f32::INFINITY, f32::min, |s| s.min_m),
        depth_median_m: medians.get(medians.len() / 2).copied().unwrap_or(f32::NAN),
        depth_max_m: fold(0.0, f32::max, |s| s.max_m),
        hole_fraction: if pixels == 0 {
            1.0
        } else {
            1.0 - valid as f64 / pixels as f64
        },
        trajectory_length_m: trajectory_length(&poses),
        motion: MOTION_SPACINGS
            .iter()
            .filter_map(|&s| mean_motion(&poses, s))
            .collect(),
        problems,
        notes: seq.notes.clone(),
    }
}

/// What is wrong with one frame (each names its file or frame).
#[derive(Debug, thiserror::Error)]
enum FrameProblem {
    /// The frame does not load.
    #[error(transparent)]
    Load(#[from] rgbd::Error),
    /// Not one valid depth.
    #[error("{}: no valid depth at all", .0.display())]
    NoDepth(std::path::PathBuf),
    /// Depths past [`IMPLAUSIBLE_DEPTH_M`].
    #[error("{}: depth up to {max_m:.1} m (is the depth scale right?)", file.display())]
    ImplausibleDepth {
        /// The depth file.
        file: std::path::PathBuf,
        /// Its largest depth.
        max_m: f32,
    },
    /// A pose whose rotation is not a rotation.
    #[error("frame {frame}: rotation not orthonormal ({deviation:.2e})")]
    NotOrthonormal {
        /// The frame's id.
        frame: String,
        /// How far `R^T R` is from the identity.
        deviation: f64,
    },
    /// A pose with a NaN or infinite translation.
    #[error("frame {0}: non-finite translation")]
    Translation(String),
}

fn check_frame(seq: &Sequence, i: usize) -> Result<FrameStats, FrameProblem> {
    let frame = seq.load(i)?;
    let record = &seq.records[i];
    let depth_file = &record.depth_path;
    let mut depths: Vec<f32> = frame
        .depth
        .data
        .iter()
        .copied()
        .filter(|d| is_valid_depth(*d))
        .collect();
    if depths.is_empty() {
        return Err(FrameProblem::NoDepth(depth_file.clone()));
    }
    depths.sort_by(f32::total_cmp);
    let stats = FrameStats {
        valid: depths.len(),
        pixels: frame.depth.data.len(),
        min_m: depths[0],
        max_m: depths[depths.len() - 1],
        median_m: depths[depths.len() / 2],
    };
    if stats.max_m > IMPLAUSIBLE_DEPTH_M {
        return Err(FrameProblem::ImplausibleDepth {
            file: depth_file.clone(),
            max_m: stats.max_m,
        });
    }
    if let Some(p) = &frame.world_from_camera {
        let r = p.rotation_matrix();
        let deviation = rgbd::pose::orthonormality_deviation(&r);
        if !(deviation < 1e-9 && (r.determinant() - 1.0).abs() < 1e-9) {
            return Err(FrameProblem::NotOrthonormal {
                frame: frame.id.clone(),
                deviation,
            });
        }
        if p.translation().iter().any(|v| !v.is_finite()) {
            return Err(FrameProblem::Translation(frame.id.clone()));
        }
    }
    Ok(stats)
}

fn trajectory_length(poses: &[Option<Pose>]) -> f64 {
    poses
        .windows(2)
        .filter_map(|w| match (&w[0], &w[1]) {
            (Some(a), Some(b)) => Some(translation_error_m(a, b)),
            _ => None,
        })
        .sum()
}

/// Mean relative motion of posed frames `spacing` list positions apart.
pub fn mean_motion(poses: &[Option<Pose>], spacing: usize) -> Option<Motion> {
    let (mut t, mut r, mut n) = (0.0, 0.0, 0usize);
    for i in 0..poses.len().saturating_sub(spacing) {
        if let (Some(a), Some(b)) = (&poses[i], &poses[i + spacing]) {
            let rel = rgbd::pair::relative_pose(a, b);
            t += rel.translation().norm();
            r += rel.angle_deg();
            n += 1;
        }
    }
    (n > 0).then(|| Motion {
        spacing,
        pairs: n,
        mean_translation_m: t / n as f64,
        mean_rotation_deg: r / n as f64,
    })
}

/// The summary table, Markdown-compatible, one row per sequence.
pub fn format_table(reports: &[SequenceReport]) -> String {
    let mut s = String::new();
    let header = [
        "sequence",
        "frames",
        "ok",
        "posed",
        "resolution",
        "depth min/median/max (m)",
        "holes",
        "trajectory (m)",
        "motion @20 (m / deg)",
        "motion @50 (m / deg)",
    ];
    let _ = writeln!(s, "| {} |", header.join(" | "));
    let _ = writeln!(
        s,
        "|{}|",
        header.iter().map(|_| "---").collect::<Vec<_>>().join("|")
    );
    for r in reports {
        let motion = |spacing: usize| {
            r.motion
                .iter()
                .find(|m| m.spacing == spacing)
                .map_or("-".to_string(), |m| {
                    format!("{:.3} / {:.1}", m.mean_translation_m, m.mean_rotation_deg)
                })
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {}x{} | {:.3} / {:.3} / {:.3} | {:.1} % | {:.2} | {} | {} |",
            r.name,
            r.frames,
            r.frames_ok,
            r.posed,
            r.resolution.0,
            r.resolution.1,
            r.depth_min_m,
            r.depth_median_m,
            r.depth_max_m,
            100.0 * r.hole_fraction,
            r.trajectory_length_m,
            motion(20),
            motion(50)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn mean_motion_of_a_steady_trajectory() {
        // 5 cm and 1 degree per frame about z: 20 frames apart is 1 m and 20 degrees.
        let poses: Vec<Option<Pose>> = (0..30)
            .map(|i| {
                Some(Pose::from_parts(
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (i as f64).to_radians()),
                    Vector3::new(0.05 * i as f64, 0.0, 0.0),
                ))
            })
            .collect();
        let m = mean_motion(&poses, 20).unwrap();
        assert_eq!(m.pairs, 10);
        assert!((m.mean_translation_m - 1.0).abs() < 1e-9);
        assert!((m.mean_rotation_deg - 20.0).abs() < 1e-9);
        assert!((trajectory_length(&poses) - 29.0 * 0.05).abs() < 1e-9);
        assert!(mean_motion(&poses, 50).is_none());
    }
}
