//! The match stage: correspondences from the two views' descriptors. Each is a
//! [`Match`] of a source index, a reference index and a weight in [0, 1].

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use rgbd::MethodError;

use super::describe::{Described, View};
use crate::classic::fpfh::FPFH_DIM;
use crate::matching::{Match, MatchConfig, mutual_top_k};

/// The match stage's choices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Matcher {
    /// No match stage (a method without descriptors, such as `icp`).
    None,
    /// Each valid source descriptor's nearest valid reference descriptor in L2, weight 1
    /// (Open3D's feature matching: a k-d tree for FPFH's 33 values, exhaustive search
    /// otherwise).
    Nearest,
    /// Lowe's ratio test: the nearest reference descriptor in L2 (exhaustive, as OpenCV's
    /// `BFMatcher(NORM_L2).knnMatch(k = 2)`) kept when `d1 < ratio * d2`, weight
    /// `1 - d1 / d2`; fewer than `min_matches` is a failure.
    Ratio {
        /// Best over second-best distance, at most (0.8).
        ratio: f32,
        /// Fewest matches that go on to estimation.
        min_matches: usize,
    },
    /// The top k per direction of [`crate::matching::mutual_top_k`] (cosine similarity
    /// of unit descriptors).
    MutualTopK(MatchConfig),
}

impl Matcher {
    /// The matches of `views`; `None` when this is [`Matcher::None`].
    pub fn correspond(&self, views: &Described) -> Result<Option<Vec<Match>>, MethodError> {
        let (src, reference) = (&views.src, &views.reference);
        assert_eq!(
            src.dim, reference.dim,
            "both views have one descriptor width"
        );
        match *self {
            Matcher::None => Ok(None),
            Matcher::Nearest => nearest(src, reference).map(Some),
            Matcher::Ratio { ratio, min_matches } => {
                let matches = ratio_test(src, reference, ratio);
                if matches.len() < min_matches {
                    return Err(MethodError::InsufficientData(format!(
                        "{} depth-backed matches pass the ratio test (need {min_matches})",
                        matches.len()
                    )));
                }
                Ok(Some(matches))
            }
            Matcher::MutualTopK(config) => Ok(Some(mutual_top_k(
                &src.as_descriptors(),
                &src.valid,
                &reference.as_descriptors(),
                &reference.valid,
                &config,
            ))),
        }
    }
}

fn squared_l2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn valid_indices(view: &View) -> Vec<usize> {
    (0..view.points.len()).filter(|&i| view.valid[i]).collect()
}

/// The nearest and second-nearest valid reference descriptors of source descriptor
/// `i` in squared L2 (the first in index order wins ties), by exhaustive search.
fn two_nearest(src: &View, i: usize, reference: &View, kept: &[usize]) -> (usize, f32, f32) {
    let q = src.descriptor(i);
    let (mut best, mut d1, mut d2) = (usize::MAX, f32::INFINITY, f32::INFINITY);
    for &j in kept {
        let d = squared_l2(q, reference.descriptor(j));
        if d < d1 {
            d2 = d1;
            d1 = d;
            best = j;
        } else if d < d2 {
            d2 = d;
        }
    }
    (best, d1, d2)
}

fn nearest(src: &View, reference: &View) -> Result<Vec<Match>, MethodError> {
    let kept = valid_indices(reference);
    if kept.is_empty() {
        return Ok(Vec::new());
    }
    let queries = valid_indices(src);
    if src.dim == FPFH_DIM {
        let rows: Vec<[f32; FPFH_DIM]> = kept
            .iter()
            .map(|&j| reference.descriptor(j).try_into().expect("FPFH width"))
            .collect();
        let tree: ImmutableKdTree<f32, FPFH_DIM> = ImmutableKdTree::new_from_slice(&rows)
            .map_err(|e| MethodError::Other(format!("feature index: {e:?}")))?;
        return Ok(queries
            .iter()
            .map(|&i| {
                let q: &[f32; FPFH_DIM] = src.descriptor(i).try_into().expect("FPFH width");
                let nn = tree
                    .query(q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                Match {
                    src: i,
                    reference: kept[nn.item as usize],
                    weight: 1.0,
                }
            })
            .collect());
    }
    Ok(queries
        .par_iter()
        .map(|&i| Match {
            src: i,
            reference: two_nearest(src, i, reference, &kept).0,
            weight: 1.0,
        })
        .collect())
}

fn ratio_test(src: &View, reference: &View, ratio: f32) -> Vec<Match> {
    let kept = valid_indices(reference);
    valid_indices(src)
        .into_iter()
        .filter_map(|i| {
            let (best, d1, d2) = two_nearest(src, i, reference, &kept);
            let (d1, d2) = (d1.sqrt(), d2.sqrt());
            (best != usize::MAX && d1 < ratio * d2).then(|| Match {
                src: i,
                reference: best,
                weight: f64::from(1.0 - d1 / d2.max(f32::MIN_POSITIVE)),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn view(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> View {
        View {
            points: (0..n).map(|i| Point3::new(i as f32, 0.0, 1.0)).collect(),
            valid: (0..n).map(|i| i % 7 != 3).collect(),
            descriptors: (0..n * dim).map(|_| rng.random_range(0.0..1.0)).collect(),
            dim,
        }
    }

    /// The k-d tree path (FPFH's width) and the exhaustive one agree with a brute-force
    /// search written out here, and both skip invalid points.
    #[test]
    fn nearest_agrees_with_brute_force_at_both_widths() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for dim in [FPFH_DIM, 8] {
            let described = Described {
                src: view(&mut rng, 300, dim),
                reference: view(&mut rng, 250, dim),
            };
            let got = Matcher::Nearest.correspond(&described).unwrap().unwrap();
            assert_eq!(Matcher::None.correspond(&described).unwrap(), None);
            let (s, r) = (&described.src, &described.reference);
            let expected: Vec<(usize, usize)> = (0..s.points.len())
                .filter(|&i| s.valid[i])
                .map(|i| {
                    let j = (0..r.points.len())
                        .filter(|&j| r.valid[j])
                        .min_by(|&a, &b| {
                            squared_l2(s.descriptor(i), r.descriptor(a))
                                .total_cmp(&squared_l2(s.descriptor(i), r.descriptor(b)))
                        })
                        .unwrap();
                    (i, j)
                })
                .collect();
            let got: Vec<(usize, usize)> = got.iter().map(|m| (m.src, m.reference)).collect();
            assert_eq!(got, expected, "width {dim}");
            assert!(got.iter().all(|&(i, j)| i % 7 != 3 && j % 7 != 3));
        }
    }

    /// A source descriptor with one close reference passes the ratio test with a high
    /// weight; one half-way between two references fails it; too few is a failure.
    #[test]
    fn the_ratio_test_keeps_distinctive_matches_only() {
        let row = |v: [f32; 2]| v.to_vec();
        let reference = View {
            points: vec![Point3::origin(); 2],
            valid: vec![true; 2],
            descriptors: [row([0.0, 0.0]), row([10.0, 0.0])].concat(),
            dim: 2,
        };
        let src = View {
            points: vec![Point3::origin(); 2],
            valid: vec![true; 2],
            descriptors: [row([1.0, 0.0]), row([5.0, 0.0])].concat(),
            dim: 2,
        };
        let described = Described { src, reference };
        let matches = Matcher::Ratio {
            ratio: 0.8,
            min_matches: 1,
        }
        .correspond(&described)
        .unwrap()
        .unwrap();
        assert_eq!(matches.len(), 1);
        assert_eq!((matches[0].src, matches[0].reference), (0, 0));
        assert!((matches[0].weight - (1.0 - 1.0 / 9.0)).abs() < 1e-6);
        let refused = Matcher::Ratio {
            ratio: 0.8,
            min_matches: 2,
        }
        .correspond(&described);
        assert!(
            matches!(&refused, Err(MethodError::InsufficientData(w)) if w.contains("need 2")),
            "{refused:?}"
        );
    }
}
