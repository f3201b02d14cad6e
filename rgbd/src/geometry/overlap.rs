//! The overlap ratio of a frame pair: the one definition used for Sim-RGBD's pair
//! filter (`simgen`) and for the benchmark's overlap bins (`bench`).
//!
//! Definition (METHOD-SOURCES.md §7, PREDATOR's convention at KPFCN's scale): both
//! clouds are voxel-down-sampled (`voxel_m`, centroid rule), the source voxels are
//! moved into the reference frame with `gt_ref_from_src`, and the overlap is the
//! fraction of source voxels whose nearest reference voxel is closer than `radius_m`.
//! It is directional, source → reference.

use crate::cloud::PointCloud;
use crate::frame::RgbdFrame;
use crate::geometry::knn::NearestNeighbors;
use crate::geometry::voxel::voxel_downsample;
use crate::pose::Pose;
use nalgebra::Point3;

/// The two lengths that define the overlap ratio.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OverlapParams {
    /// Voxel edge for down-sampling both clouds, metres.
    pub voxel_m: f64,
    /// A source voxel overlaps when a reference voxel is closer than this, metres.
    pub radius_m: f64,
}

impl Default for OverlapParams {
    /// 2.5 cm voxels and a 3.75 cm radius (KPFCN input scale, PREDATOR's radius).
    fn default() -> Self {
        OverlapParams {
            voxel_m: 0.025,
            radius_m: 0.0375,
        }
    }
}

/// A cloud voxel-down-sampled and indexed once, for many overlap queries.
pub struct PreparedCloud {
    /// The voxel centroids, in the cloud's own frame.
    pub voxels: PointCloud,
    index: NearestNeighbors,
}

impl PreparedCloud {
    /// Down-samples and indexes `cloud`.
    pub fn new(cloud: &PointCloud, params: &OverlapParams) -> Self {
        let voxels = voxel_downsample(cloud, params.voxel_m);
        let index = NearestNeighbors::new(&voxels.positions);
        PreparedCloud { voxels, index }
    }
}

/// Overlap of `src` onto `reference` (fraction in [0, 1]); 0 when the source is empty.
pub fn overlap_prepared(
    reference: &PreparedCloud,
    src: &PreparedCloud,
    gt_ref_from_src: &Pose,
    params: &OverlapParams,
) -> f64 {
    if src.voxels.is_empty() {
        return 0.0;
    }
    let hits = overlapping_source_voxels(reference, src, gt_ref_from_src, params).len();
    hits as f64 / src.voxels.len() as f64
}

/// The source voxels (in the source frame) that overlap the reference under
/// `gt_ref_from_src`: those the overlap ratio counts.
pub fn overlapping_source_voxels(
    reference: &PreparedCloud,
    src: &PreparedCloud,
    gt_ref_from_src: &Pose,
    params: &OverlapParams,
) -> Vec<Point3<f32>> {
    let moved: Vec<_> = src
        .voxels
        .positions
        .iter()
        .map(|p| gt_ref_from_src.transform_point_f32(p))
        .collect();
    let r = params.radius_m as f32;
    reference
        .index
        .nearest_distances(&moved)
        .iter()
        .zip(&src.voxels.positions)
        .filter(|(d, _)| **d < r)
        .map(|(_, p)| *p)
        .collect()
}

/// Overlap of the source cloud onto the reference cloud, each in its camera frame.
pub fn overlap_ratio(
    ref_cloud: &PointCloud,
    src_cloud: &PointCloud,
    gt_ref_from_src: &Pose,
    params: &OverlapParams,
) -> f64 {
    overlap_prepared(
        &PreparedCloud::new(ref_cloud, params),
        &PreparedCloud::new(src_cloud, params),
        gt_ref_from_src,
        params,
    )
}

/// Overlap of two frames' valid-depth clouds (see the module doc).
pub fn frame_overlap(
    ref_frame: &RgbdFrame,
    src_frame: &RgbdFrame,
    gt_ref_from_src: &Pose,
    params: &OverlapParams,
) -> f64 {
    overlap_ratio(
        &ref_frame.point_cloud(),
        &src_frame.point_cloud(),
        gt_ref_from_src,
        params,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    fn grid(x0: f32, x1: f32, step: f32) -> PointCloud {
        let mut pts = Vec::new();
        let mut x = x0;
        while x < x1 {
            let mut y = 0.0;
            while y < 1.0 {
                pts.push(Point3::new(x, y, 2.0));
                y += step;
            }
            x += step;
        }
        PointCloud::from_positions(pts)
    }

    #[test]
    fn half_overlapping_planes() {
        // Reference covers x in [0, 1), source covers x in [0, 1) shifted by 0.5 m:
        // under the true pose half of the source lands on the reference.
        let reference = grid(0.0, 1.0, 0.01);
        let src = grid(0.0, 1.0, 0.01);
        let ref_from_src = Pose::from_parts(Default::default(), Vector3::new(0.5, 0.0, 0.0));
        let o = overlap_ratio(&reference, &src, &ref_from_src, &OverlapParams::default());
        assert!((o - 0.5).abs() < 0.05, "overlap {o}");
        assert_eq!(
            overlap_ratio(
                &reference,
                &src,
                &Pose::identity(),
                &OverlapParams::default()
            ),
            1.0
        );
        let far = Pose::from_parts(Default::default(), Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(
            overlap_ratio(&reference, &src, &far, &OverlapParams::default()),
            0.0
        );
        assert_eq!(
            overlap_ratio(
                &reference,
                &PointCloud::default(),
                &far,
                &OverlapParams::default()
            ),
            0.0
        );
    }
}
