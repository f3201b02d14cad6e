//! The geometric branch's blocks (KPFCN, METHOD-SOURCES.md §4.2): the simple KPConv
//! block, the ResNet bottleneck (strided or not), max pooling and nearest upsampling.

use burn::module::Module;
use burn::tensor::Tensor;
use burn::tensor::activation::leaky_relu;

use super::init::Init;
use super::input::Neighbourhood;
use super::kpconv::KpConv;
use super::layers::{LEAKY_SLOPE, Unary, gather_rows, point_norm};

/// KPConv + norm + LeakyReLU.
#[derive(Module, Debug)]
pub struct SimpleBlock {
    conv: KpConv,
}

impl SimpleBlock {
    /// `i -> o` at the layer's `radius` and kernel `extent`.
    pub fn new(init: &mut Init, i: usize, o: usize, radius: f32, extent: f32, seed: u64) -> Self {
        SimpleBlock {
            conv: KpConv::new(init, i, o, radius, extent, seed),
        }
    }

    /// The block over the layer's own neighbourhood.
    pub fn forward(&self, x: Tensor<2>, hood: &Neighbourhood) -> Tensor<2> {
        leaky_relu(point_norm(self.conv.forward(x, hood)), LEAKY_SLOPE)
    }
}

/// KPFCN's `resnetb` / `resnetb_strided`: unary to `o / 4`, KPConv, norm + LeakyReLU,
/// unary to `o` without activation, plus the shortcut (max-pooled over the pool
/// neighbours when strided, projected when the widths differ), then LeakyReLU.
#[derive(Module, Debug)]
pub struct ResnetBlock {
    reduce: Unary,
    conv: KpConv,
    expand: Unary,
    shortcut: Option<Unary>,
    strided: bool,
}

impl ResnetBlock {
    /// `i -> o`; `strided` blocks map layer `l` onto layer `l + 1`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        init: &mut Init,
        i: usize,
        o: usize,
        radius: f32,
        extent: f32,
        strided: bool,
        seed: u64,
    ) -> Self {
        let mid = (o / 4).max(1);
        ResnetBlock {
            reduce: Unary::new(init, i, mid, true),
            conv: KpConv::new(init, mid, mid, radius, extent, seed),
            expand: Unary::new(init, mid, o, false),
            shortcut: (i != o).then(|| Unary::new(init, i, o, false)),
            strided,
        }
    }

    /// The block: `hood` is the layer's convolution neighbourhood, or the pool
    /// neighbourhood when strided.
    pub fn forward(&self, x: Tensor<2>, hood: &Neighbourhood) -> Tensor<2> {
        let y = self.reduce.forward(x.clone());
        let y = leaky_relu(point_norm(self.conv.forward(y, hood)), LEAKY_SLOPE);
        let y = self.expand.forward(y);
        let s = if self.strided { max_pool(x, hood) } else { x };
        let s = match &self.shortcut {
            Some(u) => u.forward(s),
            None => s,
        };
        leaky_relu(y + s, LEAKY_SLOPE)
    }
}

/// Max over each query's neighbours (the shadow contributes a zero row).
pub fn max_pool(x: Tensor<2>, hood: &Neighbourhood) -> Tensor<2> {
    let [_, c] = x.dims();
    let n = &hood.neighbours;
    gather_rows(x, &n.index)
        .reshape([n.queries, n.k, c])
        .max_dim(1)
        .reshape([n.queries, c])
}
