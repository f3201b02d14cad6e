//! Nearest-neighbour search in 3-D, over the `kiddo` k-d tree.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;
use rayon::prelude::*;

// Double precision: neighbours and radius tests agree with f64 references (scipy,
// Open3D) even where two candidates differ by less than f32 resolution.
type Tree = ImmutableKdTree<f64, 3>;

/// A static k-d tree over a set of points, built once and queried many times.
///
/// Distances returned are Euclidean (not squared), in the points' units.
pub struct NearestNeighbors {
    tree: Option<Tree>,
    len: usize,
}

/// One neighbour: its index in the indexed set and its distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbor {
    /// Index into the points the tree was built from.
    pub index: usize,
    /// Euclidean distance to the query.
    pub distance: f32,
}

impl NearestNeighbors {
    /// Builds the tree. Non-finite points are a caller bug and panic in debug builds.
    pub fn new(points: &[Point3<f32>]) -> Self {
        debug_assert!(
            points
                .iter()
                .all(|p| p.coords.iter().all(|c| c.is_finite()))
        );
        let arrays: Vec<[f64; 3]> = points
            .iter()
            .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
            .collect();
        let tree = if arrays.is_empty() {
            None
        } else {
            Some(Tree::new_from_slice(&arrays).expect("k-d tree construction on finite points"))
        };
        NearestNeighbors {
            tree,
            len: points.len(),
        }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no points are indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest indexed point, or `None` when the tree is empty.
    pub fn nearest(&self, q: &Point3<f32>) -> Option<Neighbor> {
        let tree = self.tree.as_ref()?;
        let r = tree
            .query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        Some(neighbor(r.item, r.distance))
    }

    /// Squared distance to the nearest indexed point, in double precision
    /// (`f64::INFINITY` when the tree is empty).
    pub fn nearest_squared(&self, q: &Point3<f32>) -> f64 {
        let Some(tree) = self.tree.as_ref() else {
            return f64::INFINITY;
        };
        tree.query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute()
            .distance
    }

    /// `min(bound_squared, squared distance to the nearest indexed point)`: a search
    /// that prunes everything farther than the bound, so it is cheap when the bound is
    /// tight.
    pub fn nearest_squared_below(&self, q: &Point3<f32>, bound_squared: f64) -> f64 {
        let Some(tree) = self.tree.as_ref() else {
            return bound_squared;
        };
        tree.query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::MIN)
            .within(bound_squared)
            .execute()
            .first()
            .map_or(bound_squared, |r| r.distance.min(bound_squared))
    }

    /// The nearest indexed point if it is within `radius` (inclusive); the search
    /// prunes everything farther, so queries far from the set cost little.
    pub fn nearest_within(&self, q: &Point3<f32>, radius: f32) -> Option<Neighbor> {
        self.k_nearest_within(q, 1, radius).into_iter().next()
    }

    /// The `k` nearest indexed points within `radius` (inclusive), closest first: the
    /// k-nearest search of [`Self::k_nearest`] with everything farther pruned (Open3D's
    /// hybrid search).
    pub fn k_nearest_within(&self, q: &Point3<f32>, k: usize, radius: f32) -> Vec<Neighbor> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .within(f64::from(radius) * f64::from(radius))
            .execute()
            .into_iter()
            .map(|r| neighbor(r.item, r.distance))
            .collect()
    }

    /// The `k` nearest indexed points, closest first.
    pub fn k_nearest(&self, q: &Point3<f32>, k: usize) -> Vec<Neighbor> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| neighbor(r.item, r.distance))
            .collect()
    }

    /// All indexed points within `radius` (inclusive), closest first.
    pub fn within(&self, q: &Point3<f32>, radius: f32) -> Vec<Neighbor> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        tree.query(&[f64::from(q.x), f64::from(q.y), f64::from(q.z)])
            .within::<SquaredEuclidean<f64>>(f64::from(radius) * f64::from(radius))
            .execute()
            .into_iter()
            .map(|r| neighbor(r.item, r.distance))
            .collect()
    }

    /// The nearest neighbour of every query, in parallel, in query order.
    pub fn nearest_all(&self, queries: &[Point3<f32>]) -> Vec<Option<Neighbor>> {
        queries.par_iter().map(|q| self.nearest(q)).collect()
    }

    /// Distance from every query to its nearest indexed point (`f32::INFINITY` when
    /// the tree is empty), in parallel.
    pub fn nearest_distances(&self, queries: &[Point3<f32>]) -> Vec<f32> {
        queries
            .par_iter()
            .map(|q| self.nearest(q).map_or(f32::INFINITY, |n| n.distance))
            .collect()
    }
}

/// A result of the tree (item index, squared distance) as a [`Neighbor`].
fn neighbor(item: u32, squared_distance: f64) -> Neighbor {
    Neighbor {
        index: item as usize,
        distance: squared_distance.sqrt() as f32,
    }
}

/// The median of `values` (upper median for even counts), or `None` when empty.
/// NaNs are ordered last.
pub fn median(values: &[f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    Some(*m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_points(n: usize, seed: u64) -> Vec<Point3<f32>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random()))
            .collect()
    }

    #[test]
    fn matches_brute_force() {
        let pts = random_points(2000, 1);
        let queries = random_points(300, 2);
        let nn = NearestNeighbors::new(&pts);
        for q in &queries {
            let (bi, bd) = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (p - q).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let got = nn.nearest(q).unwrap();
            assert!((got.distance - bd).abs() < 1e-6);
            assert!(got.index == bi || (pts[got.index] - q).norm() == bd);
            let knn = nn.k_nearest(q, 5);
            assert_eq!(knn.len(), 5);
            assert!(knn.windows(2).all(|w| w[0].distance <= w[1].distance));
            assert!((knn[0].distance - bd).abs() < 1e-6);
            let mut bounded = nn.k_nearest(q, 5);
            bounded.retain(|n| n.distance <= 1.01 * knn[2].distance);
            assert_eq!(nn.k_nearest_within(q, 5, 1.01 * knn[2].distance), bounded);
            let r = 0.08;
            let brute = pts.iter().filter(|p| (*p - q).norm() <= r).count();
            assert_eq!(nn.within(q, r).len(), brute);
            assert_eq!(nn.nearest_within(q, 2.0 * bd), Some(got));
            assert_eq!(nn.nearest_within(q, 0.5 * bd), None);
            // Squared, in f64 from the f32 coordinates, as a reference would compute it.
            let bd2 = pts
                .iter()
                .map(|p| (p.cast::<f64>() - q.cast::<f64>()).norm_squared())
                .fold(f64::INFINITY, f64::min);
            let d2 = nn.nearest_squared(q);
            assert!((d2 - bd2).abs() <= 1e-12 * bd2, "{d2} vs {bd2}");
            // A bound above the nearest finds it; one below returns the bound.
            assert_eq!(nn.nearest_squared_below(q, 1.5 * bd2 + 1e-12), d2);
            assert_eq!(nn.nearest_squared_below(q, 0.5 * bd2), 0.5 * bd2);
        }
    }

    #[test]
    fn empty_tree_answers_nothing() {
        let nn = NearestNeighbors::new(&[]);
        assert!(nn.nearest(&Point3::origin()).is_none());
        assert_eq!(nn.nearest_squared(&Point3::origin()), f64::INFINITY);
        assert_eq!(nn.nearest_squared_below(&Point3::origin(), 2.0), 2.0);
        assert_eq!(
            nn.nearest_distances(&[Point3::origin()]),
            vec![f32::INFINITY]
        );
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(3.0));
        assert_eq!(median(&[]), None);
    }
}
