//! The visual branch's pieces (METHOD-SOURCES.md §4.1): ResNet-18 basic blocks with
//! GroupNorm, and the decoder's bilinear x2 upsampling (align_corners = true, as
//! PointMBF) written as two matrix products `A_h X A_w^T`, which every backend
//! differentiates (LEARNING.md).

use burn::module::Module;
use burn::nn::GroupNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::init::Init;

/// conv 3x3 + GroupNorm + ReLU.
#[derive(Module, Debug)]
pub struct ConvNormRelu {
    conv: Conv2d,
    norm: GroupNorm,
}

impl ConvNormRelu {
    /// `i -> o` with a `k x k` kernel.
    pub fn new(init: &mut Init, i: usize, o: usize, k: usize, groups: usize) -> Self {
        ConvNormRelu {
            conv: init.conv2d(i, o, k, 1, false),
            norm: init.group_norm(groups, o),
        }
    }

    /// The block.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.norm.forward(self.conv.forward(x)))
    }
}

/// ResNet's basic block (two 3x3 convolutions, GroupNorm, identity or 1x1 projection
/// shortcut).
#[derive(Module, Debug)]
pub struct BasicBlock {
    conv1: Conv2d,
    norm1: GroupNorm,
    conv2: Conv2d,
    norm2: GroupNorm,
    shortcut: Option<(Conv2d, GroupNorm)>,
}

impl BasicBlock {
    /// `i -> o`, the first convolution with `stride`.
    pub fn new(init: &mut Init, i: usize, o: usize, stride: usize, groups: usize) -> Self {
        let conv1 = init.conv2d(i, o, 3, stride, false);
        let norm1 = init.group_norm(groups, o);
        let conv2 = init.conv2d(o, o, 3, 1, false);
        let norm2 = init.group_norm(groups, o);
        let shortcut = (stride != 1 || i != o).then(|| {
            (
                init.conv2d(i, o, 1, stride, false),
                init.group_norm(groups, o),
            )
        });
        BasicBlock {
            conv1,
            norm1,
            conv2,
            norm2,
            shortcut,
        }
    }

    /// The block.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = relu(self.norm1.forward(self.conv1.forward(x.clone())));
        let y = self.norm2.forward(self.conv2.forward(y));
        let s = match &self.shortcut {
            Some((conv, norm)) => norm.forward(conv.forward(x)),
            None => x,
        };
        relu(y + s)
    }
}

/// The `[2n, n]` matrix of a bilinear x2 upsampling with aligned corners: output `i`
/// samples input `i (n - 1) / (2n - 1)`.
pub fn upsample_matrix(n: usize) -> Vec<f32> {
    let out = 2 * n;
    let mut a = vec![0f32; out * n];
    for i in 0..out {
        let src = if n == 1 {
            0.0
        } else {
            i as f64 * (n - 1) as f64 / (out - 1) as f64
        };
        let lo = (src.floor() as usize).min(n - 1);
        let hi = (lo + 1).min(n - 1);
        let w = (src - lo as f64) as f32;
        a[i * n + lo] += 1.0 - w;
        a[i * n + hi] += w;
    }
    a
}

/// Bilinear x2 upsampling of `[b, c, h, w]` (align_corners = true).
pub fn upsample2(x: Tensor<4>, device: &Device) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let a_w = Tensor::<2>::from_data(TensorData::new(upsample_matrix(w), [2 * w, w]), device);
    let a_h = Tensor::<3>::from_data(TensorData::new(upsample_matrix(h), [1, 2 * h, h]), device);
    let y = x.reshape([b * c * h, w]).matmul(a_w.transpose());
    let y = y.reshape([b * c, h, 2 * w]);
    a_h.matmul(y).reshape([b, c, 2 * h, 2 * w])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_upsampling_keeps_the_corners_and_interpolates_linearly() {
        let device = Device::flex();
        let x = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 3.0], [1, 1, 1, 2]), &device);
        let y: Vec<f32> = upsample2(x, &device).to_data().try_to_vec().unwrap();
        // Width 2 -> 4: samples at 0, 1/3, 2/3, 1 of the input span; height 1 -> 2 copies.
        let row = [0.0, 1.0, 2.0, 3.0];
        for (got, want) in y.iter().zip(row.iter().chain(row.iter())) {
            assert!((got - want).abs() < 1e-6, "{y:?}");
        }
    }
}
