//! Co-SLAM's decoders (METHOD-SOURCES.md §5.1), without biases: the SDF MLP maps
//! [hash-grid 32 | one-blob 48] through 32 hidden units (ReLU) to 16 outputs, the SDF
//! (in truncation units) and 15 geometry features; the colour MLP maps [one-blob 48 |
//! geometry 15] through 32 hidden units to RGB through a sigmoid.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};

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

/// The two MLPs.
#[derive(Module, Debug)]
pub struct Decoders {
    sdf_hidden: Linear,
    sdf_out: Linear,
    color_hidden: Linear,
    color_out: Linear,
}

impl Decoders {
    /// Decoders for `grid_dim` hash-grid and `blob_dim` one-blob features.
    pub fn new(grid_dim: usize, blob_dim: usize, config: &DecoderConfig, device: &Device) -> Self {
        let linear = |i: usize, o: usize| LinearConfig::new(i, o).with_bias(false).init(device);
        Decoders {
            sdf_hidden: linear(grid_dim + blob_dim, config.hidden),
            sdf_out: linear(config.hidden, 1 + config.geo_features),
            color_hidden: linear(blob_dim + config.geo_features, config.hidden),
            color_out: linear(config.hidden, 3),
        }
    }

    /// `(sdf [n, 1], rgb [n, 3])` from grid features `[n, grid_dim]` and one-blob
    /// features `[n, blob_dim]`.
    pub fn forward(&self, grid: Tensor<2>, blob: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = relu(
            self.sdf_hidden
                .forward(Tensor::cat(vec![grid, blob.clone()], 1)),
        );
        let out = self.sdf_out.forward(h);
        let [n, width] = out.dims();
        let sdf = out.clone().narrow(1, 0, 1);
        let geo = out.narrow(1, 1, width - 1);
        let c = relu(self.color_hidden.forward(Tensor::cat(vec![blob, geo], 1)));
        let rgb = sigmoid(self.color_out.forward(c));
        debug_assert_eq!(rgb.dims(), [n, 3]);
        (sdf, rgb)
    }
}

/// The one-blob encoding of positions `[n, 3]` (in [0, 1]) as `[n, 3 * bins]`, in the
/// graph (so gradients reach the positions), matching [`crate::encoding::one_blob`].
pub fn one_blob_tensor(x: Tensor<2>, bins: usize) -> Tensor<2> {
    let device = x.device();
    let [n, dims] = x.dims();
    let nb = bins as f32;
    // Bin edges k / n for k = 0..=bins, as a [1, bins + 1] row.
    let edges: Vec<f32> = (0..=bins).map(|k| k as f32 / nb).collect();
    let edges = Tensor::<1>::from_floats(edges.as_slice(), &device).reshape([1, bins + 1]);
    let cdf = |v: Tensor<2>| {
        let v2 = v.clone() * v.clone();
        let poly = v2.clone().mul_scalar(-2.0 / 3.0).add_scalar(1.0)
            + (v2.clone() * v2).mul_scalar(1.0 / 5.0);
        (v * poly)
            .mul_scalar(15.0 / 16.0)
            .add_scalar(0.5)
            .clamp(0.0, 1.0)
    };
    let mut per_dim = Vec::with_capacity(dims);
    for d in 0..dims {
        let xd = x.clone().narrow(1, d, 1); // [n, 1]
        let mut acc: Option<Tensor<2>> = None;
        for shift in [-1.0f32, 0.0, 1.0] {
            // CDF((edge - (x + shift)) * bins) at every edge: [n, bins + 1].
            let u = (edges.clone() - xd.clone().add_scalar(shift)).mul_scalar(nb);
            let c = cdf(u);
            let bin = c.clone().narrow(1, 1, bins) - c.narrow(1, 0, bins);
            acc = Some(match acc {
                None => bin,
                Some(a) => a + bin,
            });
        }
        per_dim.push(acc.expect("three shifts"));
    }
    let out = Tensor::cat(per_dim, 1);
    debug_assert_eq!(out.dims(), [n, dims * bins]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn one_blob_tensor_matches_the_reference_and_differentiates() {
        let device = Device::flex().autodiff();
        let pts = [[0.03f32, 0.5, 0.97], [0.31, 0.72, 0.0]];
        let flat: Vec<f32> = pts.iter().flatten().copied().collect();
        let x = Tensor::<2>::from_data(TensorData::new(flat, [2, 3]), &device).require_grad();
        let y = one_blob_tensor(x.clone(), 16);
        assert_eq!(y.dims(), [2, 48]);
        let v: Vec<f32> = y.to_data().try_to_vec().unwrap();
        for (i, p) in pts.iter().enumerate() {
            for d in 0..3 {
                let r = crate::encoding::one_blob(f64::from(p[d]), 16);
                for k in 0..16 {
                    assert!((f64::from(v[i * 48 + d * 16 + k]) - r[k]).abs() < 1e-5);
                }
            }
        }
        // d(bin 3 of x_0)/dx_0 against central differences of the reference.
        let bin = y.narrow(1, 3, 1).sum();
        let g: Vec<f32> = x
            .grad(&bin.backward())
            .unwrap()
            .to_data()
            .try_to_vec()
            .unwrap();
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
        let device = Device::flex();
        let d = Decoders::new(32, 48, &DecoderConfig::default(), &device);
        assert!(d.sdf_hidden.bias.is_none() && d.color_out.bias.is_none());
        assert_eq!(d.num_params(), 80 * 32 + 32 * 16 + 63 * 32 + 32 * 3);
        let (sdf, rgb) = d.forward(
            Tensor::zeros([5, 32], &device),
            Tensor::ones([5, 48], &device),
        );
        assert_eq!((sdf.dims(), rgb.dims()), ([5, 1], [5, 3]));
        let c: Vec<f32> = rgb.to_data().try_to_vec().unwrap();
        assert!(c.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
