//! Small building blocks shared by both branches: the point-domain normalisation
//! (KPFCN's "batch norm", which is an instance norm over all points of the stacked
//! batch, per channel, without affine terms or running statistics), LeakyReLU(0.1),
//! unary blocks, and row gathers with a zero "shadow" row.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::leaky_relu;
use burn::tensor::{Int, Tensor, TensorData};

use super::init::Init;

/// KPFCN's LeakyReLU slope.
pub const LEAKY_SLOPE: f64 = 0.1;

/// `(x - mean) / sqrt(var + 1e-5)` per column over all rows (biased variance).
pub fn point_norm(x: Tensor<2>) -> Tensor<2> {
    let mean = x.clone().mean_dim(0);
    let centred = x - mean;
    let var = centred.clone().powi_scalar(2).mean_dim(0);
    centred / (var + 1e-5).sqrt()
}

/// Rows `index` of `x`, where index `x.rows()` (the shadow) gives a zero row.
pub fn gather_rows(x: Tensor<2>, index: &[i64]) -> Tensor<2> {
    let [n, c] = x.dims();
    let device = x.device();
    let padded = Tensor::cat(vec![x, Tensor::zeros([1, c], &device)], 0);
    debug_assert!(index.iter().all(|&i| i >= 0 && i as usize <= n));
    let idx = Tensor::<1, Int>::from_data(TensorData::new(index.to_vec(), [index.len()]), &device);
    padded.select(0, idx)
}

/// KPFCN's unary block: linear without bias, then (optionally) the point norm and
/// LeakyReLU.
#[derive(Module, Debug)]
pub struct Unary {
    linear: Linear,
    activated: bool,
}

impl Unary {
    /// `i -> o`, normalised and activated when `activated`.
    pub fn new(init: &mut Init, i: usize, o: usize, activated: bool) -> Self {
        Unary {
            linear: init.linear(i, o, false),
            activated,
        }
    }

    /// `[n, i] -> [n, o]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = point_norm(self.linear.forward(x));
        if self.activated {
            leaky_relu(y, LEAKY_SLOPE)
        } else {
            y
        }
    }
}
