//! Kernel point convolution (KPConv, rigid, linear influence; METHOD-SOURCES.md §4.2).
//!
//! For a query `x` with neighbours `y_j` (features `f_j`) and kernel points `k_m`:
//! `out(x) = sum_m W_m^T sum_j max(0, 1 - ||y_j - x - k_m|| / extent) f_j`, divided by the
//! number of real neighbours (at least 1). The influences depend on geometry only, so
//! they are computed on the host and enter the graph as constants; gradients flow to the
//! features and the weights.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use field::tensor::{from_host, to_host};
use tch::Tensor;

use super::init::Init;
use super::input::Neighbourhood;
use super::layers::gather_rows;
use super::params::{Params, Slot};

/// Kernel points per convolution.
pub const KERNEL_POINTS: usize = 15;

/// The 15-point kernel: the centre plus 14 points at radius 0.66 (the 6 axis directions
/// and the 8 cube diagonals, KPConv's `k_015_center` layout up to its optimisation),
/// rotated about z by a random angle, jittered by N(0, 0.01), scaled by `radius`.
pub fn kernel_points(radius: f32, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut dirs: Vec<[f32; 3]> = vec![[0.0; 3]];
    for axis in 0..3 {
        for s in [1.0f32, -1.0] {
            let mut d = [0.0; 3];
            d[axis] = s;
            dirs.push(d);
        }
    }
    let c = 1.0 / 3f32.sqrt();
    for sx in [1.0f32, -1.0] {
        for sy in [1.0f32, -1.0] {
            for sz in [1.0f32, -1.0] {
                dirs.push([sx * c, sy * c, sz * c]);
            }
        }
    }
    let theta = rng.random_range(0.0..std::f32::consts::TAU);
    let (s, co) = theta.sin_cos();
    // N(0, 0.01) by Box-Muller.
    let mut noise = move || {
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random_range(0.0..1.0);
        0.01 * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    };
    dirs.iter()
        .enumerate()
        .map(|(i, d)| {
            let r = if i == 0 { 0.0 } else { 0.66 };
            let p = [d[0] * r, d[1] * r, d[2] * r];
            let rot = [co * p[0] - s * p[1], s * p[0] + co * p[1], p[2]];
            std::array::from_fn(|k| (rot[k] + noise()) * radius)
        })
        .collect()
}

/// Influences `[queries, KERNEL_POINTS, k]` of the neighbours on each kernel point.
pub fn influences(hood: &Neighbourhood, kernel: &[[f32; 3]], extent: f32) -> Vec<f32> {
    let k = hood.neighbours.k;
    let m = kernel.len();
    let mut out = vec![0f32; hood.neighbours.queries * m * k];
    out.par_chunks_mut(m * k)
        .enumerate()
        .for_each(|(q, block)| {
            for j in 0..k {
                let r = &hood.relative[(q * k + j) * 3..(q * k + j) * 3 + 3];
                for (mi, kp) in kernel.iter().enumerate() {
                    let d =
                        ((r[0] - kp[0]).powi(2) + (r[1] - kp[1]).powi(2) + (r[2] - kp[2]).powi(2))
                            .sqrt();
                    block[mi * k + j] = (1.0 - d / extent).max(0.0);
                }
            }
        });
    out
}

/// One KPConv layer: `name.weights` `[K, in, out]` (trained) and `name.kernel_points`
/// `[K, 3]` (a buffer, metres), as KPConv's module names them.
#[derive(Clone, Debug)]
pub struct KpConv {
    weights: Slot,
    kernel_points: Slot,
    extent: f32,
    channels: [usize; 2],
}

impl KpConv {
    /// `i -> o` channels with kernel points at `radius` and influence `extent`; the
    /// weights as KPConv draws them (`kaiming_uniform(a = sqrt 5)` on `[K, i, o]`,
    /// whose fan-in PyTorch computes as `i * o`).
    pub fn new(
        init: &mut Init,
        name: &str,
        (i, o): (usize, usize),
        (radius, extent): (f32, f32),
        seed: u64,
    ) -> Self {
        let bound = 1.0 / ((i * o) as f32).sqrt();
        let k = KERNEL_POINTS as i64;
        let weights = init.uniform(&format!("{name}.weights"), &[k, i as i64, o as i64], bound);
        let kernel: Vec<f32> = kernel_points(radius, seed).into_iter().flatten().collect();
        let kernel_points = init.buffer(&format!("{name}.kernel_points"), &kernel, &[k, 3]);
        KpConv {
            weights,
            kernel_points,
            extent,
            channels: [i, o],
        }
    }

    /// Features `[supports, in]` over `hood` to `[queries, out]`.
    pub fn forward(&self, p: &Params, features: &Tensor, hood: &Neighbourhood) -> Tensor {
        let device = features.device();
        let [ci, co] = self.channels;
        let n = &hood.neighbours;
        let (q, k, m) = (n.queries, n.k, KERNEL_POINTS);
        let gathered = gather_rows(features, &n.index).reshape([q as i64, k as i64, ci as i64]);
        let kernel: Vec<[f32; 3]> = to_host(p.get(self.kernel_points))
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let influence = from_host(&influences(hood, &kernel, self.extent), &[q, m, k], device);
        let weighted = influence
            .matmul(&gathered)
            .reshape([q as i64, (m * ci) as i64]);
        let out = weighted.matmul(&p.get(self.weights).reshape([(m * ci) as i64, co as i64]));
        let count: Vec<f32> = n.count.iter().map(|&c| 1.0 / c.max(1) as f32).collect();
        debug_assert_eq!(out.size(), [q as i64, co as i64]);
        out * from_host(&count, &[q, 1], device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::input::Neighbours;
    use field::tensor::{gradients, scalar};
    use tch::{Device, Kind};

    /// 3 queries over 4 supports (one padded slot), 2 -> 3 channels; the loss
    /// `sum(out^2)` is quadratic in the features and the weights, so central differences
    /// are exact up to rounding.
    #[test]
    fn kpconv_gradients_match_finite_differences() {
        let mut init = Init::new(5, Device::Cpu);
        let conv = KpConv::new(&mut init, "conv", (2, 3), (0.1, 0.08), 9);
        let mut params = init.finish();
        let hood = Neighbourhood {
            neighbours: Neighbours {
                queries: 3,
                supports: 4,
                k: 3,
                index: vec![0, 1, 2, 1, 3, 4, 2, 0, 3],
                count: vec![3, 2, 3],
            },
            relative: vec![
                0.01, 0.02, -0.01, 0.05, -0.03, 0.02, -0.04, 0.0, 0.06, //
                0.0, 0.0, 0.01, 0.03, 0.04, -0.02, 1e6, 1e6, 1e6, //
                -0.02, 0.05, 0.03, 0.06, 0.01, 0.0, 0.02, -0.05, -0.04,
            ],
        };
        let f0: Vec<f32> = vec![0.3, -0.7, 1.1, 0.4, -0.2, 0.9, 0.5, -1.3];
        let loss_of = |params: &Params, f: &[f32]| -> (Tensor, Tensor) {
            let x = from_host(f, &[4, 2], Device::Cpu).set_requires_grad(true);
            let y = conv.forward(params, &x, &hood);
            (y.square().sum(Kind::Float), x)
        };
        let (loss, x) = loss_of(&params, &f0);
        let grads = gradients(&loss, &[&x, params.get(conv.weights)]);
        let g_x = to_host(grads[0].as_ref().unwrap());
        let g_w = to_host(grads[1].as_ref().unwrap());
        assert!(g_x.iter().map(|g| g.abs()).sum::<f32>() > 0.1);
        assert!(g_w.iter().map(|g| g.abs()).sum::<f32>() > 0.1);
        let h = 1e-2f32;
        for i in 0..f0.len() {
            let (mut a, mut b) = (f0.clone(), f0.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (scalar(&loss_of(&params, &a).0) - scalar(&loss_of(&params, &b).0))
                / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(g_x[i])).abs() < 1e-3 * fd.abs().max(1.0),
                "feature {i}: {fd} vs {}",
                g_x[i]
            );
        }
        let w0 = to_host(params.get(conv.weights));
        let names: Vec<String> = params.named().map(|(n, _)| n.to_string()).collect();
        let kernel = params.get(conv.kernel_points).copy();
        for i in (0..w0.len()).step_by(7) {
            let mut with = |delta: f32| {
                let mut w = w0.clone();
                w[i] += delta;
                let tensors = vec![
                    (names[0].clone(), from_host(&w, &[15, 2, 3], Device::Cpu)),
                    (names[1].clone(), kernel.copy()),
                ];
                params.load(tensors).unwrap();
                scalar(&loss_of(&params, &f0).0)
            };
            let fd = (with(h) - with(-h)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(g_w[i])).abs() < 1e-3 * fd.abs().max(1.0),
                "weight {i}: {fd} vs {}",
                g_w[i]
            );
        }
    }

    #[test]
    fn influences_are_linear_in_distance_and_zero_for_the_shadow() {
        let kernel = vec![[0.0f32; 3], [0.05, 0.0, 0.0]];
        let hood = Neighbourhood {
            neighbours: Neighbours {
                queries: 1,
                supports: 1,
                k: 2,
                index: vec![0, 1],
                count: vec![1],
            },
            relative: vec![0.02, 0.0, 0.0, 1e6, 1e6, 1e6],
        };
        let w = influences(&hood, &kernel, 0.04);
        // [kernel 0: slot 0, slot 1, kernel 1: slot 0, slot 1]
        let want = [1.0 - 0.02 / 0.04, 0.0, 1.0 - 0.03 / 0.04, 0.0];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
    }
}
