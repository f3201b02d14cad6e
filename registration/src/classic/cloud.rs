//! Point clouds prepared for classic registration: voxel-down-sampled, with normals
//! and a k-d tree.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use rgbd::geometry::knn::NearestNeighbors;
use rgbd::geometry::voxel::voxel_downsample;
use rgbd::{PointCloud, Pose};

/// A down-sampled cloud with unit normals (oriented towards the camera at the origin)
/// and its k-d tree.
pub struct PreparedCloud {
    /// Voxel centroids, camera frame.
    pub points: Vec<Point3<f32>>,
    /// Unit normals, one per point.
    pub normals: Vec<Vector3<f32>>,
    /// Nearest-neighbour index over `points`.
    pub tree: NearestNeighbors,
}

impl PreparedCloud {
    /// Down-samples `cloud` at `voxel_m` and estimates normals from the neighbours
    /// within `normal_radius_m` (at most `max_nn`, by PCA), as Open3D's
    /// `estimate_normals(KDTreeSearchParamHybrid)`.
    pub fn new(cloud: &PointCloud, voxel_m: f64, normal_radius_m: f64, max_nn: usize) -> Self {
        let points = voxel_downsample(cloud, voxel_m).positions;
        let tree = NearestNeighbors::new(&points);
        let normals = estimate_normals(&points, &tree, normal_radius_m as f32, max_nn);
        PreparedCloud {
            points,
            normals,
            tree,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// PCA normals: the eigenvector of the smallest eigenvalue of the neighbours'
/// covariance, flipped to face the origin (the camera). Points with fewer than 3
/// neighbours get the direction towards the camera.
pub fn estimate_normals(
    points: &[Point3<f32>],
    tree: &NearestNeighbors,
    radius_m: f32,
    max_nn: usize,
) -> Vec<Vector3<f32>> {
    points
        .par_iter()
        .map(|p| {
            let towards_camera = (-p.coords).try_normalize(1e-9).unwrap_or(Vector3::z());
            let mut nbrs = tree.k_nearest_within(p, max_nn, radius_m);
            nbrs.retain(|n| n.distance <= radius_m);
            if nbrs.len() < 3 {
                return towards_camera;
            }
            let mean = nbrs.iter().fold(Vector3::<f64>::zeros(), |a, n| {
                a + points[n.index].coords.cast()
            }) / nbrs.len() as f64;
            let cov = nbrs.iter().fold(Matrix3::<f64>::zeros(), |a, n| {
                let d = points[n.index].coords.cast::<f64>() - mean;
                a + d * d.transpose()
            });
            let eig = SymmetricEigen::new(cov);
            let (k, _) = eig
                .eigenvalues
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .expect("three eigenvalues");
            let mut n: Vector3<f32> = eig.eigenvectors.column(k).into_owned().cast();
            if n.dot(&towards_camera) < 0.0 {
                n = -n;
            }
            n
        })
        .collect()
}

/// Fitness and RMSE of `ref_from_src` (Open3D's `EvaluateRegistration`): the fraction
/// of source points with a reference point within `max_distance_m`, and their RMS
/// distance.
pub fn evaluate(
    src: &PreparedCloud,
    reference: &PreparedCloud,
    ref_from_src: &Pose,
    max_distance_m: f64,
) -> (f64, f64) {
    let max = max_distance_m as f32;
    let (mut n, mut sq) = (0usize, 0.0f64);
    for p in &src.points {
        if let Some(nn) = reference.tree.nearest(&ref_from_src.transform_point_f32(p))
            && nn.distance <= max
        {
            n += 1;
            sq += f64::from(nn.distance).powi(2);
        }
    }
    let fitness = n as f64 / src.len().max(1) as f64;
    let rmse = if n == 0 { 0.0 } else { (sq / n as f64).sqrt() };
    (fitness, rmse)
}
