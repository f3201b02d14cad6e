//! Exact nearest-neighbour searches in a dense cloud through its depth image.
//!
//! A dense cloud (`rgbd::geometry::backproject::backproject_dense`) puts pixel (u, v)'s
//! point on the ray through (u, v), so the points near a query lie near the query's own
//! projection. If every point within distance `d` of a query `q` (camera frame,
//! `q.z > d`) is `q + e` with `|e| <= d`, its projection moves from `q`'s by at most
//! `fx * d * sqrt(q.x² + q.z²) / (q.z (q.z - d))` pixels in u (Cauchy-Schwarz on the
//! numerator of `(q.x + e.x) / (q.z + e.z) - q.x / q.z`, the smallest depth in the
//! denominator), and likewise in v. Scanning that window, widened a little for
//! rounding, finds the nearest point whenever it is nearer than `d`; a window too large
//! to pay is left to the caller's k-d tree. Zero-depth pixels all sit at the camera
//! centre and are one candidate of their own.
//!
//! The grid only chooses candidates: distances are computed from the caller's point
//! list (the cloud moved as the caller needs it), exactly as the tree computes them.

use nalgebra::Point3;
use rgbd::Intrinsics;

/// Rings around the query's pixel worth scanning before a k-d tree is cheaper (a
/// 13 x 13 window).
const MAX_RING: i64 = 6;

/// Slack, in pixels, for a point's projection differing from its pixel by rounding
/// (back-projection stores f32 coordinates: about 1e-6 px here).
const PIXEL_MARGIN: f64 = 1e-3;

/// Marks a zero-depth pixel.
const NONE: u32 = u32::MAX;

/// A dense cloud's pixels, for searches through its image.
pub struct ImageGrid {
    width: usize,
    height: usize,
    k: Intrinsics,
    /// Per pixel (row-major), the index of its point in the caller's point list, or
    /// [`NONE`] for a zero-depth pixel.
    index: Vec<u32>,
    /// The point list index of the camera centre, where zero-depth pixels lie.
    origin: Option<u32>,
}

impl ImageGrid {
    /// The grid of `dense` (row-major, `k.width x k.height`), whose pixel `i` is point
    /// `index_of(i)` of the lists later searched. `None` when the sizes disagree.
    pub fn new(
        dense: &[Point3<f32>],
        k: &Intrinsics,
        index_of: impl Fn(usize) -> u32,
    ) -> Option<ImageGrid> {
        let (width, height) = (k.width as usize, k.height as usize);
        if dense.len() != width * height || dense.is_empty() {
            return None;
        }
        let mut origin = None;
        let index = dense
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if p.z > 0.0 {
                    index_of(i)
                } else {
                    origin.get_or_insert(index_of(i));
                    NONE
                }
            })
            .collect();
        Some(ImageGrid {
            width,
            height,
            k: *k,
            index,
            origin,
        })
    }

    /// `Ok(min(bound², squared distance from query to the grid's points))`, or, when
    /// the window to scan grows past [`MAX_RING`] rings, `Err` with the tightest bound
    /// found so far (hand it to a k-d tree). `query_camera` is the query in the grid's
    /// camera frame; `points` is the grid's cloud as the caller placed it (distances
    /// are rigid-invariant, so either frame gives them). The search scans square rings
    /// around the query's pixel, outwards, each ring within the window that the best
    /// distance so far allows, until no unscanned pixel can lie in that window.
    pub fn nearest_squared_below(
        &self,
        query: &Point3<f32>,
        query_camera: &Point3<f64>,
        points: &[Point3<f32>],
        bound_squared: f64,
    ) -> Result<f64, f64> {
        let q = query.cast::<f64>();
        let dist = |j: u32| (points[j as usize].cast::<f64>() - q).norm_squared();
        let mut best = bound_squared;
        if let Some(o) = self.origin {
            best = best.min(dist(o));
        }
        let (x, y, z) = (query_camera.x, query_camera.y, query_camera.z);
        let (u, v) = (self.k.fx * x / z + self.k.cx, self.k.fy * y / z + self.k.cy);
        if !(z > 0.0 && u.is_finite() && v.is_finite()) {
            return Err(best);
        }
        let (w, h) = (self.width as i64, self.height as i64);
        let (cu, cv) = (
            (u.round() as i64).clamp(0, w - 1),
            (v.round() as i64).clamp(0, h - 1),
        );
        let at = |c: i64, r: i64| self.index[(r * w + c) as usize];
        let j = at(cu, cv);
        if j != NONE {
            best = best.min(dist(j));
        }
        // Half-widths of the window that holds every point nearer than sqrt(best).
        let window = |best: f64| -> Option<(f64, f64)> {
            let d = best.sqrt() * (1.0 + 1e-6) + 1e-7;
            if !d.is_finite() || z - d <= 1e-3 * z {
                return None;
            }
            let reach = d / (z * (z - d));
            Some((
                self.k.fx * reach * (x * x + z * z).sqrt() + PIXEL_MARGIN,
                self.k.fy * reach * (y * y + z * z).sqrt() + PIXEL_MARGIN,
            ))
        };
        for ring in 1i64.. {
            let Some((du, dv)) = window(best) else {
                return Err(best);
            };
            let outside =
                u + du < 0.0 || u - du > (w - 1) as f64 || v + dv < 0.0 || v - dv > (h - 1) as f64;
            let rings_needed = (du + (u - cu as f64).abs()).max(dv + (v - cv as f64).abs());
            if outside || ring as f64 > rings_needed {
                return Ok(best);
            }
            // Past the last ring, or so far from it that shrinking cannot get there.
            if ring > MAX_RING || rings_needed > 2.0 * MAX_RING as f64 {
                return Err(best);
            }
            let inside = |c: i64, r: i64| {
                (0..w).contains(&c)
                    && (0..h).contains(&r)
                    && (c as f64 - u).abs() <= du
                    && (r as f64 - v).abs() <= dv
            };
            let mut visit = |c: i64, r: i64| {
                if inside(c, r) {
                    let j = at(c, r);
                    if j != NONE {
                        best = best.min(dist(j));
                    }
                }
            };
            for c in cu - ring..=cu + ring {
                visit(c, cv - ring);
                visit(c, cv + ring);
            }
            for r in cv - ring + 1..cv + ring {
                visit(cu - ring, r);
                visit(cu + ring, r);
            }
        }
        unreachable!("the ring loop returns")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::geometry::backproject::backproject_dense;
    use rgbd::image::DepthImage;

    #[test]
    fn window_searches_equal_brute_force_or_defer() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let k = Intrinsics::PRIMESENSE_640X480.resized(32, 24);
        let mut depth = DepthImage::zeros(32, 24);
        for (i, d) in depth.data.iter_mut().enumerate() {
            // A slanted wall with a step, and some holes.
            *d = if i % 11 == 0 {
                0.0
            } else {
                1.5 + 0.02 * (i % 32) as f32 + if i % 32 > 20 { 0.4 } else { 0.0 }
            };
        }
        let dense = backproject_dense(&depth, &k);
        let grid = ImageGrid::new(&dense, &k, |i| i as u32).unwrap();
        let (mut answered, mut deferred) = (0, 0);
        for _ in 0..3000 {
            let pixel = &dense[rng.random_range(0..dense.len())];
            let offset = rng.random_range(0.0..0.08f32);
            let q = Point3::new(
                pixel.x + rng.random_range(-offset..=offset),
                pixel.y + rng.random_range(-offset..=offset),
                pixel.z + rng.random_range(-offset..=offset),
            );
            let truth = dense
                .iter()
                .map(|p| (p.cast::<f64>() - q.cast::<f64>()).norm_squared())
                .fold(f64::INFINITY, f64::min);
            let bound = if rng.random_bool(0.5) {
                truth * 4.0 + 1e-4
            } else {
                f64::INFINITY
            };
            match grid.nearest_squared_below(&q, &q.cast(), &dense, bound) {
                Ok(found) => {
                    assert_eq!(found, truth.min(bound), "query {q:?}");
                    answered += 1;
                }
                Err(tighter) => {
                    // A bound handed on is still a bound, and no looser.
                    assert!(tighter >= truth && tighter <= bound, "{tighter} vs {truth}");
                    deferred += 1;
                }
            }
        }
        // The test must exercise both answers.
        assert!(
            answered > 1500 && deferred > 20,
            "{answered} answered, {deferred} deferred"
        );
    }
}
