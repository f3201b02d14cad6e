//! Voxel grids: the one cell assignment behind every down-sampling of the toolkit,
//! Open3D's `VoxelDownSample` (classic clouds, overlap) and KPConv's grid subsampling
//! (the learned model's point pyramid). They differ only in where the grid starts
//! ([`GridOrigin`]); cells are ordered by (z, y, x) index and a cell's points are summed
//! in input order, so every output is deterministic and independent of hashing.

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use crate::cloud::PointCloud;

/// Where a grid's first cell starts, relative to the points' minimum bound `lo`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridOrigin {
    /// `lo - cell / 2`: Open3D's `VoxelDownSample`.
    HalfCellBelowMin,
    /// `floor(lo / cell) * cell`, per axis: KPConv's `grid_subsampling`.
    CellMultipleBelowMin,
}

/// A cell index, `(z, y, x)`, so that the derived order is the output order.
pub type Cell = (i64, i64, i64);

/// An axis-aligned grid of cubic cells of edge `cell_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelGrid {
    /// Corner of cell (0, 0, 0), metres.
    pub origin: Vector3<f64>,
    /// Cell edge, metres.
    pub cell_m: f64,
}

impl VoxelGrid {
    /// The grid of `cell_m` cells anchored for `points` by `origin`; `None` when there
    /// are no points.
    ///
    /// # Panics
    /// When `cell_m` is not a positive finite number (a caller's configuration bug).
    pub fn fit(points: &[Point3<f32>], cell_m: f64, origin: GridOrigin) -> Option<VoxelGrid> {
        assert!(
            cell_m > 0.0 && cell_m.is_finite(),
            "voxel size must be positive, got {cell_m}"
        );
        let first = points.first()?;
        let lo = points
            .iter()
            .fold(*first, |lo, p| lo.inf(p))
            .coords
            .cast::<f64>();
        let origin = match origin {
            GridOrigin::HalfCellBelowMin => lo - Vector3::repeat(0.5 * cell_m),
            GridOrigin::CellMultipleBelowMin => lo.map(|c| (c / cell_m).floor() * cell_m),
        };
        Some(VoxelGrid { origin, cell_m })
    }

    /// The cell holding `p`: `floor((p - origin) / cell_m)` per axis.
    pub fn cell(&self, p: &Point3<f32>) -> Cell {
        let q = (p.coords.cast::<f64>() - self.origin) / self.cell_m;
        (q.z.floor() as i64, q.y.floor() as i64, q.x.floor() as i64)
    }

    /// Every point's occupied-cell rank (cells ranked in (z, y, x) order), and the
    /// number of occupied cells.
    pub fn assign(&self, points: &[Point3<f32>]) -> (Vec<u32>, usize) {
        let mut slots: FxHashMap<Cell, u32> = FxHashMap::default();
        let mut cells: Vec<Cell> = Vec::new();
        let slot_of: Vec<u32> = points
            .iter()
            .map(|p| {
                let c = self.cell(p);
                *slots.entry(c).or_insert_with(|| {
                    cells.push(c);
                    (cells.len() - 1) as u32
                })
            })
            .collect();
        let mut order: Vec<u32> = (0..cells.len() as u32).collect();
        order.sort_unstable_by_key(|&s| cells[s as usize]);
        let mut rank = vec![0u32; cells.len()];
        for (r, &s) in order.iter().enumerate() {
            rank[s as usize] = r as u32;
        }
        (
            slot_of.into_iter().map(|s| rank[s as usize]).collect(),
            cells.len(),
        )
    }
}

/// One centroid (computed in double precision) per occupied cell of the `cell_m` grid
/// anchored by `origin`, in cell order.
pub fn voxel_centroids(
    points: &[Point3<f32>],
    cell_m: f64,
    origin: GridOrigin,
) -> Vec<Point3<f32>> {
    let Some(grid) = VoxelGrid::fit(points, cell_m, origin) else {
        return Vec::new();
    };
    let (cell_of, cells) = grid.assign(points);
    let mut acc = vec![(Vector3::<f64>::zeros(), 0u32); cells];
    for (p, &c) in points.iter().zip(&cell_of) {
        acc[c as usize].0 += p.coords.cast::<f64>();
        acc[c as usize].1 += 1;
    }
    acc.into_iter()
        .map(|(sum, n)| Point3::from((sum / f64::from(n)).cast::<f32>()))
        .collect()
}

/// Down-samples `cloud` to one point per occupied voxel of edge `voxel_m`: the
/// centroid of its points (normals are averaged and renormalised, colours averaged),
/// on Open3D's grid ([`GridOrigin::HalfCellBelowMin`]).
///
/// # Panics
/// When `voxel_m` is not positive.
pub fn voxel_downsample(cloud: &PointCloud, voxel_m: f64) -> PointCloud {
    let Some(grid) = VoxelGrid::fit(&cloud.positions, voxel_m, GridOrigin::HalfCellBelowMin) else {
        return PointCloud::default();
    };
    let (cell_of, cells) = grid.assign(&cloud.positions);
    let mut acc = vec![Accumulator::default(); cells];
    for (i, (p, &c)) in cloud.positions.iter().zip(&cell_of).enumerate() {
        let a = &mut acc[c as usize];
        a.count += 1;
        a.position += p.coords.cast::<f64>();
        if let Some(ns) = &cloud.normals {
            a.normal += ns[i];
        }
        if let Some(cs) = &cloud.colors {
            for (s, c) in a.color.iter_mut().zip(cs[i]) {
                *s += u64::from(c);
            }
        }
    }
    let mut out = PointCloud {
        positions: Vec::with_capacity(cells),
        normals: cloud.normals.as_ref().map(|_| Vec::with_capacity(cells)),
        colors: cloud.colors.as_ref().map(|_| Vec::with_capacity(cells)),
    };
    for a in &acc {
        let n = f64::from(a.count);
        out.positions
            .push(Point3::from((a.position / n).cast::<f32>()));
        if let Some(dst) = out.normals.as_mut() {
            dst.push(a.normal.try_normalize(1e-12).unwrap_or(a.normal));
        }
        if let Some(dst) = out.colors.as_mut() {
            dst.push(a.color.map(|c| (c as f64 / n).round() as u8));
        }
    }
    out
}

#[derive(Clone, Default)]
struct Accumulator {
    count: u32,
    position: Vector3<f64>,
    normal: Vector3<f32>,
    color: [u64; 3],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroid_per_voxel() {
        let pts = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.02, 0.0, 0.0),
            Point3::new(0.5, 0.5, 0.5),
            Point3::new(0.51, 0.5, 0.5),
            Point3::new(0.52, 0.5, 0.5),
        ];
        let out = voxel_downsample(&PointCloud::from_positions(pts), 0.1);
        assert_eq!(out.len(), 2);
        assert!((out.positions[0] - Point3::new(0.01, 0.0, 0.0)).norm() < 1e-6);
        assert!((out.positions[1] - Point3::new(0.51, 0.5, 0.5)).norm() < 1e-6);
    }

    #[test]
    fn grid_origin_is_half_a_voxel_below_the_minimum() {
        // With origin = min - 0.5 voxel, points at min and min + 0.49 voxel share a voxel,
        // and min + 0.51 voxel starts the next one.
        let pts = vec![
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.049, 0.0, 0.0),
            Point3::new(1.051, 0.0, 0.0),
        ];
        let out = voxel_downsample(&PointCloud::from_positions(pts), 0.1);
        assert_eq!(out.len(), 2);
    }

    #[test]
    fn kpconv_grid_starts_at_a_multiple_of_the_cell() {
        let pts = [
            Point3::new(0.01f32, 0.01, 0.01),
            Point3::new(0.03, 0.01, 0.01),
            Point3::new(0.07, 0.01, 0.01),
        ];
        // Origin floor(0.01 / 0.05) * 0.05 = 0: cells [0, 0.05) and [0.05, 0.1).
        let out = voxel_centroids(&pts, 0.05, GridOrigin::CellMultipleBelowMin);
        assert_eq!(out.len(), 2);
        assert!((out[0].x - 0.02).abs() < 1e-6 && (out[1].x - 0.07).abs() < 1e-6);
        // Open3D's grid starts at 0.01 - 0.025 = -0.015: cells [-0.015, 0.035) and
        // [0.035, 0.085), so a point at 0.04 joins the first cell on one grid and the
        // second on the other.
        let pts = [pts[0], Point3::new(0.04, 0.01, 0.01), pts[2]];
        let kpconv = voxel_centroids(&pts, 0.05, GridOrigin::CellMultipleBelowMin);
        let open3d = voxel_centroids(&pts, 0.05, GridOrigin::HalfCellBelowMin);
        assert!((kpconv[0].x - 0.025).abs() < 1e-6 && (kpconv[1].x - 0.07).abs() < 1e-6);
        assert!((open3d[0].x - 0.01).abs() < 1e-6 && (open3d[1].x - 0.055).abs() < 1e-6);
    }

    /// Against brute force: each output point is the mean of the input points whose
    /// `floor((p - origin) / cell)` is its cell, cells in (z, y, x) order, on both grids.
    /// A point on a cell boundary falls where Open3D's division puts it: with 2.5 cm
    /// cells from 0, x = 6.25 cm is (6.25 + 1.25) / 2.5 = 2.9999999999999996 cells in, so
    /// cell 2, while multiplying by the inverse cell (40) gives exactly 3.
    #[test]
    fn a_boundary_point_falls_where_division_puts_it() {
        let (cell, x) = (0.025, 0.0625f32);
        let pts = [Point3::origin(), Point3::new(x, 0.0, 0.0)];
        let grid = VoxelGrid::fit(&pts, cell, GridOrigin::HalfCellBelowMin).unwrap();
        assert_eq!(grid.cell(&pts[1]), (0, 0, 2));
        let by_inverse = ((f64::from(x) - grid.origin.x) * (1.0 / cell)).floor();
        assert_eq!(by_inverse, 3.0, "the fixture separates the two formulas");
        assert_eq!(
            voxel_centroids(&pts, cell, GridOrigin::HalfCellBelowMin).len(),
            2
        );
    }

    #[test]
    fn centroids_equal_a_brute_force_grouping() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let pts: Vec<Point3<f32>> = (0..2000)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0f32),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(0.3..2.0),
                )
            })
            .collect();
        for origin in [
            GridOrigin::HalfCellBelowMin,
            GridOrigin::CellMultipleBelowMin,
        ] {
            let cell = 0.13;
            // The grouping is written out here, not taken from the grid under test.
            let lo = pts
                .iter()
                .fold(pts[0], |lo, p| lo.inf(p))
                .coords
                .cast::<f64>();
            let start = match origin {
                GridOrigin::HalfCellBelowMin => lo.map(|c| c - cell / 2.0),
                GridOrigin::CellMultipleBelowMin => lo.map(|c| (c / cell).floor() * cell),
            };
            let index = |p: &Point3<f32>| {
                let i = |a: usize| ((f64::from(p[a]) - start[a]) / cell).floor() as i64;
                (i(2), i(1), i(0))
            };
            let mut groups: std::collections::BTreeMap<Cell, Vec<Point3<f32>>> = Default::default();
            for p in &pts {
                groups.entry(index(p)).or_default().push(*p);
            }
            let out = voxel_centroids(&pts, cell, origin);
            assert_eq!(out.len(), groups.len(), "{origin:?}");
            for (got, (c, members)) in out.iter().zip(&groups) {
                assert!(
                    c.0 >= 0 && c.1 >= 0 && c.2 >= 0,
                    "{origin:?}: cell {c:?} below the origin"
                );
                let mean = members
                    .iter()
                    .fold(Vector3::<f64>::zeros(), |a, p| a + p.coords.cast())
                    / members.len() as f64;
                assert!(
                    (got.coords.cast::<f64>() - mean).norm() < 1e-6,
                    "{origin:?}"
                );
            }
            let plain = voxel_downsample(&PointCloud::from_positions(pts.clone()), cell);
            if origin == GridOrigin::HalfCellBelowMin {
                assert_eq!(plain.positions, out);
            }
        }
    }

    #[test]
    fn colours_are_averaged() {
        let mut cloud = PointCloud::from_positions(vec![Point3::origin(); 2]);
        cloud.colors = Some(vec![[0, 100, 255], [10, 200, 255]]);
        let out = voxel_downsample(&cloud, 0.05);
        assert_eq!(out.colors.unwrap(), vec![[5, 150, 255]]);
    }
}
