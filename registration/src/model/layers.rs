//! Small building blocks shared by both branches: the point-domain normalisation
//! (KPFCN's "batch norm", which is an instance norm over all points of the stacked
//! batch, per channel, without affine terms or running statistics), LeakyReLU(0.1),
//! unary blocks, and row gathers with a zero "shadow" row.

use tch::{Kind, Tensor};

use field::tensor::indices;

use super::init::Init;
use super::params::{Linear, Params};

/// KPFCN's LeakyReLU slope.
pub const LEAKY_SLOPE: f64 = 0.1;

/// LeakyReLU with KPFCN's slope (`prelu` with a fixed weight: tch's `leaky_relu` has
/// PyTorch's default slope, 0.01).
pub fn leaky_relu(x: &Tensor) -> Tensor {
    let slope = Tensor::from_slice(&[LEAKY_SLOPE as f32]).to_device(x.device());
    x.prelu(&slope)
}

/// `(x - mean) / sqrt(var + 1e-5)` per column over all rows (biased variance): libtorch's
/// batch norm in training mode without affine terms or running statistics, one fused
/// kernel each way.
pub fn point_norm(x: &Tensor) -> Tensor {
    x.batch_norm(None::<Tensor>, None, None, None, true, 0.0, 1e-5, true)
}

/// [`point_norm`] written out, the reference its test compares with.
#[cfg(test)]
fn point_norm_reference(x: &Tensor) -> Tensor {
    let mean = x.mean_dim(0, true, Kind::Float);
    let centred = x - mean;
    let var = centred.square().mean_dim(0, true, Kind::Float);
    centred / (var + 1e-5).sqrt()
}

/// Rows `index` of `x`, where index `x.rows()` (the shadow) gives a zero row.
pub fn gather_rows(x: &Tensor, index: &[i64]) -> Tensor {
    let (n, c) = x.size2().expect("a matrix");
    debug_assert!(index.iter().all(|&i| i >= 0 && i <= n));
    let shadow = Tensor::zeros([1, c], (Kind::Float, x.device()));
    Tensor::cat(&[x, &shadow], 0).index_select(0, &indices(index, x.device()))
}

/// The maximum over each query's `k` neighbour rows of `x` (`index`: `queries * k`
/// rows, the shadow index `x.rows()` a zero row), as `gather_rows(x, index)` reshaped to
/// `[queries, k, c]` and maxed over `k` (KPConv's `torch.max(x, dim=1)[0]`: the gradient
/// goes to the maximal row), without materialising the gathered rows: libtorch's
/// `embedding_bag` in max mode over bags of `k`.
pub fn max_rows(x: &Tensor, index: &[i64], k: usize) -> Tensor {
    let (n, c) = x.size2().expect("a matrix");
    debug_assert!(index.iter().all(|&i| i >= 0 && i <= n));
    debug_assert_eq!(index.len() % k.max(1), 0);
    let queries = (index.len() / k.max(1)) as i64;
    let device = x.device();
    let shadow = Tensor::zeros([1, c], (Kind::Float, device));
    let table = Tensor::cat(&[x, &shadow], 0);
    let offsets = Tensor::arange_start_step(0, queries * k as i64, k as i64, (Kind::Int64, device));
    let (out, _, _, _) = Tensor::embedding_bag(
        &table,
        &indices(index, device),
        &offsets,
        false,
        2,
        false,
        None::<Tensor>,
        false,
    );
    out
}

/// KPFCN's unary block: linear without bias, then the point norm and (optionally)
/// LeakyReLU.
#[derive(Clone, Copy, Debug)]
pub struct Unary {
    linear: Linear,
    activated: bool,
}

impl Unary {
    /// `i -> o` named `name` (`name.linear.weight`), activated when `activated`.
    pub fn new(init: &mut Init, name: &str, i: usize, o: usize, activated: bool) -> Self {
        Unary {
            linear: init.linear(&format!("{name}.linear"), i, o, false),
            activated,
        }
    }

    /// `[n, i] -> [n, o]`.
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        self.finish(point_norm(&self.linear.forward(p, x)))
    }

    /// `forward(gather_rows(x, index))`, with the linear map applied before the gather
    /// (a row-wise map commutes with it; the shadow's zero row stays zero without a
    /// bias), so that fewer and narrower rows are gathered when `o < i` or rows repeat.
    pub fn forward_gathered(&self, p: &Params, x: &Tensor, index: &[i64]) -> Tensor {
        self.finish(point_norm(&gather_rows(&self.linear.forward(p, x), index)))
    }

    fn finish(&self, y: Tensor) -> Tensor {
        if self.activated { leaky_relu(&y) } else { y }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use field::tensor::{from_host, gradients, to_host};
    use tch::Device;

    /// The fused point norm equals the written-out formula, in value and gradient.
    #[test]
    fn point_norm_is_the_per_column_standardisation() {
        let x0: Vec<f32> = (0..40)
            .map(|i| ((i * 13 % 17) as f32 - 8.0) / 4.0)
            .collect();
        let x = from_host(&x0, &[10, 4], Device::Cpu).set_requires_grad(true);
        let w = from_host(
            &(0..40)
                .map(|i| ((i * 7 % 5) as f32 - 2.0) / 2.0)
                .collect::<Vec<_>>(),
            &[10, 4],
            Device::Cpu,
        );
        let (a, b) = (point_norm(&x), point_norm_reference(&x));
        let close = |u: &[f32], v: &[f32], what: &str| {
            for (p, q) in u.iter().zip(v) {
                assert!((p - q).abs() < 1e-5, "{what}: {u:?} vs {v:?}");
            }
        };
        close(&to_host(&a), &to_host(&b), "value");
        let ga = to_host(
            gradients(&(&a * &w).tanh().sum(Kind::Float), &[&x])[0]
                .as_ref()
                .unwrap(),
        );
        let gb = to_host(
            gradients(&(&b * &w).tanh().sum(Kind::Float), &[&x])[0]
                .as_ref()
                .unwrap(),
        );
        close(&ga, &gb, "gradient");
        assert!(ga.iter().map(|g| g.abs()).sum::<f32>() > 0.1);
    }

    /// `max_rows` gives what gathering, reshaping and maxing gives, in value and in
    /// gradient, with negative rows (where the shadow's zero row wins) and a query whose
    /// slots are all the shadow.
    #[test]
    fn max_rows_is_the_max_of_the_gathered_rows() {
        let x0: Vec<f32> = (0..12).map(|i| ((i * 7 % 11) as f32 - 6.0) / 3.0).collect();
        // 4 rows of 3; queries of k = 3, shadow index 4.
        let index = [0i64, 1, 2, 4, 4, 4, 3, 4, 2, 0, 3, 1];
        let x = from_host(&x0, &[4, 3], Device::Cpu).set_requires_grad(true);
        let weights = from_host(
            &(0..12).map(|i| 1.0 + i as f32).collect::<Vec<_>>(),
            &[4, 3],
            Device::Cpu,
        );
        let fast = max_rows(&x, &index, 3);
        let slow = gather_rows(&x, &index)
            .reshape([4, 3, 3])
            .max_dim(1, false)
            .0;
        assert_eq!(to_host(&fast), to_host(&slow));
        assert_eq!(&to_host(&fast)[3..6], &[0.0, 0.0, 0.0]);
        let g_fast = to_host(
            gradients(&(&fast * &weights).sum(Kind::Float), &[&x])[0]
                .as_ref()
                .unwrap(),
        );
        let g_slow = to_host(
            gradients(&(&slow * &weights).sum(Kind::Float), &[&x])[0]
                .as_ref()
                .unwrap(),
        );
        assert_eq!(g_fast, g_slow);
        assert!(g_fast.iter().sum::<f32>() > 1.0);
    }
}
