//! The visual branch's pieces (METHOD-SOURCES.md §4.1): ResNet-18 basic blocks with
//! GroupNorm, and the decoder's bilinear x2 upsampling (align_corners = true, as
//! PointMBF's `F.interpolate`).

use tch::Tensor;

use super::init::Init;
use super::params::{Conv2d, GroupNorm, Params};

/// conv + GroupNorm + ReLU (`name.conv`, `name.norm`).
#[derive(Clone, Copy, Debug)]
pub struct ConvNormRelu {
    conv: Conv2d,
    norm: GroupNorm,
}

impl ConvNormRelu {
    /// `i -> o` with a `k x k` kernel.
    pub fn new(init: &mut Init, name: &str, i: usize, o: usize, k: usize, groups: usize) -> Self {
        ConvNormRelu {
            conv: init.conv2d(&format!("{name}.conv"), i, o, k, 1),
            norm: init.group_norm(&format!("{name}.norm"), groups, o),
        }
    }

    /// The block.
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        self.norm.forward(p, &self.conv.forward(p, x)).relu()
    }
}

/// ResNet's basic block (two 3x3 convolutions, GroupNorm, identity or 1x1 projection
/// shortcut: `name.shortcut.0` the convolution, `name.shortcut.1` its norm, as an
/// `nn.Sequential`).
#[derive(Clone, Copy, Debug)]
pub struct BasicBlock {
    conv1: Conv2d,
    norm1: GroupNorm,
    conv2: Conv2d,
    norm2: GroupNorm,
    shortcut: Option<(Conv2d, GroupNorm)>,
}

impl BasicBlock {
    /// `i -> o`, the first convolution with `stride`.
    pub fn new(
        init: &mut Init,
        name: &str,
        (i, o): (usize, usize),
        stride: usize,
        groups: usize,
    ) -> Self {
        let conv1 = init.conv2d(&format!("{name}.conv1"), i, o, 3, stride);
        let norm1 = init.group_norm(&format!("{name}.norm1"), groups, o);
        let conv2 = init.conv2d(&format!("{name}.conv2"), o, o, 3, 1);
        let norm2 = init.group_norm(&format!("{name}.norm2"), groups, o);
        let shortcut = (stride != 1 || i != o).then(|| {
            (
                init.conv2d(&format!("{name}.shortcut.0"), i, o, 1, stride),
                init.group_norm(&format!("{name}.shortcut.1"), groups, o),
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
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        let y = self.norm1.forward(p, &self.conv1.forward(p, x)).relu();
        let y = self.norm2.forward(p, &self.conv2.forward(p, &y));
        let s = match &self.shortcut {
            Some((conv, norm)) => norm.forward(p, &conv.forward(p, x)),
            None => x.shallow_clone(),
        };
        (y + s).relu()
    }
}

/// Bilinear x2 upsampling of `[b, c, h, w]` (align_corners = true).
pub fn upsample2(x: &Tensor) -> Tensor {
    let (_, _, h, w) = x.size4().expect("an image batch");
    x.upsample_bilinear2d([2 * h, 2 * w], true, None, None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use field::tensor::{from_host, to_host};
    use tch::Device;

    #[test]
    fn aligned_upsampling_keeps_the_corners_and_interpolates_linearly() {
        let x = from_host(&[0.0, 3.0], &[1, 1, 1, 2], Device::Cpu);
        let y = to_host(&upsample2(&x));
        // Width 2 -> 4: samples at 0, 1/3, 2/3, 1 of the input span; height 1 -> 2 copies.
        let row = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(y.len(), 8);
        for (got, want) in y.iter().zip(row.iter().chain(row.iter())) {
            assert!((got - want).abs() < 1e-6, "{y:?}");
        }
    }
}
