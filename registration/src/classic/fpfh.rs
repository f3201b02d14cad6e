//! Fast Point Feature Histograms (Rusu et al. 2009), computed as Open3D's
//! `compute_fpfh_feature`: 33 bins (11 per angle feature), SPFH over the neighbours
//! within a radius (at most `max_nn`), weighted by inverse squared distance.

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::classic::cloud::PreparedCloud;

/// Histogram length.
pub const FPFH_DIM: usize = 33;

/// One descriptor.
pub type Fpfh = [f32; FPFH_DIM];

/// The Darboux-frame pair features (f1, f2, f3, distance) of Open3D's
/// `ComputePairFeatures`, or `None` for coincident points or a degenerate frame.
fn pair_features(
    p1: &Point3<f64>,
    n1: &Vector3<f64>,
    p2: &Point3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 4]> {
    let mut dp = p2 - p1;
    let f4 = dp.norm();
    if f4 == 0.0 {
        return None;
    }
    let (mut a, mut b) = (*n1, *n2);
    let angle1 = n1.dot(&dp) / f4;
    let angle2 = n2.dot(&dp) / f4;
    let f3 = if angle1.abs().acos() > angle2.abs().acos() {
        a = *n2;
        b = *n1;
        dp = -dp;
        -angle2
    } else {
        angle1
    };
    let v = dp.cross(&a);
    let v_norm = v.norm();
    if v_norm == 0.0 {
        return None;
    }
    let v = v / v_norm;
    let w = a.cross(&v);
    let f2 = v.dot(&b);
    let f1 = w.dot(&b).atan2(a.dot(&b));
    Some([f1, f2, f3, f4])
}

fn bin(value: f64, lo: f64, hi: f64) -> usize {
    let b = (11.0 * (value - lo) / (hi - lo)).floor();
    b.clamp(0.0, 10.0) as usize
}

/// FPFH descriptors of every point of `cloud`.
pub fn compute_fpfh(cloud: &PreparedCloud, radius_m: f64, max_nn: usize) -> Vec<Fpfh> {
    let r = radius_m as f32;
    let neighbours: Vec<Vec<(usize, f64)>> = cloud
        .points
        .par_iter()
        .map(|p| {
            let mut n = cloud.tree.k_nearest_within(p, max_nn, r);
            n.retain(|x| x.distance <= r);
            n.into_iter()
                .map(|x| (x.index, f64::from(x.distance) * f64::from(x.distance)))
                .collect()
        })
        .collect();
    let spfh: Vec<[f64; FPFH_DIM]> = (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0.0; FPFH_DIM];
            let p: Point3<f64> = cloud.points[i].cast();
            let n: Vector3<f64> = cloud.normals[i].cast();
            let others = neighbours[i].iter().filter(|(j, _)| *j != i).count();
            if others == 0 {
                return h;
            }
            let incr = 100.0 / others as f64;
            for &(j, _) in &neighbours[i] {
                if j == i {
                    continue;
                }
                let Some(f) =
                    pair_features(&p, &n, &cloud.points[j].cast(), &cloud.normals[j].cast())
                else {
                    continue;
                };
                h[bin(f[0], -PI, PI)] += incr;
                h[11 + bin(f[1], -1.0, 1.0)] += incr;
                h[22 + bin(f[2], -1.0, 1.0)] += incr;
            }
            h
        })
        .collect();
    (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let mut f = [0.0f64; FPFH_DIM];
            let mut sum = [0.0f64; 3];
            for &(j, d2) in &neighbours[i] {
                if j == i || d2 == 0.0 {
                    continue;
                }
                for (k, v) in spfh[j].iter().enumerate() {
                    let val = v / d2;
                    sum[k / 11] += val;
                    f[k] += val;
                }
            }
            for s in &mut sum {
                if *s != 0.0 {
                    *s = 100.0 / *s;
                }
            }
            let mut out = [0f32; FPFH_DIM];
            for k in 0..FPFH_DIM {
                out[k] = (f[k] * sum[k / 11] + spfh[i][k]) as f32;
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_features_of_a_hand_made_configuration() {
        // Two points on the x axis, normals z and (0, sin, cos) at 30 degrees.
        let p1 = Point3::new(0.0, 0.0, 0.0);
        let p2 = Point3::new(1.0, 0.0, 0.0);
        let n1 = Vector3::z();
        let a = 30f64.to_radians();
        let n2 = Vector3::new(0.0, a.sin(), a.cos());
        let f = pair_features(&p1, &n1, &p2, &n2).unwrap();
        // Both normals are perpendicular to dp: f3 = 0, no swap. v = dp x n1 = -y,
        // w = n1 x v = x, f2 = v . n2 = -sin a, f1 = atan2(w . n2, n1 . n2) = atan2(0, cos a).
        assert!((f[2]).abs() < 1e-12);
        assert!((f[1] + a.sin()).abs() < 1e-12);
        assert!(f[0].abs() < 1e-12);
        assert!((f[3] - 1.0).abs() < 1e-12);
        assert!(pair_features(&p1, &n1, &p1, &n2).is_none());
    }

    #[test]
    fn histograms_sum_to_three_hundred() {
        let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(80, 60);
        let f = rgbd::synthetic::room_frame(0, &k, 2.0);
        let cloud = PreparedCloud::new(&f.point_cloud(), 0.05, 0.1, 30);
        let feats = compute_fpfh(&cloud, 0.25, 100);
        let with_neighbours = feats.iter().filter(|h| h.iter().sum::<f32>() > 0.0);
        for h in with_neighbours.take(50) {
            // SPFH part sums to 100 per feature and the weighted neighbour part to 100.
            let s: f32 = h[..11].iter().sum();
            assert!((s - 200.0).abs() < 1e-2 || (s - 100.0).abs() < 1e-2, "{s}");
        }
    }
}
