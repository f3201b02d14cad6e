//! The Markdown report of a pose-refinement run, and its per-keyframe log line.

use std::fmt::Write as _;

use field::optimize::KeyframeDiagnostics;
use rgbd::Sequence;
use rgbd::sequence::ColorRegistration;

use super::RelativeErrors;
use super::run::RefineConfig;
use crate::train::unsupervised::Recovery;

/// What the report says.
pub(super) struct Report<'a> {
    pub(super) config: &'a RefineConfig,
    pub(super) sequence: &'a Sequence,
    pub(super) keyframes: usize,
    /// The end of the subsequence (exclusive frame index).
    pub(super) end: usize,
    pub(super) init_label: &'a str,
    pub(super) wall_s: f64,
    pub(super) command: &'a [String],
    /// Relative errors of the initial and the refined poses, with ground truth.
    pub(super) errors: Option<&'a (RelativeErrors, RelativeErrors)>,
}

impl Report<'_> {
    /// The report: settings, colour, recovery, command and provenance, and the error
    /// table where the sequence has ground truth.
    pub(super) fn markdown(&self) -> String {
        let (c, f) = (self.config, &self.config.field);
        let title = if self.sequence.name == c.dataset {
            self.sequence.name.clone()
        } else {
            format!("{} ({})", self.sequence.name, c.dataset)
        };
        let mut report = String::new();
        let mut line = |s: String| report.push_str(&s);
        line(format!("# Frame-to-model pose refinement: {title}\n\n"));
        line(format!(
            "{} keyframes (frames {}..{}, every {}), initial poses: {}; {} rays per keyframe, {} + {} samples, {} tracking / {} mapping iterations ({} on the anchor), batch {}, seed {}; {:.0} s on {} threads.\n\n",
            self.keyframes,
            c.start,
            self.end,
            c.keyframe_every,
            self.init_label,
            f.rays_per_keyframe,
            f.sampling.uniform,
            f.sampling.surface,
            f.tracking_iters,
            f.mapping_iters,
            f.first_mapping_iters,
            f.batch_size,
            f.seed,
            self.wall_s,
            rayon::current_num_threads(),
        ));
        line(format!(
            "Colour: {}; dropped within {} px of depth edges; exposure {}. Tracking: {} sample depths, learning rates from {} to {} times the pose rates, {}. Mapping: poses stepped every {} iterations.\n\n",
            match self.sequence.color_registration {
                ColorRegistration::Reproject(k) => format!(
                    "reprojected from the colour camera (fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1}, colour from depth {:?} m)",
                    k.fx, k.fy, k.cx, k.cy, k.color_from_depth_translation_m
                ),
                _ => "as stored".into(),
            },
            f.color_mask.edge_px,
            if f.exposure {
                "learnt per keyframe"
            } else {
                "not modelled"
            },
            if f.tracking_fixed_samples {
                "fixed"
            } else {
                "fresh"
            },
            f.tracking_lr_start_factor,
            f.tracking_lr_end_factor,
            if f.tracking_constant_velocity {
                "from the given and the constant-velocity pose"
            } else {
                "from the given pose"
            },
            f.mapping_pose_every,
        ));
        line(format!(
            "Recovery: {}.\n\n",
            match c.recovery {
                Recovery::Fpfh =>
                    "a keyframe whose tracking does not converge is tracked again from FPFH + RANSAC + ICP onto the previous keyframe",
                Recovery::None => "none",
            }
        ));
        line(format!(
            "Command: `{}`\n\nRevision {}, {}, {} UTC.\n\n",
            rgbd::provenance::shell_words(self.command),
            rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into()),
            rgbd::provenance::machine(),
            rgbd::provenance::utc_now()
        ));
        match self.errors {
            Some((before, after)) => {
                line(
                    "Relative pose errors of consecutive keyframes (mean / median):\n\n| poses | rotation (deg) | translation (cm) |\n|---|---|---|\n"
                        .into(),
                );
                for (label, e) in [
                    (self.init_label, before),
                    ("frame-to-model (refined)", after),
                ] {
                    let (rm, rmed) = e.rotation_deg();
                    let (tm, tmed) = e.translation_cm();
                    line(format!(
                        "| {label} | {rm:.2} / {rmed:.2} | {tm:.2} / {tmed:.2} |\n"
                    ));
                }
            }
            None => line("The sequence has no ground truth: no errors.\n".into()),
        }
        report
    }
}

/// The log line of keyframe `index` of `total`: skipped with its reason, or its
/// tracking and mapping losses and times, with its notes.
pub(super) fn keyframe_line(index: usize, total: usize, d: &KeyframeDiagnostics) -> String {
    let mut line = match &d.skipped {
        Some(why) => format!("keyframe {index}/{}: skipped: {why}", total - 1),
        None => format!(
            "keyframe {index}/{}: tracking loss {:.4} -> {:.4} (best at iteration {}, {:.1} s), mapping loss {:.4} ({:.1} s), exposure gain {:.3} bias {:+.3}",
            total - 1,
            d.tracking_loss_first,
            d.tracking_loss_best,
            d.tracking_best_iter,
            d.tracking_s,
            d.mapping_loss_last,
            d.mapping_s,
            d.exposure[0].exp(),
            d.exposure[1]
        ),
    };
    for note in &d.notes {
        let _ = write!(line, "; {note}");
    }
    line
}
