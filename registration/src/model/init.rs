//! Seeded initialisation: every weight is drawn from one ChaCha stream in construction
//! order, as PyTorch initialises the layers PointMBF uses (uniform in
//! `+-1 / sqrt(fan_in)`, which is `kaiming_uniform(a = sqrt 5)`), so the same seed and
//! configuration give the same model, bit for bit. A linear layer's values are drawn in
//! `[in, out]` order (the order of the toolkit's first, burn-based model, so a seed
//! still gives the same network) and stored transposed, as PyTorch's `[out, in]`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

use super::params::{Conv2d, GroupNorm, Linear, Params, Slot};

/// The source of a model's initial weights, and the parameters it has made.
pub struct Init {
    rng: ChaCha8Rng,
    device: Device,
    params: Params,
}

impl Init {
    /// A stream from `seed`; parameters are made on `device`.
    pub fn new(seed: u64, device: Device) -> Self {
        Init {
            rng: ChaCha8Rng::seed_from_u64(seed),
            device,
            params: Params::new(),
        }
    }

    /// The parameters made so far.
    pub fn finish(self) -> Params {
        self.params
    }

    fn draw(&mut self, n: usize, bound: f32) -> Vec<f32> {
        (0..n)
            .map(|_| self.rng.random_range(-bound..=bound))
            .collect()
    }

    fn tensor(&self, values: &[f32], shape: &[i64]) -> Tensor {
        Tensor::from_slice(values)
            .reshape(shape)
            .to_device(self.device)
    }

    /// A trainable parameter `name` of `shape` drawn uniformly in `+-bound`.
    pub fn uniform(&mut self, name: &str, shape: &[i64], bound: f32) -> Slot {
        let n = shape.iter().product::<i64>() as usize;
        let values = self.draw(n, bound);
        let t = self.tensor(&values, shape);
        self.params.push(name.into(), t, true)
    }

    /// A trainable constant parameter.
    pub fn constant(&mut self, name: &str, shape: &[i64], value: f32) -> Slot {
        let n = shape.iter().product::<i64>() as usize;
        let t = self.tensor(&vec![value; n], shape);
        self.params.push(name.into(), t, true)
    }

    /// A buffer: saved with the weights, never trained.
    pub fn buffer(&mut self, name: &str, values: &[f32], shape: &[i64]) -> Slot {
        let t = self.tensor(values, shape);
        self.params.push(name.into(), t, false)
    }

    /// `nn.Linear(i, o)` named `name` (`name.weight`, `name.bias`).
    pub fn linear(&mut self, name: &str, i: usize, o: usize, bias: bool) -> Linear {
        let bound = 1.0 / (i as f32).sqrt();
        let in_out = self.draw(i * o, bound);
        let out_in: Vec<f32> = (0..o)
            .flat_map(|r| (0..i).map(move |c| (r, c)))
            .map(|(r, c)| in_out[c * o + r])
            .collect();
        let t = self.tensor(&out_in, &[o as i64, i as i64]);
        let weight = self.params.push(format!("{name}.weight"), t, true);
        let bias = bias.then(|| self.uniform(&format!("{name}.bias"), &[o as i64], bound));
        Linear { weight, bias }
    }

    /// `nn.Conv2d(i, o, k, stride, padding = k / 2, bias = False)` named `name`.
    pub fn conv2d(&mut self, name: &str, i: usize, o: usize, k: usize, stride: usize) -> Conv2d {
        let bound = 1.0 / ((i * k * k) as f32).sqrt();
        let (i, o, k) = (i as i64, o as i64, k as i64);
        Conv2d {
            weight: self.uniform(&format!("{name}.weight"), &[o, i, k, k], bound),
            stride: stride as i64,
            padding: k / 2,
        }
    }

    /// `nn.GroupNorm(groups, channels)` named `name`, unit scale and zero shift.
    pub fn group_norm(&mut self, name: &str, groups: usize, channels: usize) -> GroupNorm {
        let c = channels as i64;
        GroupNorm {
            groups: groups.min(channels) as i64,
            weight: self.constant(&format!("{name}.weight"), &[c], 1.0),
            bias: self.constant(&format!("{name}.bias"), &[c], 0.0),
        }
    }
}
