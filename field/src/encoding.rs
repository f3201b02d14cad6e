//! Input encodings of the field (METHOD-SOURCES.md §5.1), in tiny-cuda-nn's exact
//! conventions: the multi-resolution hash grid and the one-blob encoding.
//!
//! Hash grid: level `l` has scale `s_l = base * b^l - 1` with `b` the per-level scale,
//! resolution `ceil(s_l) + 1`, and a table of `min(res^3, T)` entries rounded up to a
//! multiple of 8 (`T = 2^log2_table`). A point `x` in [0, 1]^3 sits at `x s_l + 0.5` on
//! the level's grid; its 8 surrounding vertices are indexed densely (`x + y res + z res^2`)
//! while that fits the level's table, otherwise by the spatial hash
//! `x ^ y * 2654435761 ^ z * 805459861`, modulo the table size; features are blended
//! trilinearly.
//!
//! One-blob: per coordinate, `bins` values `CDF((k + 1) / n - x) - CDF(k / n - x)` of the
//! quartic kernel `CDF(u) = clamp(15/16 v (1 - 2/3 v^2 + 1/5 v^4) + 1/2, 0, 1)`, `v = u n`,
//! summed over the periodic images `x - 1, x, x + 1`.
//!
//! [`HashGridSpec`] holds the layout and the direct (reference) computation; the
//! differentiable tensor version is [`HashGrid`].

use burn::module::{Module, Param};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;

/// The spatial hash's primes (tiny-cuda-nn).
const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

/// The layout of a multi-resolution hash grid.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HashGridSpec {
    /// Number of levels (16).
    pub levels: usize,
    /// Features per level (2).
    pub features: usize,
    /// Coarsest resolution (16).
    pub base_resolution: f64,
    /// Growth factor between levels.
    pub per_level_scale: f64,
    /// log2 of the largest table (16 to 19).
    pub log2_table: u32,
}

impl HashGridSpec {
    /// Co-SLAM's grid for a scene of largest extent `extent_m` and SDF voxel `voxel_m`:
    /// finest resolution `int(extent / voxel)`, 16 levels of 2 features from 16.
    pub fn co_slam(extent_m: f64, voxel_m: f64, log2_table: u32) -> Self {
        let finest = (extent_m / voxel_m).floor().max(16.0);
        let levels = 16;
        HashGridSpec {
            levels,
            features: 2,
            base_resolution: 16.0,
            per_level_scale: ((finest / 16.0).log2() / (levels - 1) as f64).exp2(),
            log2_table,
        }
    }

    /// Output width: `levels * features`.
    pub fn output_dim(&self) -> usize {
        self.levels * self.features
    }

    /// `s_l`.
    pub fn level_scale(&self, level: usize) -> f64 {
        (level as f64 * self.per_level_scale.log2()).exp2() * self.base_resolution - 1.0
    }

    /// Vertices per axis of level `level`.
    pub fn level_resolution(&self, level: usize) -> u32 {
        self.level_scale(level).ceil() as u32 + 1
    }

    /// Table entries of level `level`.
    pub fn level_size(&self, level: usize) -> usize {
        let res = u64::from(self.level_resolution(level));
        let dense = res.saturating_mul(res).saturating_mul(res);
        let size = dense.min(1u64 << self.log2_table);
        (size.div_ceil(8) * 8) as usize
    }

    /// First table row of each level, and the total row count.
    pub fn offsets(&self) -> (Vec<usize>, usize) {
        let mut offsets = Vec::with_capacity(self.levels);
        let mut total = 0;
        for l in 0..self.levels {
            offsets.push(total);
            total += self.level_size(l);
        }
        (offsets, total)
    }

    /// Row (within the level) of grid vertex `v` of level `level`.
    pub fn vertex_index(&self, level: usize, v: [u32; 3]) -> usize {
        self.level(level).index(v)
    }

    /// The layout of one level, for repeated lookups.
    fn level(&self, level: usize) -> Level {
        Level {
            res: u64::from(self.level_resolution(level)),
            size: self.level_size(level) as u64,
        }
    }

    /// The 8 (table row, trilinear weight) pairs of point `x` at level `level`.
    pub fn corners(&self, level: usize, x: [f64; 3], offset: usize) -> [(usize, f64); 8] {
        let s = self.level_scale(level);
        let pos = x.map(|c| c * s + 0.5);
        let grid = pos.map(f64::floor);
        let frac: [f64; 3] = std::array::from_fn(|d| pos[d] - grid[d]);
        std::array::from_fn(|corner| {
            let mut w = 1.0;
            let mut v = [0u32; 3];
            for d in 0..3 {
                let bit = (corner >> d) & 1;
                w *= if bit == 1 { frac[d] } else { 1.0 - frac[d] };
                v[d] = (grid[d] as i64 + bit as i64).max(0) as u32;
            }
            (offset + self.vertex_index(level, v), w)
        })
    }

    /// The encoding of `x` by direct computation from a row-major `table` of
    /// `rows x features` values.
    pub fn encode_reference(&self, table: &[f32], x: [f64; 3]) -> Vec<f64> {
        let (offsets, _) = self.offsets();
        let mut out = Vec::with_capacity(self.output_dim());
        for (l, &offset) in offsets.iter().enumerate() {
            let mut f = vec![0.0; self.features];
            for (row, w) in self.corners(l, x, offset) {
                for (k, fk) in f.iter_mut().enumerate() {
                    *fk += w * f64::from(table[row * self.features + k]);
                }
            }
            out.extend(f);
        }
        out
    }
}

/// One level's grid resolution and table size.
#[derive(Clone, Copy)]
struct Level {
    res: u64,
    size: u64,
}

impl Level {
    /// Dense index while the level fits its table, else tiny-cuda-nn's spatial hash.
    fn index(&self, v: [u32; 3]) -> usize {
        let mut stride = 1u64;
        let mut index = 0u64;
        for &c in &v {
            if stride >= self.size {
                break;
            }
            index += u64::from(c) * stride;
            stride *= self.res;
        }
        if self.size < stride {
            let h = v
                .iter()
                .zip(PRIMES)
                .fold(0u32, |h, (&c, p)| h ^ c.wrapping_mul(p));
            index = u64::from(h);
        }
        (index % self.size) as usize
    }
}

/// The quartic kernel's CDF (tiny-cuda-nn's `quartic_cdf`), `u` in bin units.
fn quartic_cdf(v: f64) -> f64 {
    (15.0 / 16.0 * v * (1.0 - 2.0 / 3.0 * v * v + 1.0 / 5.0 * v.powi(4)) + 0.5).clamp(0.0, 1.0)
}

/// The one-blob encoding of one coordinate `x` in [0, 1] with `bins` bins.
pub fn one_blob(x: f64, bins: usize) -> Vec<f64> {
    let n = bins as f64;
    (0..bins)
        .map(|k| {
            [-1.0, 0.0, 1.0]
                .iter()
                .map(|shift| {
                    let x = x + shift;
                    quartic_cdf(((k as f64 + 1.0) / n - x) * n)
                        - quartic_cdf((k as f64 / n - x) * n)
                })
                .sum()
        })
        .collect()
}

/// A hash grid as tensors: the table is a `[rows, features]` parameter, lookups are one
/// `select` over all levels and the trilinear weights are computed in the graph from the
/// positions, so gradients reach both the table and the positions (hence the poses).
/// Vertex indices and cell origins are integer work on the host, outside the graph.
#[derive(Module, Debug)]
pub struct HashGrid {
    /// The layout.
    #[module(skip)]
    pub spec: HashGridSpec,
    /// `[rows, features]` table.
    pub table: Param<Tensor<2>>,
}

impl HashGrid {
    /// A table initialised uniformly in [-1e-4, 1e-4] (tiny-cuda-nn's default) from `seed`.
    pub fn new(spec: HashGridSpec, seed: u64, device: &Device) -> Self {
        use rand::{Rng, SeedableRng};
        let (_, rows) = spec.offsets();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let values: Vec<f32> = (0..rows * spec.features)
            .map(|_| rng.random_range(-1e-4f32..1e-4))
            .collect();
        let table = Tensor::from_data(TensorData::new(values, [rows, spec.features]), device);
        HashGrid {
            spec,
            table: Param::from_tensor(table),
        }
    }

    /// Per point and level: the 8 corner rows (corner bit `d` = axis `d`), their
    /// trilinear weights and, from the host copy `table` (when given), the encoding's
    /// value and its derivative with respect to the point. Computed in f32 on the host.
    fn host_lookup(&self, host: &[f32], table: Option<&[f32]>, slopes: bool) -> HostLookup {
        let n = host.len() / 3;
        let levels = self.spec.levels;
        let f = self.spec.features;
        let (offsets, _) = self.spec.offsets();
        let layout: Vec<Level> = (0..levels).map(|l| self.spec.level(l)).collect();
        let scales: Vec<f32> = (0..levels)
            .map(|l| self.spec.level_scale(l) as f32)
            .collect();
        let width = levels * f;
        let mut out = HostLookup {
            rows: vec![0i64; n * levels * 8],
            weights: vec![0f32; n * levels * 8],
            value: vec![0f32; if table.is_some() { n * width } else { 0 }],
            jacobian: vec![0f32; if table.is_some() { n * width * 3 } else { 0 }],
            slopes: vec![0f32; if slopes { n * levels * 8 * 3 } else { 0 }],
        };
        let chunk = 512;
        let value_chunk = if table.is_some() { chunk * width } else { 0 };
        let mut values: Vec<&mut [f32]> = if table.is_some() {
            out.value.chunks_mut(value_chunk).collect()
        } else {
            Vec::new()
        };
        let mut jacobians: Vec<&mut [f32]> = if table.is_some() {
            out.jacobian.chunks_mut(3 * value_chunk).collect()
        } else {
            Vec::new()
        };
        let blocks = n.div_ceil(chunk);
        values.resize_with(blocks, Default::default);
        jacobians.resize_with(blocks, Default::default);
        let mut slope_chunks: Vec<&mut [f32]> = if slopes {
            out.slopes.chunks_mut(chunk * levels * 8 * 3).collect()
        } else {
            Vec::new()
        };
        slope_chunks.resize_with(blocks, Default::default);
        out.rows
            .par_chunks_mut(chunk * levels * 8)
            .zip(out.weights.par_chunks_mut(chunk * levels * 8))
            .zip(values.into_par_iter().zip(jacobians.into_par_iter()))
            .zip(slope_chunks.into_par_iter())
            .enumerate()
            .for_each(|(c, (((rows, weights), (value, jacobian)), slope))| {
                for i in 0..rows.len() / (levels * 8) {
                    let p = c * chunk + i;
                    for l in 0..levels {
                        let mut frac = [0f32; 3];
                        let mut cell = [0i64; 3];
                        for d in 0..3 {
                            let pos = host[3 * p + d] * scales[l] + 0.5;
                            let fl = pos.floor();
                            frac[d] = pos - fl;
                            cell[d] = fl as i64;
                        }
                        for corner in 0..8 {
                            let bit = |d: usize| (corner >> d) & 1 == 1;
                            let v: [u32; 3] = std::array::from_fn(|d| {
                                (cell[d] + i64::from(bit(d))).max(0) as u32
                            });
                            let row = offsets[l] + layout[l].index(v);
                            let k = (i * levels + l) * 8 + corner;
                            rows[k] = row as i64;
                            let t: [f32; 3] =
                                std::array::from_fn(
                                    |d| {
                                        if bit(d) { frac[d] } else { 1.0 - frac[d] }
                                    },
                                );
                            let w = t[0] * t[1] * t[2];
                            weights[k] = w;
                            // d w / d x_d = s_l * (+-1) * product of the other two.
                            let dw: [f32; 3] = std::array::from_fn(|d| {
                                let sign = if bit(d) { 1.0 } else { -1.0 };
                                sign * scales[l] * t[(d + 1) % 3] * t[(d + 2) % 3]
                            });
                            if !slope.is_empty() {
                                slope[3 * k..3 * k + 3].copy_from_slice(&dw);
                            }
                            if let Some(table) = table {
                                for q in 0..f {
                                    let tv = table[row * f + q];
                                    let o = i * width + l * f + q;
                                    value[o] += w * tv;
                                    for d in 0..3 {
                                        jacobian[3 * o + d] += dw[d] * tv;
                                    }
                                }
                            }
                        }
                    }
                }
            });
        out
    }

    /// Encodes `x` (`[n, 3]`, normalised to [0, 1]) into `[n, levels * features]`.
    ///
    /// The graph holds only what gradients need: the table's gradient flows through one
    /// `select` blended with constant weights (only when the table is trained), and the
    /// positions' through the host-computed Jacobian as `J (x - stop_grad(x))` (only when
    /// the positions are tracked). Values are exact either way; with neither, the result
    /// is a constant.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let device = x.device();
        let n = x.dims()[0];
        let levels = self.spec.levels;
        let f = self.spec.features;
        let width = levels * f;
        let train_table = self.table.val().is_require_grad();
        let track_x = x.is_tracked();
        let host: Vec<f32> = x.to_data().try_to_vec::<f32>().expect("float positions");
        // A frozen table is read on the host (values and Jacobian at once); a trained one
        // through the graph's select, whose output gives the Jacobian without a second
        // pass of random reads.
        let table_host: Option<Vec<f32>> = (!train_table).then(|| {
            self.table
                .val()
                .to_data()
                .try_to_vec::<f32>()
                .expect("float table")
        });
        let lookup = self.host_lookup(&host, table_host.as_deref(), train_table && track_x);
        let mut jacobian = lookup.jacobian;
        let base = if train_table {
            let idx = Tensor::<1, Int>::from_data(
                TensorData::new(lookup.rows, [n * levels * 8]),
                &device,
            );
            let w =
                Tensor::<4>::from_data(TensorData::new(lookup.weights, [n, levels, 8, 1]), &device);
            let feats = self.table.val().select(0, idx).reshape([n, levels, 8, f]);
            if track_x {
                let values: Vec<f32> = feats
                    .clone()
                    .detach()
                    .to_data()
                    .try_to_vec::<f32>()
                    .expect("float features");
                jacobian = vec![0f32; n * width * 3];
                let slopes = &lookup.slopes;
                jacobian
                    .par_chunks_mut(width * 3)
                    .enumerate()
                    .for_each(|(i, jac)| {
                        for l in 0..levels {
                            for corner in 0..8 {
                                let k = (i * levels + l) * 8 + corner;
                                for q in 0..f {
                                    let v = values[k * f + q];
                                    for d in 0..3 {
                                        jac[3 * (l * f + q) + d] += slopes[3 * k + d] * v;
                                    }
                                }
                            }
                        }
                    });
            }
            (feats * w).sum_dim(2).reshape([n, width])
        } else {
            Tensor::<2>::from_data(TensorData::new(lookup.value, [n, width]), &device)
        };
        if !track_x {
            return base;
        }
        let jacobian = Tensor::<3>::from_data(TensorData::new(jacobian, [n, width, 3]), &device);
        let dx = (x.clone() - x.detach()).reshape([n, 1, 3]);
        base + (jacobian * dx).sum_dim(2).reshape([n, width])
    }
}

/// The host half of a hash-grid lookup.
struct HostLookup {
    /// `[n, levels, 8]` table rows.
    rows: Vec<i64>,
    /// `[n, levels, 8]` trilinear weights.
    weights: Vec<f32>,
    /// `[n, levels * features]` encoding (empty without a table).
    value: Vec<f32>,
    /// `[n, levels * features, 3]` derivative by position (empty without a table).
    jacobian: Vec<f32>,
    /// `[n, levels, 8, 3]` derivatives of the weights by position (when asked).
    slopes: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn co_slam_layout_matches_the_published_example() {
        // scene0000: extents 8.7 x 9.0 x 3.6 m, voxel 0.04 m: R_fine = 225, b = 1.193.
        let spec = HashGridSpec::co_slam(9.0, 0.04, 16);
        assert!(
            (spec.per_level_scale - 1.193).abs() < 1e-3,
            "{}",
            spec.per_level_scale
        );
        assert_eq!(spec.level_resolution(0), 16);
        assert!((spec.level_scale(15) - 224.0).abs() < 1e-6);
        // Level 0: 16^3 = 4096 vertices fit 2^16: dense, exactly 4096 rows.
        assert_eq!(spec.level_size(0), 4096);
        assert_eq!(spec.vertex_index(0, [3, 2, 1]), 3 + 2 * 16 + 16 * 16);
        // The finest level is hashed into the full table.
        assert_eq!(spec.level_size(15), 1 << 16);
        let v = [100u32, 57, 3];
        let h = (100u32 ^ 57u32.wrapping_mul(2_654_435_761) ^ 3u32.wrapping_mul(805_459_861))
            as usize
            % (1 << 16);
        assert_eq!(spec.vertex_index(15, v), h);
    }

    #[test]
    fn trilinear_weights_sum_to_one_and_reproduce_vertex_values() {
        let spec = HashGridSpec {
            levels: 2,
            features: 1,
            base_resolution: 4.0,
            per_level_scale: 2.0,
            log2_table: 10,
        };
        for x in [[0.1, 0.5, 0.9], [0.0, 0.0, 0.0], [0.33, 0.77, 0.51]] {
            for l in 0..2 {
                let c = spec.corners(l, x, 0);
                let sum: f64 = c.iter().map(|(_, w)| w).sum();
                assert!((sum - 1.0).abs() < 1e-12);
            }
        }
        // A table holding a linear function of the vertex position reproduces it exactly.
        let (offsets, rows) = spec.offsets();
        let mut table = vec![0.0f32; rows];
        for (l, &off) in offsets.iter().enumerate() {
            let res = spec.level_resolution(l);
            for z in 0..res {
                for y in 0..res {
                    for x in 0..res {
                        table[off + spec.vertex_index(l, [x, y, z])] = (x + 2 * y + 3 * z) as f32;
                    }
                }
            }
        }
        let p = [0.3, 0.6, 0.2];
        let e = spec.encode_reference(&table, p);
        for (l, value) in e.iter().enumerate() {
            let s = spec.level_scale(l);
            let pos = p.map(|c| c * s + 0.5);
            let expected = pos[0] + 2.0 * pos[1] + 3.0 * pos[2];
            assert!(
                (value - expected).abs() < 1e-4,
                "level {l}: {value} vs {expected}"
            );
        }
    }

    #[test]
    fn one_blob_matches_its_closed_form() {
        // The kernel integrates to one: the bins of any x sum to 1.
        for x in [0.0, 0.13, 0.5, 0.999] {
            let b = one_blob(x, 16);
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12, "x {x}");
            assert!(b.iter().all(|v| *v >= 0.0));
        }
        // At a bin centre, the kernel's support (one bin either side) splits symmetrically:
        // the centre bin holds CDF(0.5) - CDF(-0.5) and each neighbour CDF(1.5) - CDF(0.5).
        let x = 7.5 / 16.0;
        let b = one_blob(x, 16);
        let centre = quartic_cdf(0.5) - quartic_cdf(-0.5);
        assert!((b[7] - centre).abs() < 1e-12);
        assert!((b[6] - b[8]).abs() < 1e-12);
        assert!((b[6] - (quartic_cdf(1.5) - quartic_cdf(0.5))).abs() < 1e-12);
        assert!(b[4].abs() < 1e-12, "outside the support");
        // Periodic: x = 0 shares mass with the last bin.
        let z = one_blob(0.0, 16);
        assert!((z[0] - z[15]).abs() < 1e-12 && z[0] > 0.0);
    }

    #[test]
    fn tensor_grid_matches_the_reference_and_its_position_gradient_matches_finite_differences() {
        let device = Device::flex().autodiff();
        let spec = HashGridSpec {
            levels: 3,
            features: 2,
            base_resolution: 8.0,
            per_level_scale: 1.5,
            log2_table: 10,
        };
        let mut grid = HashGrid::new(spec.clone(), 1, &device);
        // Replace the tiny init by values large enough to see.
        let (_, rows) = spec.offsets();
        let values: Vec<f32> = (0..rows * 2)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
            .collect();
        grid.table = Param::from_tensor(Tensor::from_data(
            TensorData::new(values.clone(), [rows, 2]),
            &device,
        ));
        let pts = [[0.21f32, 0.47, 0.83], [0.66, 0.12, 0.35]];
        let flat: Vec<f32> = pts.iter().flatten().copied().collect();
        let x =
            Tensor::<2>::from_data(TensorData::new(flat.clone(), [2, 3]), &device).require_grad();
        let y = grid.forward(x.clone());
        let out: Vec<f32> = y.to_data().try_to_vec::<f32>().unwrap();
        for (i, p) in pts.iter().enumerate() {
            let r = spec.encode_reference(&values, p.map(f64::from));
            for (k, v) in r.iter().enumerate() {
                assert!(
                    (f64::from(out[i * 6 + k]) - v).abs() < 1e-5,
                    "point {i} feature {k}"
                );
            }
        }
        // d(sum of features)/dx against central differences of the reference.
        let grads = y.sum().backward();
        let gx: Vec<f32> = x
            .grad(&grads)
            .unwrap()
            .to_data()
            .try_to_vec::<f32>()
            .unwrap();
        let gt = grid.table.val().grad(&grads).unwrap();
        assert!(
            gt.abs().sum().into_scalar::<f32>() > 0.0,
            "the table receives gradients"
        );
        let h = 1e-4;
        for (i, p) in pts.iter().enumerate() {
            for d in 0..3 {
                let mut a = p.map(f64::from);
                let mut b = a;
                a[d] += h;
                b[d] -= h;
                let fd = (spec.encode_reference(&values, a).iter().sum::<f64>()
                    - spec.encode_reference(&values, b).iter().sum::<f64>())
                    / (2.0 * h);
                assert!(
                    (fd - f64::from(gx[i * 3 + d])).abs() < 1e-2 * fd.abs().max(1.0),
                    "point {i} axis {d}: {fd} vs {}",
                    gx[i * 3 + d]
                );
            }
        }
    }

    #[test]
    fn a_frozen_table_gives_the_same_values_and_position_gradients() {
        let device = Device::flex().autodiff();
        let spec = HashGridSpec::co_slam(4.0, 0.1, 12);
        let mut grid = HashGrid::new(spec.clone(), 3, &device);
        let (_, rows) = spec.offsets();
        let values: Vec<f32> = (0..rows * 2)
            .map(|i| ((i * 104_729) % 997) as f32 / 997.0 - 0.5)
            .collect();
        grid.table = Param::from_tensor(Tensor::from_data(
            TensorData::new(values, [rows, 2]),
            &device,
        ));
        let frozen = grid.clone().no_grad();
        let flat: Vec<f32> = (0..300).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
        let run = |g: &HashGrid| {
            let x = Tensor::<2>::from_data(TensorData::new(flat.clone(), [100, 3]), &device)
                .require_grad();
            let y = g.forward(x.clone());
            let loss = (y.clone() * y.clone()).sum();
            let gx = x.grad(&loss.backward()).unwrap();
            (
                y.to_data().try_to_vec::<f32>().unwrap(),
                gx.to_data().try_to_vec::<f32>().unwrap(),
            )
        };
        let (ya, ga) = run(&grid);
        let (yb, gb) = run(&frozen);
        let max = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(max(&ya, &yb) < 1e-6, "values {}", max(&ya, &yb));
        assert!(max(&ga, &gb) < 1e-4, "gradients {}", max(&ga, &gb));
        assert!(ga.iter().any(|g| g.abs() > 1e-3), "a real gradient");
    }
}
