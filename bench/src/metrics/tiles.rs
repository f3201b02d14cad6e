//! Exact nearest-neighbour searches in clouds grouped by tiles of their depth images.
//!
//! Neighbouring pixels of a depth image are mostly neighbours in space, so an image cut
//! into tiles of [`TILE_SIDE`]² pixels, and the tiles into blocks of [`BLOCK_TILES`]²
//! tiles, is a three-level bounding-volume hierarchy for free: each block and tile keeps
//! its points' bounding box, and a tile its points, contiguous and in
//! structure-of-arrays order (which the compiler vectorises). Queries are searched a
//! batch at a time, a batch being one tile of the query image, so its queries are
//! neighbours too. Per batch, the target tiles within reach of the batch's box (through
//! their blocks' boxes) are ordered once by that box distance, a lower bound for every
//! query of the batch; each query scans them in that order, skips a tile whose own box
//! is no nearer than its best distance so far, and stops at the first tile whose batch
//! bound is no nearer either. When many tiles are within reach, a few of the nearest
//! are scanned for the whole batch first, so that the batch's worst distance, which
//! limits the tiles worth ordering, is tight.
//!
//! A query far from every point (a poor estimate's cloud) costs a few dozen box tests
//! and a few tiles here, where a k-d tree visits many leaves.
//!
//! Distances are computed in f64 from the caller's f32 points, as the k-d tree computes
//! them, so the results are the same.

use nalgebra::Point3;
use rayon::prelude::*;

/// Pixels on a side of a target tile, and of a batch of queries.
pub const TILE_SIDE: usize = 4;

/// Tiles on a side of a block.
pub const BLOCK_TILES: usize = 4;

/// Tiles scanned for the whole batch before the others are ordered, when more than
/// [`PROBE_ABOVE`] tiles are within reach of the batch's bounds.
const PROBE_TILES: usize = 4;
const PROBE_ABOVE: usize = 48;

/// Indices into a point list, grouped by tiles of an image and the tiles by blocks:
/// tile `g` is `indices[starts[g]..starts[g + 1]]`, block `b` is tiles
/// `blocks[b]..blocks[b + 1]`. Each index is in exactly one tile; no tile is empty.
#[derive(Clone, Debug)]
pub struct Tiling {
    indices: Vec<u32>,
    starts: Vec<u32>,
    blocks: Vec<u32>,
}

impl Tiling {
    /// The tiles of a row-major `width x height` image whose pixel `i` is point
    /// `index_of(i)` of a list of `len` points (the distinct points of a dense cloud:
    /// several pixels may share one). A point goes to the tile of its first pixel; the
    /// points of pixels where `on_ray(i)` is false (zero depth: all at the camera
    /// centre, far from their pixels' neighbours) form a tile and block of their own.
    pub fn of_image(
        width: usize,
        height: usize,
        len: usize,
        index_of: impl Fn(usize) -> u32,
        on_ray: impl Fn(usize) -> bool,
    ) -> Tiling {
        let mut seen = vec![false; len];
        let mut tiling = Tiling {
            indices: Vec::with_capacity(len),
            starts: vec![0],
            blocks: vec![0],
        };
        let mut off_ray = Vec::new();
        let block_side = TILE_SIDE * BLOCK_TILES;
        for block_row in (0..height).step_by(block_side) {
            for block_col in (0..width).step_by(block_side) {
                for tile_row in (block_row..(block_row + block_side).min(height)).step_by(TILE_SIDE)
                {
                    for tile_col in
                        (block_col..(block_col + block_side).min(width)).step_by(TILE_SIDE)
                    {
                        for row in tile_row..(tile_row + TILE_SIDE).min(height) {
                            for col in tile_col..(tile_col + TILE_SIDE).min(width) {
                                let pixel = row * width + col;
                                let j = index_of(pixel);
                                if std::mem::replace(&mut seen[j as usize], true) {
                                    continue;
                                }
                                if on_ray(pixel) {
                                    tiling.indices.push(j);
                                } else {
                                    off_ray.push(j);
                                }
                            }
                        }
                        tiling.close_tile();
                    }
                }
                tiling.close_block();
            }
        }
        tiling.indices.extend(off_ray);
        tiling.close_tile();
        tiling.close_block();
        debug_assert!(seen.iter().all(|&s| s), "every point has a pixel");
        tiling
    }

    fn close_tile(&mut self) {
        let end = self.indices.len() as u32;
        if *self.starts.last().expect("starts begin with 0") != end {
            self.starts.push(end);
        }
    }

    fn close_block(&mut self) {
        let end = (self.starts.len() - 1) as u32;
        if *self.blocks.last().expect("blocks begin with 0") != end {
            self.blocks.push(end);
        }
    }

    fn tiles(&self) -> impl Iterator<Item = &[u32]> + '_ {
        self.starts
            .windows(2)
            .map(|w| &self.indices[w[0] as usize..w[1] as usize])
    }
}

/// Target points grouped by tiles and blocks, for [`TiledCloud::nearest_squared_below`].
pub struct TiledCloud {
    /// Per tile, its points' bounding box.
    lo: Vec<[f64; 3]>,
    hi: Vec<[f64; 3]>,
    /// Per tile and one past the last, where its points start in `x`, `y`, `z`.
    starts: Vec<u32>,
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    /// Per block, its tiles' bounding box, and one past the last, its first tile.
    block_lo: Vec<[f64; 3]>,
    block_hi: Vec<[f64; 3]>,
    blocks: Vec<u32>,
}

impl TiledCloud {
    /// The points of every part, each part a point list and its tiling.
    pub fn new(parts: &[(&[Point3<f32>], &Tiling)]) -> TiledCloud {
        let len = parts.iter().map(|(_, t)| t.indices.len()).sum();
        let mut cloud = TiledCloud {
            lo: Vec::new(),
            hi: Vec::new(),
            starts: vec![0],
            x: Vec::with_capacity(len),
            y: Vec::with_capacity(len),
            z: Vec::with_capacity(len),
            block_lo: Vec::new(),
            block_hi: Vec::new(),
            blocks: vec![0],
        };
        for (points, tiling) in parts {
            let first_tile = cloud.lo.len() as u32;
            for tile in tiling.tiles() {
                let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
                for &j in tile {
                    let p = points[j as usize].cast::<f64>();
                    grow(&mut lo, &mut hi, &[p.x, p.y, p.z]);
                    cloud.x.push(p.x);
                    cloud.y.push(p.y);
                    cloud.z.push(p.z);
                }
                cloud.lo.push(lo);
                cloud.hi.push(hi);
                cloud.starts.push(cloud.x.len() as u32);
            }
            for w in tiling.blocks.windows(2) {
                let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
                for t in (first_tile + w[0])..(first_tile + w[1]) {
                    grow(&mut lo, &mut hi, &cloud.lo[t as usize]);
                    grow(&mut lo, &mut hi, &cloud.hi[t as usize]);
                }
                cloud.block_lo.push(lo);
                cloud.block_hi.push(hi);
                cloud.blocks.push(first_tile + w[1]);
            }
        }
        cloud
    }

    /// Per query, `min(bounds[i], squared distance from queries[i] to the nearest
    /// point)`, searched by the tiles of `batches` (a tiling of the queries), in
    /// parallel; the result does not depend on the batches. A query whose `settled[i]`
    /// is true already has its distance as its bound and is not searched.
    pub fn nearest_squared_below(
        &self,
        queries: &[Point3<f32>],
        batches: &Tiling,
        bounds: &[f64],
        settled: &[bool],
    ) -> Vec<f64> {
        assert!(
            queries.len() == bounds.len() && bounds.len() == settled.len(),
            "one bound per query"
        );
        let groups: Vec<&[u32]> = batches.tiles().collect();
        let found: Vec<Vec<(u32, f64)>> = groups
            .par_iter()
            .map(|group| self.batch(queries, group, bounds, settled))
            .collect();
        let mut out = bounds.to_vec();
        for (i, d) in found.into_iter().flatten() {
            out[i as usize] = d;
        }
        out
    }

    /// The searched queries of one batch and their results.
    fn batch(
        &self,
        queries: &[Point3<f32>],
        group: &[u32],
        bounds: &[f64],
        settled: &[bool],
    ) -> Vec<(u32, f64)> {
        let open: Vec<u32> = group
            .iter()
            .copied()
            .filter(|&i| !settled[i as usize] && bounds[i as usize] > 0.0)
            .collect();
        if open.is_empty() {
            return Vec::new();
        }
        let qs: Vec<[f64; 3]> = open
            .iter()
            .map(|&i| {
                let q = queries[i as usize].cast::<f64>();
                [q.x, q.y, q.z]
            })
            .collect();
        let mut best: Vec<f64> = open.iter().map(|&i| bounds[i as usize]).collect();
        let reach = best.iter().copied().fold(0.0, larger);
        let (mut qlo, mut qhi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for q in &qs {
            grow(&mut qlo, &mut qhi, q);
        }
        let mut order: Vec<(f64, u32)> = Vec::new();
        for b in 0..self.block_lo.len() {
            if box_to_box_squared(&qlo, &qhi, &self.block_lo[b], &self.block_hi[b]) >= reach {
                continue;
            }
            for t in self.blocks[b]..self.blocks[b + 1] {
                let i = t as usize;
                let d = box_to_box_squared(&qlo, &qhi, &self.lo[i], &self.hi[i]);
                if d < reach {
                    order.push((d, t));
                }
            }
        }
        if order.len() > PROBE_ABOVE {
            #[cfg(test)]
            tests::PROBED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            order.select_nth_unstable_by(PROBE_TILES - 1, |a, b| a.0.total_cmp(&b.0));
            for &(_, t) in &order[..PROBE_TILES] {
                for (q, b) in qs.iter().zip(best.iter_mut()) {
                    *b = self.scan(t as usize, q, *b);
                }
            }
            let reach = best.iter().copied().fold(0.0, larger);
            order.retain(|&(d, _)| d < reach);
        }
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        // The ordered tiles' boxes, side by side.
        let boxes: Vec<(f64, [f64; 3], [f64; 3], u32)> = order
            .iter()
            .map(|&(d, t)| (d, self.lo[t as usize], self.hi[t as usize], t))
            .collect();
        for (q, b) in qs.iter().zip(best.iter_mut()) {
            for (d, lo, hi, t) in &boxes {
                if *d >= *b {
                    break;
                }
                if point_to_box_squared(q, lo, hi) < *b {
                    *b = self.scan(*t as usize, q, *b);
                }
            }
        }
        open.into_iter().zip(best).collect()
    }

    /// `min(best, squared distance from q to tile t's points)`.
    #[inline(always)]
    fn scan(&self, t: usize, q: &[f64; 3], best: f64) -> f64 {
        let range = self.starts[t] as usize..self.starts[t + 1] as usize;
        let (x, y, z) = (
            &self.x[range.clone()],
            &self.y[range.clone()],
            &self.z[range],
        );
        x.iter()
            .zip(y)
            .zip(z)
            .map(|((x, y), z)| {
                let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
                dx * dx + dy * dy + dz * dz
            })
            .fold(best, smaller)
    }
}

fn grow(lo: &mut [f64; 3], hi: &mut [f64; 3], p: &[f64; 3]) {
    for a in 0..3 {
        lo[a] = if p[a] < lo[a] { p[a] } else { lo[a] };
        hi[a] = larger(hi[a], p[a]);
    }
}

/// The smaller of two numbers, neither NaN.
#[inline(always)]
fn smaller(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// The larger of two numbers, neither NaN (one instruction, where `f64::max` also
/// orders NaNs).
#[inline(always)]
pub(super) fn larger(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

#[inline(always)]
fn point_to_box_squared(q: &[f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let d = |a: usize| {
        let d = larger(larger(lo[a] - q[a], q[a] - hi[a]), 0.0);
        d * d
    };
    d(0) + d(1) + d(2)
}

#[inline(always)]
fn box_to_box_squared(alo: &[f64; 3], ahi: &[f64; 3], blo: &[f64; 3], bhi: &[f64; 3]) -> f64 {
    let d = |a: usize| {
        let d = larger(larger(blo[a] - ahi[a], alo[a] - bhi[a]), 0.0);
        d * d
    };
    d(0) + d(1) + d(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Batches that scanned their nearest tiles first.
    pub(super) static PROBED: std::sync::atomic::AtomicUsize =
        std::sync::atomic::AtomicUsize::new(0);

    #[test]
    fn tiled_searches_equal_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // A 70 x 41 "image" (tiles and blocks cut at its edges): a bumpy sheet with holes (all at
        // the origin, one point), and a second part of scattered points.
        let (w, h) = (70, 41);
        let sheet: Vec<Point3<f32>> = (0..w * h)
            .map(|i| {
                let (c, r) = ((i % w) as f32, (i / w) as f32);
                if i % 9 == 4 {
                    Point3::origin()
                } else {
                    Point3::new(0.02 * c, 0.02 * r, 2.0 + 0.1 * (c * 0.3).sin())
                }
            })
            .collect();
        // Distinct points, as callers index them.
        let first_hole = sheet.iter().position(|p| p.z == 0.0).unwrap();
        let distinct: Vec<Point3<f32>> = sheet
            .iter()
            .enumerate()
            .filter(|&(i, p)| p.z > 0.0 || i == first_hole)
            .map(|(_, p)| *p)
            .collect();
        let index_of = |i: usize| {
            let j = if sheet[i].z > 0.0 { i } else { first_hole };
            (0..j)
                .filter(|&k| sheet[k].z > 0.0 || k == first_hole)
                .count() as u32
        };
        let sheet_tiles = Tiling::of_image(w, h, distinct.len(), index_of, |i| sheet[i].z > 0.0);
        let scattered: Vec<Point3<f32>> = (0..50)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..2.0),
                    rng.random_range(-1.0..2.0),
                    rng.random_range(0.0..4.0),
                )
            })
            .collect();
        let scattered_tiles = Tiling::of_image(10, 5, 50, |i| i as u32, |_| true);
        let cloud = TiledCloud::new(&[(&distinct, &sheet_tiles), (&scattered, &scattered_tiles)]);
        let targets: Vec<Point3<f64>> = distinct
            .iter()
            .chain(&scattered)
            .map(|p| p.cast())
            .collect();

        // Queries: the sheet moved near and far (a 16 x 16 image, so batches differ from
        // the targets' tiles), with bounds loose, tight and infinite.
        let (qw, qh) = (16, 16);
        let queries: Vec<Point3<f32>> = (0..qw * qh)
            .map(|i| {
                let spread = if i < 128 { 0.02 } else { 1.5 };
                Point3::new(
                    rng.random_range(-0.2..1.2) + rng.random_range(-spread..spread),
                    rng.random_range(-0.2..0.8),
                    2.0 + rng.random_range(-spread..spread),
                )
            })
            .collect();
        let truth: Vec<f64> = queries
            .iter()
            .map(|q| {
                targets
                    .iter()
                    .map(|p| (p - q.cast::<f64>()).norm_squared())
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let bounds: Vec<f64> = truth
            .iter()
            .enumerate()
            .map(|(i, &t)| match i % 3 {
                0 => f64::INFINITY,
                1 => 4.0 * t + 1e-3,
                _ => 0.5 * t,
            })
            .collect();
        let batches = Tiling::of_image(qw, qh, queries.len(), |i| i as u32, |_| true);
        // Some queries settled already: their bounds come back untouched.
        let settled: Vec<bool> = (0..queries.len()).map(|i| i % 7 == 3).collect();
        let found = cloud.nearest_squared_below(&queries, &batches, &bounds, &settled);
        for i in 0..queries.len() {
            let expected = if settled[i] {
                bounds[i]
            } else {
                truth[i].min(bounds[i])
            };
            assert_eq!(found[i], expected, "query {i}");
        }
        // The fixture reaches both kinds of query, both kinds of bound, and batches
        // with many tiles in reach.
        assert!(truth[..128].iter().any(|&t| t < 1e-3) && truth[128..].iter().any(|&t| t > 0.1));
        assert!((0..queries.len()).any(|i| bounds[i] < truth[i]));
        assert!(PROBED.load(std::sync::atomic::Ordering::Relaxed) > 0);
    }

    #[test]
    fn a_point_shared_by_many_pixels_is_indexed_once() {
        // Four pixels, the last three on one point (zero depth).
        let tiling = Tiling::of_image(2, 2, 2, |i| (i > 0) as u32, |i| i == 0);
        let groups: Vec<&[u32]> = tiling.tiles().collect();
        assert_eq!(groups, vec![&[0u32][..], &[1u32][..]]);
    }
}
