//! UR&R's Chamfer distance between the registered joint clouds (METHOD-SOURCES.md §2).
//!
//! With `P0` the source's dense 128x128 cloud (view 0, zero-depth pixels kept at the
//! origin) and `P1` the reference's, the predicted joint cloud is
//! `[P0, src_from_ref_est · P1]` and the ground-truth one `[P0, src_from_ref_gt · P1]`
//! (both 2 x 16384 points). The distance is pytorch3d's default `chamfer_distance`:
//! squared nearest-neighbour distances, the mean per cloud, the two directions summed,
//! then x1000. The unit is therefore 1e-3 m², although papers label it "mm".
//!
//! [`chamfer_urr`] computes that definition directly. [`ChamferPair`] computes the same
//! value for many estimates of one pair, faster, from three exact observations:
//! - `P0` is in both joint clouds, so its points contribute zero in both directions;
//! - the ground-truth cloud does not depend on the estimate, so its index and the
//!   distances from `src_from_ref_gt · P1` to `P0` are computed once per pair;
//! - a reference pixel's predicted and ground-truth positions are in opposite clouds, so
//!   the distance between them bounds both its searches, with the distance to `P0`
//!   (known) bounding the second too.
//!
//! Dense clouds of depth images are searched by tiles of their images
//! ([`super::tiles`]); other clouds by k-d trees.

use nalgebra::Point3;
use rayon::prelude::*;
use rgbd::Pose;
use rgbd::geometry::knn::NearestNeighbors;

use super::pixel_probe::PixelProbe;
use super::tiles::{TiledCloud, Tiling};

/// The Chamfer distance of UR&R for one pair, straight from the definition (see the
/// module doc). [`ChamferPair`] gives the same value when a pair has several estimates.
pub fn chamfer_urr(
    src_dense: &[Point3<f32>],
    ref_dense: &[Point3<f32>],
    est_ref_from_src: &Pose,
    gt_ref_from_src: &Pose,
) -> f64 {
    let joint = |ref_from_src: &Pose| -> Vec<Point3<f32>> {
        src_dense
            .iter()
            .copied()
            .chain(moved(ref_dense, &ref_from_src.inverse()))
            .collect()
    };
    let pred = joint(est_ref_from_src);
    let gt = joint(gt_ref_from_src);
    1000.0 * (mean_squared_nn(&pred, &gt) + mean_squared_nn(&gt, &pred))
}

/// Mean over `queries` of the squared distance to the nearest point of `targets`.
pub fn mean_squared_nn(queries: &[Point3<f32>], targets: &[Point3<f32>]) -> f64 {
    if queries.is_empty() {
        return 0.0;
    }
    // Zero-depth pixels repeat the same point thousands of times; the distances do not
    // depend on duplicates in the searched set, so index each position once.
    let tree = NearestNeighbors::new(&unique_points(targets).0);
    let squared: Vec<f64> = queries
        .par_iter()
        .map(|q| tree.nearest_squared(q))
        .collect();
    squared.iter().sum::<f64>() / queries.len() as f64
}

/// The ground-truth side of one pair's Chamfer distance, built once and shared by every
/// estimate of the pair (see the module doc).
pub struct ChamferPair {
    /// The reference's distinct dense points (its camera frame) and how many pixels each
    /// stands for.
    ref_points: Vec<Point3<f32>>,
    ref_counts: Vec<u32>,
    /// Points in one joint cloud: `|P0| + |P1|`.
    joint_len: usize,
    /// `src_from_ref_gt · P1` (distinct points, in `ref_points` order).
    gt_ref_points: Vec<Point3<f32>>,
    /// Their squared distances to `P0`.
    gt_ref_to_src_m2: Vec<f64>,
    /// With the clouds' images: searches by tiles of them.
    tiles: Option<Tiles>,
    /// Otherwise: `P0`'s distinct points and `gt_ref_points`, indexed.
    trees: Option<(NearestNeighbors, NearestNeighbors)>,
}

/// The two dense clouds cut into tiles of their images, for searches that need no k-d
/// tree (see [`super::tiles`]).
struct Tiles {
    /// The reference's distinct points by tiles of its image: the tiles of the moved
    /// reference clouds, and the batches of every search.
    reference: Tiling,
    /// The ground-truth joint cloud: `P0`'s distinct points and `gt_ref_points`.
    gt_joint: TiledCloud,
    /// Bounds from the points at a query's pixel, of `P0` (in `src_points` order) and
    /// of `P1` (in `ref_points` order).
    src_probe: PixelProbe,
    src_points: Vec<Point3<f32>>,
    ref_probe: PixelProbe,
    src_from_ref_gt: Pose,
}

impl ChamferPair {
    /// Indexes the pair's dense clouds under its ground truth.
    pub fn new(
        src_dense: &[Point3<f32>],
        ref_dense: &[Point3<f32>],
        gt_ref_from_src: &Pose,
    ) -> Self {
        ChamferPair::build(src_dense, ref_dense, None, gt_ref_from_src)
    }

    /// As [`Self::new`] for dense clouds of depth images with intrinsics `src_k` and
    /// `ref_k` (row-major, as `backproject_dense` leaves them): most searches then go
    /// through the images instead of the k-d trees, with the same results. Clouds whose
    /// sizes do not match their intrinsics fall back to [`Self::new`]'s searches.
    pub fn with_images(
        src_dense: &[Point3<f32>],
        ref_dense: &[Point3<f32>],
        src_k: &rgbd::Intrinsics,
        ref_k: &rgbd::Intrinsics,
        gt_ref_from_src: &Pose,
    ) -> Self {
        ChamferPair::build(src_dense, ref_dense, Some((src_k, ref_k)), gt_ref_from_src)
    }

    fn build(
        src_dense: &[Point3<f32>],
        ref_dense: &[Point3<f32>],
        images: Option<(&rgbd::Intrinsics, &rgbd::Intrinsics)>,
        gt_ref_from_src: &Pose,
    ) -> Self {
        let (ref_points, ref_counts, ref_unique_of) = unique_points(ref_dense);
        let (src_points, _, src_unique_of) = unique_points(src_dense);
        let gt_ref_points = moved(&ref_points, &gt_ref_from_src.inverse()).collect::<Vec<_>>();
        let tilings = images.and_then(|(src_k, ref_k)| {
            let tiling = |dense: &[Point3<f32>], k: &rgbd::Intrinsics, len, unique_of: &[u32]| {
                let (w, h) = (k.width as usize, k.height as usize);
                (dense.len() == w * h && !dense.is_empty())
                    .then(|| Tiling::of_image(w, h, len, |i| unique_of[i], |i| dense[i].z > 0.0))
            };
            Some((
                tiling(src_dense, src_k, src_points.len(), &src_unique_of)?,
                tiling(ref_dense, ref_k, ref_points.len(), &ref_unique_of)?,
            ))
        });
        let (gt_ref_to_src_m2, tiles, trees) = match tilings {
            Some((src, reference)) => {
                let (src_k, ref_k) = images.expect("tilings come from images");
                let src_probe =
                    PixelProbe::new(src_k, |i| src_unique_of[i], |i| src_dense[i].z > 0.0);
                let ref_probe =
                    PixelProbe::new(ref_k, |i| ref_unique_of[i], |i| ref_dense[i].z > 0.0);
                let src_cloud = TiledCloud::new(&[(&src_points, &src)]);
                let (near, settled): (Vec<f64>, Vec<bool>) = gt_ref_points
                    .par_iter()
                    .map(|q| {
                        let spot = src_probe.locate(&q.cast());
                        let d =
                            src_probe.bound_squared(spot.as_ref(), q, &src_points, f64::INFINITY);
                        (d, src_probe.covers(spot.as_ref(), d))
                    })
                    .unzip();
                let to_src =
                    src_cloud.nearest_squared_below(&gt_ref_points, &reference, &near, &settled);
                let gt_joint =
                    TiledCloud::new(&[(&src_points, &src), (&gt_ref_points, &reference)]);
                let tiles = Tiles {
                    reference,
                    gt_joint,
                    src_probe,
                    src_points,
                    ref_probe,
                    src_from_ref_gt: gt_ref_from_src.inverse(),
                };
                (to_src, Some(tiles), None)
            }
            None => {
                let src_tree = NearestNeighbors::new(&src_points);
                let to_src = gt_ref_points
                    .par_iter()
                    .map(|q| src_tree.nearest_squared(q))
                    .collect();
                let gt_ref_tree = NearestNeighbors::new(&gt_ref_points);
                (to_src, None, Some((src_tree, gt_ref_tree)))
            }
        };
        ChamferPair {
            ref_points,
            ref_counts,
            joint_len: src_dense.len() + ref_dense.len(),
            gt_ref_points,
            gt_ref_to_src_m2,
            tiles,
            trees,
        }
    }

    /// The Chamfer distance of `est_ref_from_src`; equal to [`chamfer_urr`] up to the
    /// order of summation.
    pub fn distance(&self, est_ref_from_src: &Pose) -> f64 {
        if self.joint_len == 0 {
            return 0.0;
        }
        let pred_ref: Vec<Point3<f32>> =
            moved(&self.ref_points, &est_ref_from_src.inverse()).collect();
        // Each reference pixel's own move between the two clouds bounds its searches.
        let moved_m2: Vec<f64> = pred_ref
            .par_iter()
            .zip(&self.gt_ref_points)
            .map(|(p, q)| (p.cast::<f64>() - q.cast::<f64>()).norm_squared())
            .collect();
        // Ground truth -> predicted: the distance to P0 is known; the search among the
        // moved reference points only has to beat it.
        let known: Vec<f64> = self
            .gt_ref_to_src_m2
            .iter()
            .zip(&moved_m2)
            .map(|(&to_src, &m)| to_src.min(m))
            .collect();
        // Predicted -> ground truth: P0's points are at zero; the moved reference
        // points search the ground-truth joint cloud.
        let (pred_to_gt, gt_to_pred) = match (&self.tiles, &self.trees) {
            (Some(tiles), _) => {
                // Bounds from the points at each query's pixels, settled where they
                // cover every nearer point: a predicted point's pixels in P0 and in
                // the ground-truth reference cloud, a ground-truth point's in the
                // predicted one. The tiles search the rest.
                let ref_gt_from_src = tiles.src_from_ref_gt.inverse();
                let ref_est_from_src = *est_ref_from_src;
                let (near_gt, settled_gt): (Vec<f64>, Vec<bool>) = pred_ref
                    .par_iter()
                    .zip(&moved_m2)
                    .map(|(p, &m)| {
                        if m == 0.0 {
                            return (0.0, true);
                        }
                        let in_src = tiles.src_probe.locate(&p.cast());
                        let in_ref = tiles
                            .ref_probe
                            .locate(&ref_gt_from_src.transform_point(&p.cast()));
                        let (in_src, in_ref) = (in_src.as_ref(), in_ref.as_ref());
                        let d = tiles
                            .src_probe
                            .bound_squared(in_src, p, &tiles.src_points, m);
                        let d = tiles
                            .ref_probe
                            .bound_squared(in_ref, p, &self.gt_ref_points, d);
                        let settled =
                            tiles.src_probe.covers(in_src, d) && tiles.ref_probe.covers(in_ref, d);
                        (d, settled)
                    })
                    .unzip();
                let (near_pred, settled_pred): (Vec<f64>, Vec<bool>) = self
                    .gt_ref_points
                    .par_iter()
                    .zip(&known)
                    .map(|(q, &known)| {
                        if known == 0.0 {
                            return (0.0, true);
                        }
                        let in_ref = tiles
                            .ref_probe
                            .locate(&ref_est_from_src.transform_point(&q.cast()));
                        let d = tiles
                            .ref_probe
                            .bound_squared(in_ref.as_ref(), q, &pred_ref, known);
                        (d, tiles.ref_probe.covers(in_ref.as_ref(), d))
                    })
                    .unzip();
                let pred_to_gt = tiles.gt_joint.nearest_squared_below(
                    &pred_ref,
                    &tiles.reference,
                    &near_gt,
                    &settled_gt,
                );
                let gt_to_pred = if settled_pred.iter().all(|&s| s) {
                    near_pred
                } else {
                    TiledCloud::new(&[(&pred_ref, &tiles.reference)]).nearest_squared_below(
                        &self.gt_ref_points,
                        &tiles.reference,
                        &near_pred,
                        &settled_pred,
                    )
                };
                (pred_to_gt, gt_to_pred)
            }
            (None, Some((src_tree, gt_ref_tree))) => {
                let pred_tree = NearestNeighbors::new(&pred_ref);
                (
                    pred_ref
                        .par_iter()
                        .zip(&moved_m2)
                        .map(|(p, &bound)| {
                            let to_ref = gt_ref_tree.nearest_squared_below(p, bound);
                            src_tree.nearest_squared_below(p, to_ref)
                        })
                        .collect::<Vec<_>>(),
                    self.gt_ref_points
                        .par_iter()
                        .zip(&known)
                        .map(|(q, &bound)| pred_tree.nearest_squared_below(q, bound))
                        .collect(),
                )
            }
            (None, None) => unreachable!("a pair has its tiles or its trees"),
        };
        let weighted = |d: &[f64]| -> f64 {
            d.iter()
                .zip(&self.ref_counts)
                .map(|(d, &c)| d * f64::from(c))
                .sum()
        };
        1000.0 * (weighted(&pred_to_gt) + weighted(&gt_to_pred)) / self.joint_len as f64
    }
}

fn moved<'a>(
    points: &'a [Point3<f32>],
    a_from_b: &'a Pose,
) -> impl Iterator<Item = Point3<f32>> + 'a {
    points.iter().map(|p| a_from_b.transform_point_f32(p))
}

/// The distinct points in order of first occurrence (image order for a dense cloud, so
/// neighbours in the list are mostly neighbours in space), and how many times each
/// occurs, and the index among them of each input point.
fn unique_points(points: &[Point3<f32>]) -> (Vec<Point3<f32>>, Vec<u32>, Vec<u32>) {
    let mut index: rustc_hash::FxHashMap<[u32; 3], u32> = Default::default();
    let mut unique: Vec<Point3<f32>> = Vec::with_capacity(points.len());
    let mut counts: Vec<u32> = Vec::with_capacity(points.len());
    let mut unique_of: Vec<u32> = Vec::with_capacity(points.len());
    for p in points {
        // By bit pattern: exact duplicates only (a 0.0 and a -0.0 stay two entries,
        // which changes no distance).
        let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
        let j = *index.entry(key).or_insert_with(|| {
            unique.push(*p);
            counts.push(0);
            (unique.len() - 1) as u32
        });
        counts[j as usize] += 1;
        unique_of.push(j);
    }
    (unique, counts, unique_of)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn zero_for_the_true_pose_and_hand_computed_for_a_shift() {
        let src = vec![Point3::new(0.0, 0.0, 1.0), Point3::origin()];
        let reference = vec![Point3::new(1.0, 0.0, 1.0), Point3::new(0.0, 5.0, 1.0)];
        let gt = Pose::from_parts(UnitQuaternion::identity(), Vector3::new(0.5, 0.0, 0.0));
        assert_eq!(chamfer_urr(&src, &reference, &gt, &gt), 0.0);
        // Estimate off by 0.1 m in x: src_from_ref moves reference points by -0.4
        // instead of -0.5. Predicted joint: (0,0,1), (0,0,0), (0.6,0,1), (-0.4,5,1);
        // GT joint: (0,0,1), (0,0,0), (0.5,0,1), (-0.5,5,1).
        // pred -> gt squared NN: 0, 0, 0.01, 0.01 -> mean 0.005; gt -> pred the same.
        let est = Pose::from_parts(UnitQuaternion::identity(), Vector3::new(0.4, 0.0, 0.0));
        let c = chamfer_urr(&src, &reference, &est, &gt);
        assert!((c - 1000.0 * (0.005 + 0.005)).abs() < 1e-4, "{c}");
        let pair = ChamferPair::new(&src, &reference, &gt);
        assert_eq!(pair.distance(&gt), 0.0);
        assert!((pair.distance(&est) - c).abs() < 1e-9);
    }

    /// The definition by brute force: every query against every target point.
    fn brute_force(src: &[Point3<f32>], reference: &[Point3<f32>], est: &Pose, gt: &Pose) -> f64 {
        let joint = |t: &Pose| -> Vec<Point3<f64>> {
            src.iter()
                .copied()
                .chain(moved(reference, &t.inverse()))
                .map(|p| p.cast())
                .collect()
        };
        let (pred, truth) = (joint(est), joint(gt));
        let one_way = |a: &[Point3<f64>], b: &[Point3<f64>]| {
            a.iter()
                .map(|p| {
                    b.iter()
                        .map(|q| (p - q).norm_squared())
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / a.len() as f64
        };
        1000.0 * (one_way(&pred, &truth) + one_way(&truth, &pred))
    }

    #[test]
    fn shared_pair_matches_the_definition_and_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        // Dense-like clouds: a bumpy surface with a run of zero-depth pixels at the
        // origin, as backproject_dense leaves them.
        let mut cloud = |n: usize| -> Vec<Point3<f32>> {
            (0..n)
                .map(|i| {
                    if i % 7 == 0 {
                        Point3::origin()
                    } else {
                        let (x, y): (f32, f32) =
                            (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                        Point3::new(x, y, 2.0 + 0.1 * (3.0 * x).sin() * y)
                    }
                })
                .collect()
        };
        let (src, reference) = (cloud(600), cloud(600));
        let gt = Pose::from_parts(
            UnitQuaternion::from_euler_angles(0.1, -0.05, 0.2),
            Vector3::new(0.3, -0.1, 0.05),
        );
        let pair = ChamferPair::new(&src, &reference, &gt);
        for (k, est) in [
            gt,
            Pose::identity(),
            Pose::from_parts(
                UnitQuaternion::from_euler_angles(0.0, 0.01, 0.0),
                Vector3::zeros(),
            ) * gt,
            Pose::from_parts(
                UnitQuaternion::from_euler_angles(1.0, 0.5, -2.0),
                Vector3::new(2.0, 0.0, -1.0),
            ),
        ]
        .iter()
        .enumerate()
        {
            let reference_value = brute_force(&src, &reference, est, &gt);
            let direct = chamfer_urr(&src, &reference, est, &gt);
            let shared = pair.distance(est);
            let tol = 1e-9 * reference_value.max(1.0);
            assert!(
                (direct - reference_value).abs() <= tol,
                "{k}: {direct} vs {reference_value}"
            );
            assert!(
                (shared - reference_value).abs() <= tol,
                "{k}: {shared} vs {reference_value}"
            );
            if k > 0 {
                assert!(
                    reference_value > 1e-3,
                    "{k}: the estimate must move the cloud"
                );
            }
        }
    }

    #[test]
    fn searches_through_the_images_give_the_definitions_values() {
        use rgbd::geometry::backproject::backproject_dense;
        let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(40, 30);
        let (a, b) = (
            rgbd::synthetic::room_frame(0, &k, 2.0),
            rgbd::synthetic::room_frame(6, &k, 2.0),
        );
        let mut a_depth = a.depth.clone();
        // Holes, so that zero-depth pixels are in the clouds.
        for i in (0..a_depth.data.len()).step_by(13) {
            a_depth.data[i] = 0.0;
        }
        let (src, reference) = (
            backproject_dense(&b.depth, &k),
            backproject_dense(&a_depth, &k),
        );
        let gt =
            rgbd::pair::relative_pose(&a.world_from_camera.unwrap(), &b.world_from_camera.unwrap());
        let pair = ChamferPair::with_images(&src, &reference, &k, &k, &gt);
        assert!(pair.tiles.is_some());
        let perturbed = |deg: f64, m: f64| {
            Pose::from_parts(
                UnitQuaternion::from_euler_angles(deg.to_radians(), -0.5 * deg.to_radians(), 0.0),
                Vector3::new(m, -0.5 * m, 0.7 * m),
            ) * gt
        };
        for est in [
            gt,
            perturbed(0.3, 0.005),
            perturbed(2.0, 0.05),
            perturbed(10.0, 0.3),
            Pose::identity(),
        ] {
            let definition = chamfer_urr(&src, &reference, &est, &gt);
            let through_images = pair.distance(&est);
            assert!(
                (through_images - definition).abs() <= 1e-9 * definition.max(1.0),
                "{through_images} vs {definition}"
            );
        }
        // A cloud that is not its image's size is searched by trees, with the same value.
        let cropped = ChamferPair::with_images(&src[1..], &reference, &k, &k, &gt);
        assert!(cropped.tiles.is_none());
    }

    #[test]
    fn duplicates_do_not_change_the_distance() {
        let a = vec![Point3::origin(); 100];
        let b: Vec<_> = (0..10).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        let mut b_dup = b.clone();
        b_dup.extend(vec![Point3::new(3.0, 0.0, 0.0); 500]);
        assert_eq!(mean_squared_nn(&a, &b), mean_squared_nn(&a, &b_dup));
        assert!(
            (mean_squared_nn(&b, &a) - (0..10).map(|i| (i * i) as f64).sum::<f64>() / 10.0).abs()
                < 1e-9
        );
    }
}
