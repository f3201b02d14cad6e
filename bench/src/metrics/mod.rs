//! The metrics, each implemented once (METHOD-SOURCES.md §2): rotation error (deg),
//! translation error (cm), UR&R's Chamfer distance, the inlier ratio, their accuracies
//! at thresholds, means and medians; and the 3D-PSNR used for splits.

pub mod aggregate;
pub mod chamfer;
pub mod pixel_probe;
pub mod psnr3d;
pub mod tiles;

use nalgebra::Point3;
use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
use rgbd::{Correspondence, Pose};
use serde::{Deserialize, Serialize};

/// A correspondence is an inlier when its residual under the ground truth is below this.
pub const INLIER_THRESHOLD_M: f64 = 0.1;

/// The three error metrics of the paper's tables.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Metric {
    /// Geodesic rotation error, degrees.
    RotationDeg,
    /// Translation error, centimetres.
    TranslationCm,
    /// UR&R's Chamfer distance (x1000, in 1e-3 m²).
    Chamfer,
}

impl Metric {
    /// All three, in table order.
    pub const ALL: [Metric; 3] = [Metric::RotationDeg, Metric::TranslationCm, Metric::Chamfer];

    /// The accuracy thresholds of UR&R / the paper.
    pub fn thresholds(self) -> [f64; 3] {
        match self {
            Metric::RotationDeg => [5.0, 10.0, 45.0],
            Metric::TranslationCm => [5.0, 10.0, 25.0],
            Metric::Chamfer => [1.0, 5.0, 10.0],
        }
    }

    /// Column-group title.
    pub fn title(self) -> &'static str {
        match self {
            Metric::RotationDeg => "Rotation (deg)",
            Metric::TranslationCm => "Translation (cm)",
            Metric::Chamfer => "Chamfer",
        }
    }

    /// Short key for files (`rre_deg`, `rte_cm`, `chamfer`).
    pub fn key(self) -> &'static str {
        match self {
            Metric::RotationDeg => "rre_deg",
            Metric::TranslationCm => "rte_cm",
            Metric::Chamfer => "chamfer",
        }
    }
}

/// The errors of one estimate on one pair.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairErrors {
    /// Rotation error, degrees.
    pub rre_deg: f64,
    /// Translation error, centimetres.
    pub rte_cm: f64,
    /// Chamfer distance (UR&R).
    pub chamfer: f64,
}

impl PairErrors {
    /// The value of one metric.
    pub fn get(&self, m: Metric) -> f64 {
        match m {
            Metric::RotationDeg => self.rre_deg,
            Metric::TranslationCm => self.rte_cm,
            Metric::Chamfer => self.chamfer,
        }
    }

    /// Element-wise maximum.
    pub fn max(&self, other: &PairErrors) -> PairErrors {
        PairErrors {
            rre_deg: self.rre_deg.max(other.rre_deg),
            rte_cm: self.rte_cm.max(other.rte_cm),
            chamfer: self.chamfer.max(other.chamfer),
        }
    }
}

/// All errors of `est` against `gt` on a pair whose dense 128x128 clouds are given.
/// For several estimates of one pair, [`PairMetrics`] shares the ground-truth work.
pub fn pair_errors(
    est: &Pose,
    gt: &Pose,
    src_dense: &[Point3<f32>],
    ref_dense: &[Point3<f32>],
) -> PairErrors {
    PairMetrics::new(src_dense, ref_dense, gt).errors(est)
}

/// One pair's ground truth, prepared once for the errors of every estimate on it.
pub struct PairMetrics {
    gt_ref_from_src: Pose,
    chamfer: chamfer::ChamferPair,
    /// The identity's errors, asked for twice on most pairs (eval's baseline and the
    /// `identity` method), computed once.
    identity: std::sync::OnceLock<PairErrors>,
}

impl PairMetrics {
    /// Prepares the pair (see [`chamfer::ChamferPair`]).
    pub fn new(
        src_dense: &[Point3<f32>],
        ref_dense: &[Point3<f32>],
        gt_ref_from_src: &Pose,
    ) -> Self {
        PairMetrics {
            gt_ref_from_src: *gt_ref_from_src,
            chamfer: chamfer::ChamferPair::new(src_dense, ref_dense, gt_ref_from_src),
            identity: Default::default(),
        }
    }

    /// As [`Self::new`], for dense clouds of depth images with these intrinsics: the
    /// same values, most searches through the images (see [`chamfer::ChamferPair::with_images`]).
    pub fn with_images(
        src_dense: &[Point3<f32>],
        ref_dense: &[Point3<f32>],
        src_k: &rgbd::Intrinsics,
        ref_k: &rgbd::Intrinsics,
        gt_ref_from_src: &Pose,
    ) -> Self {
        PairMetrics {
            gt_ref_from_src: *gt_ref_from_src,
            chamfer: chamfer::ChamferPair::with_images(
                src_dense,
                ref_dense,
                src_k,
                ref_k,
                gt_ref_from_src,
            ),
            identity: Default::default(),
        }
    }

    /// The errors of one estimate.
    pub fn errors(&self, est_ref_from_src: &Pose) -> PairErrors {
        if *est_ref_from_src == Pose::identity() {
            return *self.identity.get_or_init(|| self.compute(est_ref_from_src));
        }
        self.compute(est_ref_from_src)
    }

    fn compute(&self, est_ref_from_src: &Pose) -> PairErrors {
        let gt = &self.gt_ref_from_src;
        PairErrors {
            rre_deg: rotation_error_deg(est_ref_from_src, gt),
            rte_cm: 100.0 * translation_error_m(est_ref_from_src, gt),
            chamfer: self.chamfer.distance(est_ref_from_src),
        }
    }
}

/// Fraction of correspondences whose residual under the ground truth is below
/// [`INLIER_THRESHOLD_M`]; `None` for an empty set.
pub fn inlier_ratio(correspondences: &[Correspondence], gt_ref_from_src: &Pose) -> Option<f64> {
    if correspondences.is_empty() {
        return None;
    }
    let inliers = correspondences
        .iter()
        .filter(|c| {
            let moved = gt_ref_from_src.transform_point(&c.src.cast::<f64>());
            (moved - c.reference.cast::<f64>()).norm() < INLIER_THRESHOLD_M
        })
        .count();
    Some(inliers as f64 / correspondences.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn inlier_ratio_counts_residuals_under_ten_centimetres() {
        let gt = Pose::from_parts(UnitQuaternion::identity(), Vector3::new(1.0, 0.0, 0.0));
        let c = |dx: f32| Correspondence {
            src: Point3::new(0.0, 0.0, 1.0),
            reference: Point3::new(1.0 + dx, 0.0, 1.0),
            weight: 1.0,
        };
        let set = [c(0.0), c(0.05), c(0.099), c(0.2)];
        assert_eq!(inlier_ratio(&set, &gt), Some(0.75));
        assert_eq!(inlier_ratio(&[], &gt), None);
    }

    #[test]
    fn the_identity_read_back_is_the_identity_and_its_errors_are_shared() {
        // Estimates come back from the runs' files as row-major matrices: the identity
        // must still be recognised.
        let read_back = Pose::from_row_major(&Pose::identity().row_major()).unwrap();
        assert_eq!(read_back, Pose::identity());
        let gt = Pose::from_parts(UnitQuaternion::identity(), Vector3::new(0.2, 0.0, 0.0));
        let src = vec![Point3::new(0.0f32, 0.0, 1.0), Point3::new(0.5, 0.0, 1.0)];
        let metrics = PairMetrics::new(&src, &src, &gt);
        let first = metrics.errors(&read_back);
        assert_eq!(first, metrics.compute(&Pose::identity()));
        assert_eq!(metrics.errors(&Pose::identity()), first);
        assert!((first.rte_cm - 20.0).abs() < 1e-9 && first.chamfer > 0.0);
    }

    #[test]
    fn errors_of_a_known_offset() {
        let gt = Pose::identity();
        let est = Pose::from_parts(
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 3f64.to_radians()),
            Vector3::new(0.0, 0.04, 0.03),
        );
        let pts = vec![Point3::new(0.0f32, 0.0, 1.0)];
        let e = pair_errors(&est, &gt, &pts, &pts);
        assert!((e.rre_deg - 3.0).abs() < 1e-9);
        assert!((e.rte_cm - 5.0).abs() < 1e-9);
        assert!(e.chamfer > 0.0);
    }
}
