//! The geometric branch's blocks (KPFCN, METHOD-SOURCES.md §4.2): the simple KPConv
//! block, the ResNet bottleneck (strided or not), max pooling and nearest upsampling.

use tch::Tensor;

use super::init::Init;
use super::input::Neighbourhood;
use super::kpconv::KpConv;
use super::layers::{Unary, leaky_relu, max_rows, point_norm};
use super::params::Params;

/// KPConv + norm + LeakyReLU (`name.conv`).
#[derive(Clone, Debug)]
pub struct SimpleBlock {
    conv: KpConv,
}

impl SimpleBlock {
    /// `i -> o` at the layer's `radius` and kernel `extent`.
    pub fn new(
        init: &mut Init,
        name: &str,
        (i, o): (usize, usize),
        (radius, extent): (f32, f32),
        seed: u64,
    ) -> Self {
        SimpleBlock {
            conv: KpConv::new(
                init,
                &format!("{name}.conv"),
                (i, o),
                (radius, extent),
                seed,
            ),
        }
    }

    /// The block over the layer's own neighbourhood.
    pub fn forward(&self, p: &Params, x: &Tensor, hood: &Neighbourhood) -> Tensor {
        leaky_relu(&point_norm(&self.conv.forward(p, x, hood)))
    }
}

/// KPFCN's `resnetb` / `resnetb_strided`: unary to `o / 4`, KPConv, norm + LeakyReLU,
/// unary to `o` without activation, plus the shortcut (max-pooled over the pool
/// neighbours when strided, projected when the widths differ), then LeakyReLU.
/// Names: `name.reduce`, `name.conv`, `name.expand`, `name.shortcut`.
#[derive(Clone, Debug)]
pub struct ResnetBlock {
    reduce: Unary,
    conv: KpConv,
    expand: Unary,
    shortcut: Option<Unary>,
    strided: bool,
}

impl ResnetBlock {
    /// `i -> o`; `strided` blocks map layer `l` onto layer `l + 1`.
    pub fn new(
        init: &mut Init,
        name: &str,
        (i, o): (usize, usize),
        (radius, extent): (f32, f32),
        strided: bool,
        seed: u64,
    ) -> Self {
        let mid = (o / 4).max(1);
        ResnetBlock {
            reduce: Unary::new(init, &format!("{name}.reduce"), i, mid, true),
            conv: KpConv::new(
                init,
                &format!("{name}.conv"),
                (mid, mid),
                (radius, extent),
                seed,
            ),
            expand: Unary::new(init, &format!("{name}.expand"), mid, o, false),
            shortcut: (i != o).then(|| Unary::new(init, &format!("{name}.shortcut"), i, o, false)),
            strided,
        }
    }

    /// The block: `hood` is the layer's convolution neighbourhood, or the pool
    /// neighbourhood when strided.
    pub fn forward(&self, p: &Params, x: &Tensor, hood: &Neighbourhood) -> Tensor {
        let y = self.reduce.forward(p, x);
        let y = leaky_relu(&point_norm(&self.conv.forward(p, &y, hood)));
        let y = self.expand.forward(p, &y);
        let s = if self.strided {
            max_pool(x, hood)
        } else {
            x.shallow_clone()
        };
        let s = match &self.shortcut {
            Some(u) => u.forward(p, &s),
            None => s,
        };
        leaky_relu(&(y + s))
    }
}

/// Max over each query's neighbours (the shadow contributes a zero row), as KPConv's
/// `torch.max(x, dim=1)[0]`: the gradient goes to the maximal neighbour.
pub fn max_pool(x: &Tensor, hood: &Neighbourhood) -> Tensor {
    max_rows(x, &hood.neighbours.index, hood.neighbours.k)
}
