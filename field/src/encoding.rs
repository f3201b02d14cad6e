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

use rayon::prelude::*;
use tch::{Device, Tensor};

use crate::tensor::{delta, from_host, indices, sum_dim, to_host};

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
/// `index_select` over all levels and the trilinear weights are computed from the
/// positions, so gradients reach both the table and the positions (hence the poses).
/// Vertex indices and cell origins are integer work on the host, outside the graph.
#[derive(Debug)]
pub struct HashGrid {
    /// The layout.
    pub spec: HashGridSpec,
    /// `[rows, features]` table; trained when it requires a gradient.
    pub table: Tensor,
}

impl HashGrid {
    /// A table initialised uniformly in [-1e-4, 1e-4] (tiny-cuda-nn's default) from `seed`.
    pub fn new(spec: HashGridSpec, seed: u64, device: Device) -> Self {
        use rand::{Rng, SeedableRng};
        let (_, rows) = spec.offsets();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let values: Vec<f32> = (0..rows * spec.features)
            .map(|_| rng.random_range(-1e-4f32..1e-4))
            .collect();
        HashGrid {
            table: from_host(&values, &[rows, spec.features], device).set_requires_grad(true),
            spec,
        }
    }

    /// The same grid sharing this one's table, with `table` in place of it.
    pub fn with_table(&self, table: Tensor) -> Self {
        HashGrid {
            spec: self.spec.clone(),
            table,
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
    /// `index_select` blended with constant weights (only when the table is trained),
    /// and the positions' through the host-computed Jacobian as `J (x - stop_grad(x))`
    /// (only when the positions are tracked). Values are exact either way; with
    /// neither, the result is a constant.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let device = x.device();
        let n = x.size()[0] as usize;
        let levels = self.spec.levels;
        let f = self.spec.features;
        let width = levels * f;
        let train_table = self.table.requires_grad();
        let track_x = x.requires_grad();
        let host = to_host(x);
        // A frozen table is read on the host (values and Jacobian at once); a trained one
        // through the graph's select, whose output gives the Jacobian without a second
        // pass of random reads.
        let table_host: Option<Vec<f32>> = (!train_table).then(|| to_host(&self.table));
        let lookup = self.host_lookup(&host, table_host.as_deref(), train_table && track_x);
        let mut jacobian = lookup.jacobian;
        let base = if train_table {
            let idx = indices(&lookup.rows, device);
            let w = from_host(&lookup.weights, &[n, levels, 8, 1], device);
            let feats =
                self.table
                    .index_select(0, &idx)
                    .reshape([n as i64, levels as i64, 8, f as i64]);
            if track_x {
                let values = to_host(&feats);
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
            sum_dim(&(feats * w), 2).reshape([n as i64, width as i64])
        } else {
            from_host(&lookup.value, &[n, width], device)
        };
        if !track_x {
            return base;
        }
        let jacobian = from_host(&jacobian, &[n, width, 3], device);
        let dx = delta(x).reshape([n as i64, 1, 3]);
        base + sum_dim(&(jacobian * dx), 2)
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
#[path = "encoding_tests.rs"]
mod tests;
