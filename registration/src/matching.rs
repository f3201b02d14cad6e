//! Pose from per-point descriptors (METHOD.md §3, METHOD-SOURCES.md §3): nearest
//! neighbours in feature space in both directions, a weight per match, the top k per
//! side, and a randomised weighted SVD that keeps the hypothesis with the least
//! weighted residual; optionally refined by correspondence RANSAC ([`crate::ransac`],
//! seeded with that pose). Every fit is `rgbd::geometry::kabsch`. It works with any
//! L2-normalised descriptors (the learned model's 32-d features, FPFH, ...), outside
//! any autodiff graph.
//!
//! Conventions: `src` points and features are matched to `reference` ones; the pose is
//! `ref_from_src`, minimising `sum w ||R x_src + t - y_ref||`.
//!
//! Two presets: [`MatchConfig::paper`] (F2M-Reg/PointMBF training: w = 1 - ||f - g|| / 2,
//! k = 256 per side, 10 subsets of 20 %) and [`MatchConfig::test_time`] (UR&R's boosted
//! alignment at test time: Lowe-ratio weights w = 1 - d1 / d2 over cosine distances,
//! 100 subsets of 5 %).

use nalgebra::{DMatrix, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use rgbd::Pose;
pub use rgbd::geometry::kabsch::Covariance;
use rgbd::geometry::kabsch::kabsch_with;

use crate::ransac::{RansacConfig, RansacOptions, count_inliers, ransac};

/// How a match is weighted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Weighting {
    /// `w = 1 - ||f - g|| / 2` of the nearest neighbour (METHOD.md §3).
    Distance,
    /// Lowe's ratio `w = 1 - d1 / d2` with `d = max(1 - cos, 1e-9)` (UR&R test time).
    Ratio,
}

/// Matching and pose settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MatchConfig {
    /// Correspondences kept per direction.
    pub top_k: usize,
    /// Weighting rule.
    pub weighting: Weighting,
    /// Number of random subsets (hypotheses).
    pub subsets: usize,
    /// Subset size as a fraction of all correspondences (drawn with replacement).
    pub subset_ratio: f64,
    /// Covariance rule of each subset's SVD.
    pub covariance: Covariance,
    /// Correspondence RANSAC after the SVD (inlier distance, metres), if any.
    pub ransac_inlier_m: Option<f64>,
    /// RANSAC iterations.
    pub ransac_iterations: usize,
    /// Seed of the subsets and RANSAC samples.
    pub seed: u64,
}

impl MatchConfig {
    /// The paper's matching (training and default inference).
    pub fn paper() -> Self {
        MatchConfig {
            top_k: 256,
            weighting: Weighting::Distance,
            subsets: 10,
            subset_ratio: 0.2,
            covariance: Covariance::SquaredWeights,
            ransac_inlier_m: None,
            ransac_iterations: 10_000,
            seed: 0,
        }
    }

    /// UR&R's test-time variant (METHOD-SOURCES.md §3.2): ratio weights, 100 subsets of
    /// 5 %.
    pub fn test_time() -> Self {
        MatchConfig {
            weighting: Weighting::Ratio,
            subsets: 100,
            subset_ratio: 0.05,
            ..MatchConfig::paper()
        }
    }
}

/// One correspondence: indices into the source and reference sets, and its weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    /// Source index.
    pub src: usize,
    /// Reference index.
    pub reference: usize,
    /// Weight in [0, 1].
    pub weight: f64,
}

/// Row-major descriptors: `n` rows of `dim` values.
#[derive(Clone, Copy, Debug)]
pub struct Descriptors<'a> {
    /// The values.
    pub data: &'a [f32],
    /// Values per descriptor.
    pub dim: usize,
}

impl Descriptors<'_> {
    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim.max(1)
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

#[cfg(test)]
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// One query's best and second-best cosine similarity, and the best's index
/// (`usize::MAX`, and -inf similarities, when it met no valid target).
#[derive(Clone, Copy, Debug, PartialEq)]
struct NearestTwo {
    best: usize,
    s1: f32,
    s2: f32,
}

impl NearestTwo {
    const NONE: Self = NearestTwo {
        best: usize::MAX,
        s1: f32::NEG_INFINITY,
        s2: f32::NEG_INFINITY,
    };

    /// Target `j` at similarity `v`. Targets come in increasing index, so of equal
    /// similarities the first stays the best (and the tie is the second best).
    #[inline]
    fn offer(&mut self, j: usize, v: f32) {
        offer_to(&mut self.best, &mut self.s1, &mut self.s2, j, v);
    }

    /// The nearest two over the targets of both (disjoint sets); a tie goes to the
    /// lower index, as [`NearestTwo::offer`] over all of them in order gives.
    fn merge(self, other: Self) -> Self {
        let other_wins = other.s1 > self.s1 || (other.s1 == self.s1 && other.best < self.best);
        let (win, lose) = if other_wins {
            (other, self)
        } else {
            (self, other)
        };
        NearestTwo {
            best: win.best,
            s1: win.s1,
            s2: win.s2.max(lose.s1),
        }
    }
}

/// [`NearestTwo::offer`] on its three fields, written as selects so that loops over many
/// queries or lanes vectorise.
#[inline(always)]
fn offer_to(best: &mut usize, s1: &mut f32, s2: &mut f32, j: usize, v: f32) {
    let (first, second) = (*s1, *s2);
    let better = v > first;
    *s2 = if better {
        first
    } else if v > second {
        v
    } else {
        second
    };
    *s1 = if better { v } else { first };
    *best = if better { j } else { *best };
}

/// [`NearestTwo`] of many queries at once, one array per field, so that offering one
/// target to all of them is a loop without branches (vectorised).
struct ColumnsNearestTwo {
    best: Vec<usize>,
    s1: Vec<f32>,
    s2: Vec<f32>,
}

impl ColumnsNearestTwo {
    fn new(n: usize) -> Self {
        ColumnsNearestTwo {
            best: vec![usize::MAX; n],
            s1: vec![f32::NEG_INFINITY; n],
            s2: vec![f32::NEG_INFINITY; n],
        }
    }

    /// Target `j` to every query, at similarities `v` (one per query): the same as
    /// [`NearestTwo::offer`] on each.
    #[inline]
    fn offer(&mut self, j: usize, v: &[f32]) {
        let n = self.best.len();
        let (best, s1, s2) = (&mut self.best[..n], &mut self.s1[..n], &mut self.s2[..n]);
        let v = &v[..n];
        for k in 0..n {
            offer_to(&mut best[k], &mut s1[k], &mut s2[k], j, v[k]);
        }
    }

    /// Query by query, [`NearestTwo::merge`] of both (over disjoint targets).
    fn merge(mut self, other: &Self) -> Self {
        for k in 0..self.best.len() {
            let merged = self.get(k).merge(other.get(k));
            (self.best[k], self.s1[k], self.s2[k]) = (merged.best, merged.s1, merged.s2);
        }
        self
    }

    fn get(&self, k: usize) -> NearestTwo {
        NearestTwo {
            best: self.best[k],
            s1: self.s1[k],
            s2: self.s2[k],
        }
    }
}

/// The nearest two of one query among similarities `v` (the index is a position in `v`),
/// over 8 lanes without branches (vectorised), then the lanes merged.
fn nearest_in(v: &[f32]) -> NearestTwo {
    const LANES: usize = 8;
    let mut best = [usize::MAX; LANES];
    let mut s1 = [f32::NEG_INFINITY; LANES];
    let mut s2 = [f32::NEG_INFINITY; LANES];
    let chunks = v.chunks_exact(LANES);
    let tail = chunks.remainder();
    for (c, chunk) in chunks.enumerate() {
        for k in 0..LANES {
            offer_to(
                &mut best[k],
                &mut s1[k],
                &mut s2[k],
                c * LANES + k,
                chunk[k],
            );
        }
    }
    let mut nearest = NearestTwo::NONE;
    for (k, &x) in tail.iter().enumerate() {
        nearest.offer(v.len() - tail.len() + k, x);
    }
    (0..LANES).fold(nearest, |all, k| {
        all.merge(NearestTwo {
            best: best[k],
            s1: s1[k],
            s2: s2[k],
        })
    })
}

/// The nearest two of every valid descriptor of `a` among the valid ones of `b`, and of
/// every valid one of `b` among the valid ones of `a` ([`NearestTwo::NONE`] for the
/// invalid), exhaustively and from one set of similarities: blocks of 256 of `a` against
/// all of `b` as one matrix product each, parallel over blocks, each product scanned
/// for both directions. Memory: one block's product and one nearest-two of every `b`
/// per piece of rayon's split (a few per worker).
fn nearest_two_both_ways(
    a: &Descriptors,
    a_valid: &[bool],
    b: &Descriptors,
    b_valid: &[bool],
) -> (Vec<NearestTwo>, Vec<NearestTwo>) {
    let dim = a.dim;
    let kept_a: Vec<usize> = (0..a.len()).filter(|&i| a_valid[i]).collect();
    let kept_b: Vec<usize> = (0..b.len()).filter(|&j| b_valid[j]).collect();
    // Row r of `t` is descriptor kept_b[r] of `b`.
    let t = DMatrix::<f32>::from_fn(kept_b.len(), dim, |r, c| b.row(kept_b[r])[c]);
    const BLOCK: usize = 256;
    // Each piece of rayon's split folds its blocks (in order) into one nearest-two of
    // every kept `b`; the merge breaks ties by index, so the result does not depend on
    // the split.
    let (blocks, of_kept_b) = kept_a
        .par_chunks(BLOCK)
        .fold(
            || (Vec::new(), ColumnsNearestTwo::new(kept_b.len())),
            |(mut blocks, mut of_b), block| {
                // Column c of `q` is descriptor block[c] of `a`; column c of `s` its
                // similarities to every kept `b`.
                let q = DMatrix::<f32>::from_fn(dim, block.len(), |r, c| a.row(block[c])[r]);
                let s = &t * &q;
                let of_block: Vec<(usize, NearestTwo)> = block
                    .iter()
                    .enumerate()
                    .map(|(c, &i)| {
                        let column = s.column(c);
                        let column = column.as_slice();
                        of_b.offer(i, column);
                        let nearest = nearest_in(column);
                        let best = kept_b.get(nearest.best).copied().unwrap_or(usize::MAX);
                        (i, NearestTwo { best, ..nearest })
                    })
                    .collect();
                blocks.push(of_block);
                (blocks, of_b)
            },
        )
        .reduce(
            || (Vec::new(), ColumnsNearestTwo::new(kept_b.len())),
            |(mut blocks, of_b), (more, other)| {
                blocks.extend(more);
                (blocks, of_b.merge(&other))
            },
        );
    let mut of_a = vec![NearestTwo::NONE; a.len()];
    for (i, nearest) in blocks.into_iter().flatten() {
        of_a[i] = nearest;
    }
    let mut of_b = vec![NearestTwo::NONE; b.len()];
    for (r, &j) in kept_b.iter().enumerate() {
        of_b[j] = of_kept_b.get(r);
    }
    (of_a, of_b)
}

fn weight_of(weighting: Weighting, s1: f32, s2: f32) -> f64 {
    match weighting {
        Weighting::Distance => {
            // ||f - g|| = sqrt(2 - 2 cos) for unit vectors.
            let d = (2.0 - 2.0 * f64::from(s1)).max(0.0).sqrt();
            (1.0 - d / 2.0).clamp(0.0, 1.0)
        }
        Weighting::Ratio => {
            let d1 = (1.0 - f64::from(s1)).max(1e-9);
            let d2 = (1.0 - f64::from(s2)).max(1e-9);
            if s2.is_finite() {
                (1.0 - d1 / d2).clamp(0.0, 1.0)
            } else {
                1.0
            }
        }
    }
}

/// The top-k matches per direction (source to reference, then reference to source),
/// concatenated; duplicates between the directions are kept, as in UR&R. `*_valid`
/// masks points without depth (they neither query nor answer).
pub fn mutual_top_k(
    src: &Descriptors,
    src_valid: &[bool],
    reference: &Descriptors,
    ref_valid: &[bool],
    config: &MatchConfig,
) -> Vec<Match> {
    let (of_src, of_ref) = nearest_two_both_ways(src, src_valid, reference, ref_valid);
    let one_way = |nearest: Vec<NearestTwo>, flip: bool| {
        let mut m: Vec<Match> = nearest
            .into_iter()
            .enumerate()
            .filter(|(_, n)| n.best != usize::MAX)
            .map(|(i, n)| {
                let weight = weight_of(config.weighting, n.s1, n.s2);
                let (src, reference) = if flip { (n.best, i) } else { (i, n.best) };
                Match {
                    src,
                    reference,
                    weight,
                }
            })
            .collect();
        // Highest weight first; ties by index, so the order is deterministic.
        m.sort_by(|a, b| {
            b.weight
                .total_cmp(&a.weight)
                .then((a.src, a.reference).cmp(&(b.src, b.reference)))
        });
        m.truncate(config.top_k);
        m
    };
    let mut out = one_way(of_src, false);
    out.extend(one_way(of_ref, true));
    out
}

fn to_v(p: &Point3<f32>) -> Vector3<f64> {
    Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
}

/// The mean weighted residual of `pose` over `matches` (raw weights): UR&R's score.
pub fn weighted_residual(
    pose: &Pose,
    src: &[Point3<f32>],
    reference: &[Point3<f32>],
    matches: &[Match],
) -> f64 {
    if matches.is_empty() {
        return f64::INFINITY;
    }
    let (r, t) = (pose.rotation_matrix(), pose.translation());
    matches
        .iter()
        .map(|m| m.weight * (r * to_v(&src[m.src]) + t - to_v(&reference[m.reference])).norm())
        .sum::<f64>()
        / matches.len() as f64
}

/// The result of [`estimate_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct PoseResult {
    /// `ref_from_src`.
    pub ref_from_src: Pose,
    /// Its weighted residual over all matches (before RANSAC refinement).
    pub residual: f64,
    /// Inliers of the RANSAC refinement, if it ran.
    pub ransac_inliers: Option<usize>,
}

/// Randomised weighted SVD over `matches`: `config.subsets` subsets of
/// `int(ratio * n)` matches drawn uniformly with replacement, one Procrustes solve
/// each, keeping the least [`weighted_residual`] (the first wins ties); then, if asked,
/// correspondence RANSAC seeded with it.
pub fn estimate_pose(
    src: &[Point3<f32>],
    reference: &[Point3<f32>],
    matches: &[Match],
    config: &MatchConfig,
) -> Option<PoseResult> {
    if matches.len() < 3 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let m = ((config.subset_ratio * matches.len() as f64) as usize).max(3);
    let mut best: Option<(Pose, f64)> = None;
    for _ in 0..config.subsets.max(1) {
        let (mut x, mut y, mut w) = (
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
        );
        for _ in 0..m {
            let c = &matches[rng.random_range(0..matches.len())];
            x.push(src[c.src].cast::<f64>());
            y.push(reference[c.reference].cast::<f64>());
            w.push(c.weight);
        }
        let Some(pose) = kabsch_with(&x, &y, &w, config.covariance) else {
            continue;
        };
        let score = weighted_residual(&pose, src, reference, matches);
        if best.as_ref().is_none_or(|(_, s)| score < *s) {
            best = Some((pose, score));
        }
    }
    let (pose, residual) = best?;
    let Some(tau) = config.ransac_inlier_m else {
        return Some(PoseResult {
            ref_from_src: pose,
            residual,
            ransac_inliers: None,
        });
    };
    // Correspondence RANSAC on the matched points, seeded with the SVD pose; its
    // samples continue the subsets' random stream, and it runs its full count.
    let (x, y): (Vec<Point3<f32>>, Vec<Point3<f32>>) = matches
        .iter()
        .map(|c| (src[c.src], reference[c.reference]))
        .unzip();
    let ransac_config = RansacConfig {
        max_distance_m: tau,
        max_iterations: config.ransac_iterations,
        confidence: 1.0,
        ..RansacConfig::default()
    };
    let options = RansacOptions {
        checkers: false,
        refit_inliers: true,
    };
    let score = |p: &Pose| Some(count_inliers(&x, &y, p, tau));
    let refined = ransac(&x, &y, &ransac_config, options, &mut rng, Some(pose), score)
        .expect("the seed pose is always scored");
    Some(PoseResult {
        ref_from_src: refined.ref_from_src,
        residual,
        ransac_inliers: Some(refined.inliers),
    })
}
/// Descriptors in, pose out: [`mutual_top_k`] then [`estimate_pose`]. Points without
/// depth are marked by `valid = false`.
#[allow(clippy::too_many_arguments)]
pub fn register(
    src_points: &[Point3<f32>],
    src_features: &Descriptors,
    src_valid: &[bool],
    ref_points: &[Point3<f32>],
    ref_features: &Descriptors,
    ref_valid: &[bool],
    config: &MatchConfig,
) -> Option<(PoseResult, Vec<Match>)> {
    let matches = mutual_top_k(src_features, src_valid, ref_features, ref_valid, config);
    let pose = estimate_pose(src_points, ref_points, &matches, config)?;
    Some((pose, matches))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn random_unit(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
        let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let n = dot(&v, &v).sqrt();
        v.into_iter().map(|x| x / n).collect()
    }

    #[test]
    fn weights_follow_the_two_rules() {
        // Identical descriptors: distance weight 1; cos 0 (orthogonal): ||f-g|| = sqrt 2.
        assert_eq!(weight_of(Weighting::Distance, 1.0, 0.0), 1.0);
        assert!(
            (weight_of(Weighting::Distance, 0.0, -1.0) - (1.0 - 2f64.sqrt() / 2.0)).abs() < 1e-7
        );
        // Ratio: d1 = 1 - 0.9 = 0.1, d2 = 1 - 0.5 = 0.5: w = 0.8.
        assert!((weight_of(Weighting::Ratio, 0.9, 0.5) - 0.8).abs() < 1e-6);
    }

    /// Two views of one random cloud: the reference is the source moved by `truth`;
    /// descriptors are shared per point (plus noise), with a fraction of outliers.
    #[test]
    fn matching_and_randomised_svd_register_synthetic_descriptors() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 600;
        let dim = 32;
        let truth = Pose::from_parts(
            UnitQuaternion::from_euler_angles(0.1, 0.25, -0.3),
            Vector3::new(0.3, 0.1, -0.2),
        );
        let src: Vec<Point3<f32>> = (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(1.0..3.0),
                )
            })
            .collect();
        let reference: Vec<Point3<f32>> =
            src.iter().map(|p| truth.transform_point_f32(p)).collect();
        let mut fs = Vec::new();
        let mut fr = Vec::new();
        for i in 0..n {
            let f = random_unit(&mut rng, dim);
            // 30 % of the reference descriptors are unrelated (outliers).
            let g = if i % 10 < 3 {
                random_unit(&mut rng, dim)
            } else {
                f.clone()
            };
            fs.extend(f);
            fr.extend(g);
        }
        let (ds, dr) = (
            Descriptors { data: &fs, dim },
            Descriptors { data: &fr, dim },
        );
        let valid = vec![true; n];
        for cfg in [
            MatchConfig::paper(),
            MatchConfig::test_time(),
            MatchConfig {
                ransac_inlier_m: Some(0.01),
                ..MatchConfig::paper()
            },
        ] {
            let (pose, matches) =
                register(&src, &ds, &valid, &reference, &dr, &valid, &cfg).unwrap();
            assert_eq!(matches.len(), 2 * cfg.top_k);
            let err = rgbd::geometry::pose_error::rotation_error_deg(&pose.ref_from_src, &truth);
            assert!(err < 0.5, "{cfg:?}: rotation error {err} deg");
            assert!((pose.ref_from_src.translation() - truth.translation()).norm() < 0.01);
        }
        // Invalid points never appear in matches.
        let mut v2 = valid.clone();
        v2[0] = false;
        let m = mutual_top_k(&ds, &v2, &dr, &valid, &MatchConfig::paper());
        assert!(m.iter().all(|c| c.src != 0));
        // Same seed, same answer.
        let a = register(
            &src,
            &ds,
            &valid,
            &reference,
            &dr,
            &valid,
            &MatchConfig::paper(),
        )
        .unwrap();
        let b = register(
            &src,
            &ds,
            &valid,
            &reference,
            &dr,
            &valid,
            &MatchConfig::paper(),
        )
        .unwrap();
        assert_eq!(a.0, b.0);
    }
}

#[cfg(test)]
mod nearest_tests {
    use super::*;

    /// Both directions against brute force, with invalid descriptors on both sides, more
    /// than one block of queries, and repeated descriptors (ties go to the lower index,
    /// the tie is the second best).
    #[test]
    fn nearest_two_both_ways_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let dim = 8;
        let mut unit = |n: usize| -> Vec<f32> {
            (0..n)
                .flat_map(|_| {
                    let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                    let l = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                    v.into_iter().map(move |x| x / l)
                })
                .collect()
        };
        let (mut ad, mut bd) = (unit(600), unit(300));
        let a_valid: Vec<bool> = (0..600).map(|i| i % 11 != 4).collect();
        let b_valid: Vec<bool> = (0..300).map(|j| j % 7 != 3).collect();
        // Exact ties, each scan's own and the merges': descriptor 5 of `b` repeated in
        // the same lane of `nearest_in` (8 valid targets later) and in another (250);
        // 17 of `a`, made equal to `b`'s first (so that it is that query's nearest),
        // repeated in the same block of 256 queries (30) and in another (530).
        let kept_b: Vec<usize> = (0..300).filter(|&j| b_valid[j]).collect();
        let b_same_lane = kept_b[kept_b.iter().position(|&j| j == 5).unwrap() + 8];
        let row = bd[5 * dim..6 * dim].to_vec();
        for j in [b_same_lane, 250] {
            bd[j * dim..(j + 1) * dim].copy_from_slice(&row);
        }
        let row = bd[..dim].to_vec();
        for i in [17, 30, 530] {
            ad[i * dim..(i + 1) * dim].copy_from_slice(&row);
        }
        let a = Descriptors { data: &ad, dim };
        let b = Descriptors { data: &bd, dim };
        // Independent of `offer_to`: every valid target, sorted by similarity (highest
        // first, then lowest index); the first is the best, the second's score is `s2`.
        let brute = |q: &[f32], t: &Descriptors, valid: &[bool]| {
            let mut all: Vec<(usize, f32)> = (0..t.len())
                .filter(|&j| valid[j])
                .map(|j| (j, dot(q, t.row(j))))
                .collect();
            all.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.0.cmp(&y.0)));
            NearestTwo {
                best: all[0].0,
                s1: all[0].1,
                s2: all[1].1,
            }
        };
        let (of_a, of_b) = nearest_two_both_ways(&a, &a_valid, &b, &b_valid);
        let mut ties = 0;
        for (queries, valid, targets, target_valid, got) in [
            (&a, &a_valid, &b, &b_valid, &of_a),
            (&b, &b_valid, &a, &a_valid, &of_b),
        ] {
            assert_eq!(got.len(), queries.len());
            for (i, n) in got.iter().enumerate() {
                if !valid[i] {
                    assert_eq!(*n, NearestTwo::NONE, "invalid query {i}");
                    continue;
                }
                let want = brute(queries.row(i), targets, target_valid);
                assert_eq!(n.best, want.best, "query {i}");
                assert!((n.s1 - want.s1).abs() < 1e-5 && (n.s2 - want.s2).abs() < 1e-5);
                ties += usize::from(n.s1 == n.s2);
            }
        }
        // The repeated descriptors tie for some queries, and the lowest index wins.
        assert!(ties > 0, "no tie exercised");
        assert!(of_a.iter().any(|n| n.best == 5));
        assert!(!of_a.iter().any(|n| n.best == b_same_lane || n.best == 250));
        assert_eq!(of_b[0].best, 17);
        assert!(!of_b.iter().any(|n| n.best == 30 || n.best == 530));
    }
}
