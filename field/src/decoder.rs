//! Co-SLAM's decoders (METHOD-SOURCES.md §5.1), without biases: the SDF MLP maps
//! [hash-grid 32 | one-blob 48] through 32 hidden units (ReLU) to 16 outputs, the SDF
//! (in truncation units) and 15 geometry features; the colour MLP maps [one-blob 48 |
//! geometry 15] through 32 hidden units to RGB through a sigmoid.

use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use crate::tensor::{delta, from_host, to_host};

/// Decoder widths.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DecoderConfig {
    /// Hidden units of both MLPs (32).
    pub hidden: usize,
    /// Geometry features passed from the SDF to the colour MLP (15).
    pub geo_features: usize,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        DecoderConfig {
            hidden: 32,
            geo_features: 15,
        }
    }
}

/// The two MLPs, as `[in, out]` weight matrices (`y = x W`, no bias).
#[derive(Debug)]
pub struct Decoders {
    /// `[grid + blob, hidden]`.
    pub sdf_hidden: Tensor,
    /// `[hidden, 1 + geo_features]`.
    pub sdf_out: Tensor,
    /// `[blob + geo_features, hidden]`.
    pub color_hidden: Tensor,
    /// `[hidden, 3]`.
    pub color_out: Tensor,
}

impl Decoders {
    /// Decoders for `grid_dim` hash-grid and `blob_dim` one-blob features, weights drawn
    /// from `seed` as PyTorch initialises `nn.Linear` (uniform in +-1/sqrt(fan_in)), so the
    /// same seed gives the same field.
    pub fn new(
        grid_dim: usize,
        blob_dim: usize,
        config: &DecoderConfig,
        seed: u64,
        device: Device,
    ) -> Self {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut linear = |i: usize, o: usize| {
            let bound = 1.0 / (i as f32).sqrt();
            let w: Vec<f32> = (0..i * o)
                .map(|_| rng.random_range(-bound..bound))
                .collect();
            from_host(&w, &[i, o], device).set_requires_grad(true)
        };
        Decoders {
            sdf_hidden: linear(grid_dim + blob_dim, config.hidden),
            sdf_out: linear(config.hidden, 1 + config.geo_features),
            color_hidden: linear(blob_dim + config.geo_features, config.hidden),
            color_out: linear(config.hidden, 3),
        }
    }

    /// The four weight matrices, in a fixed order (the optimiser's slots).
    pub fn weights(&self) -> [&Tensor; 4] {
        [
            &self.sdf_hidden,
            &self.sdf_out,
            &self.color_hidden,
            &self.color_out,
        ]
    }

    /// Decoders with `weights` (in [`Decoders::weights`]' order).
    pub fn from_weights(weights: [Tensor; 4]) -> Self {
        let [sdf_hidden, sdf_out, color_hidden, color_out] = weights;
        Decoders {
            sdf_hidden,
            sdf_out,
            color_hidden,
            color_out,
        }
    }

    /// Decoders sharing these weights, through `f` (a detach, a copy).
    pub fn map(&self, f: impl Fn(&Tensor) -> Tensor) -> Self {
        Self::from_weights(self.weights().map(f))
    }

    /// Number of weights.
    pub fn num_params(&self) -> usize {
        self.weights().iter().map(|w| w.numel()).sum()
    }

    /// The sum of every weight (non-finite when any weight is).
    pub fn weight_sum(&self) -> Tensor {
        self.weights()
            .into_iter()
            .map(|w| w.sum(Kind::Float))
            .reduce(|a, b| a + b)
            .expect("four layers")
    }

    /// `(sdf [n, 1], rgb [n, 3])` from grid features `[n, grid_dim]` and one-blob
    /// features `[n, blob_dim]`.
    pub fn forward(&self, grid: &Tensor, blob: &Tensor) -> (Tensor, Tensor) {
        let h = Tensor::cat(&[grid, blob], 1)
            .matmul(&self.sdf_hidden)
            .relu();
        let out = h.matmul(&self.sdf_out);
        let width = out.size()[1];
        let sdf = out.narrow(1, 0, 1);
        let geo = out.narrow(1, 1, width - 1);
        let c = Tensor::cat(&[blob, &geo], 1)
            .matmul(&self.color_hidden)
            .relu();
        let rgb = c.matmul(&self.color_out).sigmoid();
        (sdf, rgb)
    }
}

/// The one-blob encoding of positions `[n, 3]` (in [0, 1]) as `[n, 3 * bins]`, matching
/// [`crate::encoding::one_blob`]. Values and derivatives are computed on the host (each
/// bin depends on one coordinate, through the quartic kernel); the graph only carries
/// `value + d(value)/dx (x - stop_grad(x))`, so gradients reach the positions exactly.
pub fn one_blob_tensor(x: &Tensor, bins: usize) -> Tensor {
    let device = x.device();
    let (n, dims) = (x.size()[0] as usize, x.size()[1] as usize);
    let host = to_host(x);
    let width = dims * bins;
    let mut value = vec![0f32; n * width];
    let mut slope = vec![0f32; n * width];
    let nb = bins as f32;
    let cdf = |v: f32| {
        (15.0 / 16.0 * v * (1.0 - 2.0 / 3.0 * v * v + 0.2 * v.powi(4)) + 0.5).clamp(0.0, 1.0)
    };
    let pdf = |v: f32| {
        if v.abs() < 1.0 {
            let a = 1.0 - v * v;
            15.0 / 16.0 * a * a
        } else {
            0.0
        }
    };
    value
        .par_chunks_mut(width)
        .zip(slope.par_chunks_mut(width))
        .enumerate()
        .for_each(|(i, (value, slope))| {
            for d in 0..dims {
                let xd = host[i * dims + d];
                for k in 0..bins {
                    let (mut v, mut s) = (0.0, 0.0);
                    for shift in [-1.0f32, 0.0, 1.0] {
                        let hi = ((k as f32 + 1.0) / nb - (xd + shift)) * nb;
                        let lo = (k as f32 / nb - (xd + shift)) * nb;
                        v += cdf(hi) - cdf(lo);
                        // d/dx of CDF((e - x) n) = -n pdf(.)
                        s += nb * (pdf(lo) - pdf(hi));
                    }
                    value[d * bins + k] = v;
                    slope[d * bins + k] = s;
                }
            }
        });
    let value = from_host(&value, &[n, width], device);
    if !x.requires_grad() {
        return value;
    }
    let slope = from_host(&slope, &[n, dims, bins], device);
    let dx = delta(x).reshape([n as i64, dims as i64, 1]);
    value + (slope * dx).reshape([n as i64, width as i64])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::{gradients, scalar};

    #[test]
    fn one_blob_tensor_matches_the_reference_and_differentiates() {
        let device = Device::Cpu;
        let pts = [[0.03f32, 0.5, 0.97], [0.31, 0.72, 0.0]];
        let flat: Vec<f32> = pts.iter().flatten().copied().collect();
        let x = from_host(&flat, &[2, 3], device).set_requires_grad(true);
        let y = one_blob_tensor(&x, 16);
        assert_eq!(y.size(), [2, 48]);
        let v = to_host(&y);
        for (i, p) in pts.iter().enumerate() {
            for d in 0..3 {
                let r = crate::encoding::one_blob(f64::from(p[d]), 16);
                for k in 0..16 {
                    assert!((f64::from(v[i * 48 + d * 16 + k]) - r[k]).abs() < 1e-5);
                }
            }
        }
        // d(bin 3 of x_0)/dx_0 against central differences of the reference.
        let bin = y.narrow(1, 3, 1).sum(Kind::Float);
        let g = to_host(&gradients(&bin, &[&x]).remove(0).unwrap());
        let h = 1e-4;
        let f = |x: f64| crate::encoding::one_blob(x, 16)[3];
        let fd = (f(0.31 + h) - f(0.31 - h)) / (2.0 * h);
        assert!(
            (f64::from(g[3]) - fd).abs() < 1e-2 * fd.abs().max(1.0),
            "{} vs {fd}",
            g[3]
        );
    }

    #[test]
    fn decoders_have_the_co_slam_shapes_and_no_biases() {
        let device = Device::Cpu;
        let d = Decoders::new(32, 48, &DecoderConfig::default(), 7, device);
        // Weights only: a bias would add 32 + 16 + 32 + 3 parameters.
        assert_eq!(d.num_params(), 80 * 32 + 32 * 16 + 63 * 32 + 32 * 3);
        let (sdf, rgb) = d.forward(
            &Tensor::zeros([5, 32], (Kind::Float, device)),
            &Tensor::ones([5, 48], (Kind::Float, device)),
        );
        assert_eq!((sdf.size(), rgb.size()), (vec![5, 1], vec![5, 3]));
        let c = to_host(&rgb);
        assert!(c.iter().all(|v| (0.0..=1.0).contains(v)));
        // No bias: zero input features give zero SDF and mid-grey colour.
        let (sdf0, rgb0) = d.forward(
            &Tensor::zeros([2, 32], (Kind::Float, device)),
            &Tensor::zeros([2, 48], (Kind::Float, device)),
        );
        assert_eq!(scalar(&sdf0.abs().sum(Kind::Float)), 0.0);
        assert!(to_host(&rgb0).iter().all(|v| *v == 0.5));
    }
}
