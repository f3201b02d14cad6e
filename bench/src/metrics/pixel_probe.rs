//! A query's distance to a dense cloud from the few pixels around its projection.
//!
//! A dense cloud (`rgbd::geometry::backproject::backproject_dense`) puts pixel (u, v)'s
//! point on the ray through (u, v), so the points near a query lie near the query's own
//! projection. The points of the [`PixelProbe::RADIUS`] rings of pixels around it give
//! an upper bound on the query's nearest-neighbour distance, usually close to it; and
//! when every point within that bound must project inside those rings, the bound is the
//! distance itself.
//!
//! The window: if every point within distance `d` of a query `q` (camera frame,
//! `q.z > d`) is `q + e` with `|e| <= d`, its projection moves from `q`'s by at most
//! `fx * d * sqrt(q.x² + q.z²) / (q.z (q.z - d))` pixels in u (Cauchy-Schwarz on the
//! numerator of `(q.x + e.x) / (q.z + e.z) - q.x / q.z`, the smallest depth in the
//! denominator), and likewise in v; widened a little for rounding. Zero-depth pixels
//! all sit at the camera centre, off every ray, and are one candidate of their own.
//!
//! The image only chooses candidates: distances are computed from the caller's point
//! list (the cloud moved as the caller needs it), as the k-d tree computes them.

use nalgebra::Point3;

/// Slack, in pixels, for a point's projection differing from its pixel by rounding
/// (back-projection and moves store f32 coordinates: about 1e-5 px here).
const PIXEL_MARGIN: f64 = 1e-3;

/// Marks a zero-depth pixel.
const NONE: u32 = u32::MAX;

/// A dense cloud's pixels, for bounds on distances to it.
pub struct PixelProbe {
    k: rgbd::Intrinsics,
    width: i64,
    height: i64,
    /// Per pixel (row-major), the index of its point in the searched list, or [`NONE`]
    /// for a zero-depth pixel.
    index: Vec<u32>,
    /// The list index of the camera centre, where the zero-depth pixels lie.
    origin: Option<u32>,
}

impl PixelProbe {
    /// Rings of pixels around the projection that are looked at.
    pub const RADIUS: i64 = 1;

    /// The probe of a row-major image with intrinsics `k` whose pixel `i` is point
    /// `index_of(i)` of the searched lists, a zero-depth pixel where `on_ray(i)` is
    /// false.
    pub fn new(
        k: &rgbd::Intrinsics,
        index_of: impl Fn(usize) -> u32,
        on_ray: impl Fn(usize) -> bool,
    ) -> PixelProbe {
        let n = k.width as usize * k.height as usize;
        let mut origin = None;
        let index = (0..n)
            .map(|i| {
                if on_ray(i) {
                    index_of(i)
                } else {
                    origin.get_or_insert(index_of(i));
                    NONE
                }
            })
            .collect();
        PixelProbe {
            k: *k,
            width: i64::from(k.width),
            height: i64::from(k.height),
            index,
            origin,
        }
    }

    /// Where the query `camera` (in this image's camera frame) projects; `None`
    /// behind the camera.
    #[inline]
    pub fn locate(&self, camera: &Point3<f64>) -> Option<Spot> {
        let u = self.k.fx * camera.x / camera.z + self.k.cx;
        let v = self.k.fy * camera.y / camera.z + self.k.cy;
        // Behind the camera, on its plane, or not a number.
        if camera.z <= 0.0 || !(u.is_finite() && v.is_finite()) {
            return None;
        }
        // The nearest pixel, clamped to the image (an integer cast, not `round`, which
        // is a library call without SSE4.1; for u < -0.5 both clamp to 0).
        let nearest = |t: f64, len: i64| ((t + 0.5) as i64).clamp(0, len - 1);
        Some(Spot {
            camera: *camera,
            u,
            v,
            cu: nearest(u, self.width),
            cv: nearest(v, self.height),
        })
    }

    /// `min(bound, squared distance from query to the camera centre's point and to
    /// the points of the pixels around spot)`, where `points` are the searched points,
    /// placed as the query is.
    #[inline]
    pub fn bound_squared(
        &self,
        spot: Option<&Spot>,
        query: &Point3<f32>,
        points: &[Point3<f32>],
        bound: f64,
    ) -> f64 {
        let q = query.cast::<f64>();
        let mut best = bound;
        let mut look = |j: u32| {
            let d = (points[j as usize].cast::<f64>() - q).norm_squared();
            if d < best {
                best = d;
            }
        };
        if let Some(o) = self.origin {
            look(o);
        }
        if let Some(s) = spot {
            let rows = (s.cv - Self::RADIUS).max(0)..=(s.cv + Self::RADIUS).min(self.height - 1);
            let cols = (s.cu - Self::RADIUS).max(0)..=(s.cu + Self::RADIUS).min(self.width - 1);
            for r in rows {
                for c in cols.clone() {
                    let j = self.index[(r * self.width + c) as usize];
                    if j != NONE {
                        look(j);
                    }
                }
            }
        }
        best
    }

    /// True when every point of the cloud nearer than `sqrt(squared)` to the query
    /// at `spot` lies in the pixels that [`Self::bound_squared`] looks at, so that its
    /// value is the distance itself.
    #[inline]
    pub fn covers(&self, spot: Option<&Spot>, squared: f64) -> bool {
        let Some(s) = spot else {
            return false;
        };
        let (x, y, z) = (s.camera.x, s.camera.y, s.camera.z);
        let d = squared.sqrt() * (1.0 + 1e-6) + 1e-7;
        if !d.is_finite() || z - d <= 1e-3 * z {
            return false;
        }
        let reach = d / (z * (z - d));
        let du = self.k.fx * reach * (x * x + z * z).sqrt() + PIXEL_MARGIN;
        let dv = self.k.fy * reach * (y * y + z * z).sqrt() + PIXEL_MARGIN;
        // Every pixel c of the image with |c - t| <= half must be within RADIUS of
        // the nearest pixel n: the window misses the image, or each of its ends is
        // past the looked-at rings' or the image's ends.
        let inside = |t: f64, half: f64, n: i64, len: i64| {
            let (low, high) = (t - half, t + half);
            let last = (len - 1) as f64;
            high < 0.0
                || low > last
                || ((low > (n - Self::RADIUS - 1) as f64 || n - Self::RADIUS <= 0)
                    && (high < (n + Self::RADIUS + 1) as f64 || n + Self::RADIUS >= len - 1))
        };
        inside(s.u, du, s.cu, self.width) && inside(s.v, dv, s.cv, self.height)
    }
}

/// Where a query projects in a [`PixelProbe`]'s image.
pub struct Spot {
    camera: Point3<f64>,
    u: f64,
    v: f64,
    cu: i64,
    cv: i64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rgbd::geometry::backproject::backproject_dense;
    use rgbd::image::DepthImage;

    #[test]
    fn bounds_hold_and_covered_bounds_are_the_distance() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(32, 24);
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
        let probe = PixelProbe::new(&k, |i| i as u32, |i| dense[i].z > 0.0);
        let (mut covered, mut not_covered) = (0, 0);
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
            let spot = probe.locate(&q.cast());
            let found = probe.bound_squared(spot.as_ref(), &q, &dense, bound);
            assert!(found >= truth && found <= bound, "{found} vs {truth}");
            if probe.covers(spot.as_ref(), found) {
                assert_eq!(found, truth, "query {q:?}");
                covered += 1;
            } else {
                not_covered += 1;
            }
        }
        // The test must exercise both answers.
        assert!(
            covered > 1000 && not_covered > 100,
            "{covered} covered, {not_covered} not"
        );
        let behind = Point3::new(0.0, 0.0, -1.0);
        assert!(probe.locate(&behind).is_none());
        assert!(!probe.covers(None, 0.01));
    }
}
