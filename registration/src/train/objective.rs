//! The warm-up objective in the graph (METHOD.md §5-6): circle loss over sampled
//! ground-truth correspondences plus the correspondence loss of the model's own matches
//! under the ground-truth pose.
//!
//! Both losses are evaluated on the host by the reference implementations of
//! [`crate::losses`] (exact published forms, analytic gradients); the graph carries
//! their first-order surrogates `sum(dL/dd ⊙ d)` over the in-graph feature distances
//! `d = sqrt(2 - 2 f·g)` (circle) and `sum(dL/dw ⊙ w)` over the in-graph match weights
//! `w = 1 - ||f - g|| / 2` (correspondence), so the gradient reaching the model is the
//! exact gradient of the published loss, and the reported values are the published
//! values.
//!
//! Targets per pair: source pixels with depth, moved by `gt_ref_from_src`, whose
//! nearest reference pixel point lies within `tau` are the ground-truth
//! correspondences; up to `circle_points` of them (seeded) form the circle loss's
//! square distance matrices. The correspondence loss matches a seeded subset of
//! `match_points` valid pixels per view (mutual top-k, k = 256 per side, distance
//! weights) and weighs their ground-truth residuals.

use field::tensor::{from_host, indices, sum_dim, to_host};
use nalgebra::Point3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rgbd::Pose;
use rgbd::geometry::knn::NearestNeighbors;
use tch::{Kind, Tensor};

use crate::losses::{CircleConfig, Matrix, circle_loss, correspondence_loss};
use crate::matching::{Descriptors, MatchConfig, Weighting, mutual_top_k};
use crate::model::input::ModelInput;

/// Objective settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveConfig {
    /// Circle-loss radii, margins and scale.
    pub circle: CircleConfig,
    /// Ground-truth correspondence threshold `tau`, metres.
    pub tau_m: f64,
    /// Correspondences sampled per pair for the circle loss (256).
    pub circle_points: usize,
    /// Weight of the circle loss.
    pub circle_weight: f64,
    /// Weight of the correspondence loss.
    pub corr_weight: f64,
    /// Valid pixels per view matched for the correspondence loss.
    pub match_points: usize,
    /// Matches kept per direction (256).
    pub top_k: usize,
}

impl Default for ObjectiveConfig {
    fn default() -> Self {
        let circle = CircleConfig::default();
        ObjectiveConfig {
            circle,
            tau_m: circle.r_pos_m,
            circle_points: 256,
            circle_weight: 1.0,
            corr_weight: 1.0,
            match_points: 2048,
            top_k: 256,
        }
    }
}

/// The host-side targets of one pair (views are indices into the batch).
#[derive(Clone, Debug)]
pub struct PairTargets {
    src_view: usize,
    ref_view: usize,
    /// Circle rows and columns: pixel indices of the sampled correspondences.
    circle_src: Vec<usize>,
    circle_ref: Vec<usize>,
    /// Their coordinate distances (rows: moved source points, columns: reference).
    d_xyz: Matrix,
    /// Pixel pools for matching.
    match_src: Vec<usize>,
    match_ref: Vec<usize>,
    src_points: Vec<Point3<f32>>,
    ref_points: Vec<Point3<f32>>,
    gt: Pose,
}

impl PairTargets {
    /// Targets of the pair (`src_view`, `ref_view`) of `input` under `gt_ref_from_src`.
    pub fn new(
        input: &ModelInput,
        src_view: usize,
        ref_view: usize,
        gt_ref_from_src: &Pose,
        config: &ObjectiveConfig,
        seed: u64,
    ) -> PairTargets {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let level = &input.pixels[0];
        let n = level.side * level.side;
        let view = |v: usize| -> (Vec<Point3<f32>>, Vec<usize>) {
            let pts = level.points[v * n..(v + 1) * n].to_vec();
            let valid = (0..n).filter(|&i| level.valid[v * n + i]).collect();
            (pts, valid)
        };
        let (src_points, src_valid) = view(src_view);
        let (ref_points, ref_valid) = view(ref_view);
        let ref_valid_points: Vec<Point3<f32>> = ref_valid.iter().map(|&i| ref_points[i]).collect();
        let tree = NearestNeighbors::new(&ref_valid_points);
        let moved = |i: usize| gt_ref_from_src.transform_point_f32(&src_points[i]);
        let mut corr: Vec<(usize, usize)> = src_valid
            .iter()
            .filter_map(|&i| {
                tree.nearest(&moved(i))
                    .filter(|nb| f64::from(nb.distance) < config.tau_m)
                    .map(|nb| (i, ref_valid[nb.index]))
            })
            .collect();
        corr.shuffle(&mut rng);
        corr.truncate(config.circle_points);
        let circle_src: Vec<usize> = corr.iter().map(|c| c.0).collect();
        let circle_ref: Vec<usize> = corr.iter().map(|c| c.1).collect();
        let d_xyz = Matrix::from_fn(corr.len(), corr.len(), |a, b| {
            f64::from((moved(circle_src[a]) - ref_points[circle_ref[b]]).norm())
        });
        let mut pool = |valid: &[usize]| -> Vec<usize> {
            let mut v = valid.to_vec();
            if v.len() > config.match_points {
                // Partial Fisher-Yates: the first `match_points` entries.
                for i in 0..config.match_points {
                    let j = rng.random_range(i..v.len());
                    v.swap(i, j);
                }
                v.truncate(config.match_points);
                v.sort_unstable();
            }
            v
        };
        let match_src = pool(&src_valid);
        let match_ref = pool(&ref_valid);
        PairTargets {
            src_view,
            ref_view,
            circle_src,
            circle_ref,
            d_xyz,
            match_src,
            match_ref,
            src_points,
            ref_points,
            gt: *gt_ref_from_src,
        }
    }

    /// Number of sampled ground-truth correspondences.
    pub fn correspondences(&self) -> usize {
        self.circle_src.len()
    }
}

/// Loss values (the published losses, averaged over the pairs that define them).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LossValues {
    /// Weighted total.
    pub total: f64,
    /// Circle loss.
    pub circle: f64,
    /// Correspondence loss (metres).
    pub corr: f64,
}

fn rows(features: &Tensor, index: Vec<i64>) -> Tensor {
    features.index_select(0, &indices(&index, features.device()))
}

/// The objective over `targets` for descriptors `[views * side², dim]`: the surrogate
/// whose gradient is the gradient of the weighted total, and the loss values.
pub fn objective(
    features: &Tensor,
    side: usize,
    targets: &[PairTargets],
    config: &ObjectiveConfig,
) -> (Tensor, LossValues) {
    let device = features.device();
    let (_, dim) = features.size2().expect("descriptor rows");
    let dim = dim as usize;
    let n = side * side;
    let host = to_host(features);
    let mut terms: Vec<Tensor> = Vec::new();
    let (mut circle_sum, mut circle_n, mut corr_sum, mut corr_n) = (0.0, 0usize, 0.0, 0usize);
    let pairs = targets.len().max(1) as f64;
    for t in targets {
        let (so, ro) = (t.src_view * n, t.ref_view * n);
        if let Some((loss, term)) = circle_term(features, t, (so, ro), config, pairs) {
            circle_sum += loss;
            circle_n += 1;
            terms.push(term);
        }
        if let Some((loss, term)) = corr_term(features, (&host, dim), t, (so, ro), config, pairs) {
            corr_sum += loss;
            corr_n += 1;
            terms.push(term);
        }
    }
    let surrogate = if terms.is_empty() {
        Tensor::zeros([], (Kind::Float, device))
    } else {
        Tensor::stack(&terms, 0).sum(Kind::Float)
    };
    let circle = if circle_n > 0 {
        circle_sum / circle_n as f64
    } else {
        0.0
    };
    let corr = if corr_n > 0 {
        corr_sum / corr_n as f64
    } else {
        0.0
    };
    let values = LossValues {
        total: config.circle_weight * circle + config.corr_weight * corr,
        circle,
        corr,
    };
    (surrogate, values)
}

/// The circle loss of pair `t` (views at rows `so`, `ro` of `features`) and its
/// surrogate term, whose gradient is the loss's, weighted for the mean over `pairs`.
fn circle_term(
    features: &Tensor,
    t: &PairTargets,
    (so, ro): (usize, usize),
    config: &ObjectiveConfig,
    pairs: f64,
) -> Option<(f64, Tensor)> {
    let device = features.device();
    let m = t.circle_src.len();
    if m == 0 || config.circle_weight == 0.0 {
        return None;
    }
    let fs = rows(
        features,
        t.circle_src.iter().map(|&i| (so + i) as i64).collect(),
    );
    let fr = rows(
        features,
        t.circle_ref.iter().map(|&i| (ro + i) as i64).collect(),
    );
    let d = feature_distance(&fs.matmul(&fr.tr()));
    let d_host = to_host(&d);
    let d_feat = Matrix {
        rows: m,
        cols: m,
        data: d_host.iter().map(|&v| f64::from(v)).collect(),
    };
    let (loss, grad) = circle_loss(&t.d_xyz, &d_feat, &config.circle)?;
    let g: Vec<f32> = grad
        .data
        .iter()
        .map(|&v| (v * config.circle_weight / pairs) as f32)
        .collect();
    let g = from_host(&g, &[m, m], device);
    Some((loss, (d * g).sum(Kind::Float)))
}

/// The correspondence loss of the model's matches of pair `t` under its ground truth
/// (matched on the host copy `host` of the `dim`-wide features) and its surrogate
/// term, weighted for the mean over `pairs`.
fn corr_term(
    features: &Tensor,
    (host, dim): (&[f32], usize),
    t: &PairTargets,
    (so, ro): (usize, usize),
    config: &ObjectiveConfig,
    pairs: f64,
) -> Option<(f64, Tensor)> {
    let device = features.device();
    if config.corr_weight == 0.0 || t.match_src.is_empty() || t.match_ref.is_empty() {
        return None;
    }
    let gather = |pool: &[usize], offset: usize| -> Vec<f32> {
        pool.iter()
            .flat_map(|&i| {
                host[(offset + i) * dim..(offset + i + 1) * dim]
                    .iter()
                    .copied()
            })
            .collect()
    };
    let (ds, dr) = (gather(&t.match_src, so), gather(&t.match_ref, ro));
    let src_d = Descriptors { data: &ds, dim };
    let ref_d = Descriptors { data: &dr, dim };
    let cfg = MatchConfig {
        top_k: config.top_k,
        weighting: Weighting::Distance,
        ..MatchConfig::paper()
    };
    let sv = vec![true; t.match_src.len()];
    let rv = vec![true; t.match_ref.len()];
    let matches = mutual_top_k(&src_d, &sv, &ref_d, &rv, &cfg);
    let src: Vec<[f64; 3]> = matches
        .iter()
        .map(|c| to_array(&t.src_points[t.match_src[c.src]]))
        .collect();
    let reference: Vec<[f64; 3]> = matches
        .iter()
        .map(|c| to_array(&t.ref_points[t.match_ref[c.reference]]))
        .collect();
    let weights: Vec<f64> = matches.iter().map(|c| c.weight).collect();
    let r = t.gt.rotation_matrix();
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    let tr = t.gt.translation();
    let (loss, grad) = correspondence_loss(&r, &[tr.x, tr.y, tr.z], &src, &reference, &weights)?;
    let fs = rows(
        features,
        matches
            .iter()
            .map(|c| (so + t.match_src[c.src]) as i64)
            .collect(),
    );
    let fr = rows(
        features,
        matches
            .iter()
            .map(|c| (ro + t.match_ref[c.reference]) as i64)
            .collect(),
    );
    let k = matches.len();
    // w = 1 - ||f - g|| / 2 (clamped at 0 on the host as in matching; the
    // clamp never binds for unit vectors, whose distance is at most 2).
    let cos = sum_dim(&(fs * fr), 1);
    let w: Tensor = 1.0 - feature_distance(&cos) * 0.5;
    let g: Vec<f32> = grad
        .iter()
        .map(|&v| (v * config.corr_weight / pairs) as f32)
        .collect();
    let g = from_host(&g, &[k], device);
    Some((loss, (w * g).sum(Kind::Float)))
}

/// `sqrt(2 - 2 cos)` of unit descriptors, kept away from the square root's kink.
fn feature_distance(cos: &Tensor) -> Tensor {
    let d2: Tensor = 2.0 - cos * 2.0;
    d2.clamp_min(1e-8).sqrt()
}

fn to_array(p: &Point3<f32>) -> [f64; 3] {
    [f64::from(p.x), f64::from(p.y), f64::from(p.z)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;
    use field::tensor::gradients;
    use rgbd::Intrinsics;
    use tch::Device;

    pub(crate) fn tiny_input() -> (ModelInput, Pose, ModelConfig) {
        let intr = Intrinsics {
            fx: 28.0,
            fy: 28.0,
            cx: 15.5,
            cy: 15.5,
            width: 32,
            height: 32,
        };
        let r = rgbd::synthetic::room_frame(0, &intr, 4.0);
        let s = rgbd::synthetic::room_frame(1, &intr, 4.0);
        let pair = rgbd::FramePair::new(r, s);
        let config = ModelConfig {
            image_size: 32,
            voxel_m: 0.1,
            ..ModelConfig::compact()
        };
        let input = ModelInput::new(&[&pair.src_frame, &pair.ref_frame], &config).unwrap();
        (input, pair.gt_ref_from_src.unwrap(), config)
    }

    fn unit_features(n: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .flat_map(|_| {
                let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                let l = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                v.into_iter().map(move |x| x / l)
            })
            .collect()
    }

    fn host_distance(f: &[f32], dim: usize, a: usize, b: usize) -> f64 {
        let dot: f64 = (0..dim)
            .map(|k| f64::from(f[a * dim + k]) * f64::from(f[b * dim + k]))
            .sum();
        (2.0 - 2.0 * dot).max(1e-8).sqrt()
    }

    /// The in-graph circle loss gradient is the published one (weights detached): the
    /// gradient reaching the features equals central differences of
    /// `sum_ab dL/dd_ab d_ab(f)` with dL/dd from the reference at the base point.
    #[test]
    fn circle_loss_gradient_reaches_the_features_exactly() {
        let (input, gt, _) = tiny_input();
        let config = ObjectiveConfig {
            corr_weight: 0.0,
            circle_points: 64,
            tau_m: 0.1,
            circle: CircleConfig {
                r_pos_m: 0.1,
                r_safe_m: 0.25,
                ..CircleConfig::default()
            },
            ..ObjectiveConfig::default()
        };
        let t = PairTargets::new(&input, 0, 1, &gt, &config, 3);
        let m = t.correspondences();
        assert!(m >= 16, "only {m} ground-truth correspondences");
        let (n, dim) = (32 * 32, 8);
        let f0 = unit_features(2 * n, dim, 1);
        let x = from_host(&f0, &[2 * n, dim], Device::Cpu).set_requires_grad(true);
        let (surrogate, values) = objective(&x, 32, std::slice::from_ref(&t), &config);
        let grad = to_host(gradients(&surrogate, &[&x])[0].as_ref().unwrap());
        let d = |f: &[f32]| {
            Matrix::from_fn(m, m, |a, b| {
                host_distance(f, dim, t.circle_src[a], n + t.circle_ref[b])
            })
        };
        let (loss, g0) = circle_loss(&t.d_xyz, &d(&f0), &config.circle).unwrap();
        assert!(
            (loss - values.circle).abs() < 1e-4 * loss,
            "{loss} vs {}",
            values.circle
        );
        let s = |f: &[f32]| -> f64 { g0.data.iter().zip(&d(f).data).map(|(g, d)| g * d).sum() };
        let h = 1e-3f32;
        let mut checked = 0;
        for &row in t.circle_src.iter().take(4).chain(
            t.circle_ref
                .iter()
                .take(4)
                .map(|r| r + n)
                .collect::<Vec<_>>()
                .iter(),
        ) {
            for k in 0..dim {
                let i = row * dim + k;
                let (mut a, mut b) = (f0.clone(), f0.clone());
                a[i] += h;
                b[i] -= h;
                let fd = (s(&a) - s(&b)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(grad[i])).abs() < 1e-3 + 1e-2 * fd.abs(),
                    "row {row} dim {k}: numeric {fd} vs analytic {}",
                    grad[i]
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 64);
        // Rows outside the sample get no gradient.
        let outside = (0..n).find(|i| !t.circle_src.contains(i)).unwrap();
        assert!(
            grad[outside * dim..(outside + 1) * dim]
                .iter()
                .all(|&g| g == 0.0)
        );
    }

    /// The correspondence loss's gradient against central differences of its value
    /// (the matches do not change under the small perturbation).
    #[test]
    fn correspondence_loss_gradient_matches_finite_differences() {
        let (input, gt, _) = tiny_input();
        let config = ObjectiveConfig {
            circle_weight: 0.0,
            top_k: 64,
            ..ObjectiveConfig::default()
        };
        let t = PairTargets::new(&input, 0, 1, &gt, &config, 4);
        let (n, dim) = (32 * 32, 8);
        let f0 = unit_features(2 * n, dim, 2);
        let x = from_host(&f0, &[2 * n, dim], Device::Cpu).set_requires_grad(true);
        let (surrogate, values) = objective(&x, 32, std::slice::from_ref(&t), &config);
        assert!(values.corr > 0.0);
        let grad = to_host(gradients(&surrogate, &[&x])[0].as_ref().unwrap());
        let value = |f: &[f32]| {
            let x = from_host(f, &[2 * n, dim], Device::Cpu);
            objective(&x, 32, std::slice::from_ref(&t), &config).1.corr
        };
        // The rows with the largest gradients: those of matched points.
        let mut rows: Vec<(f32, usize)> = (0..2 * n)
            .map(|r| {
                (
                    grad[r * dim..(r + 1) * dim].iter().map(|g| g.abs()).sum(),
                    r,
                )
            })
            .collect();
        rows.sort_by(|a, b| b.0.total_cmp(&a.0));
        assert!(rows[0].0 > 0.0);
        let h = 1e-3f32;
        for &(_, row) in rows.iter().take(4) {
            for k in 0..dim {
                let i = row * dim + k;
                let (mut a, mut b) = (f0.clone(), f0.clone());
                a[i] += h;
                b[i] -= h;
                let fd = (value(&a) - value(&b)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(grad[i])).abs() < 2e-4 + 2e-2 * fd.abs(),
                    "row {row} dim {k}: numeric {fd} vs analytic {}",
                    grad[i]
                );
            }
        }
    }
}
