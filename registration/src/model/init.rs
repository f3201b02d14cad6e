//! Seeded initialisation: every weight is drawn from one ChaCha stream in construction
//! order, as PyTorch initialises the layers PointMBF uses (uniform in
//! `+-1 / sqrt(fan_in)`, which is `kaiming_uniform(a = sqrt 5)`), and every parameter
//! gets a parameter id from a counter, so the same seed and configuration give the same
//! model, bit for bit, and the same ids (optimiser state is keyed by them).

use burn::module::{Param, ParamId};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The source of a model's initial weights.
pub struct Init {
    rng: ChaCha8Rng,
    next_id: u64,
    device: Device,
}

impl Init {
    /// A stream from `seed` on `device`.
    pub fn new(seed: u64, device: &Device) -> Self {
        Init {
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_id: 1,
            device: device.clone(),
        }
    }

    /// The device parameters are created on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn id(&mut self) -> ParamId {
        let id = ParamId::from(self.next_id);
        self.next_id += 1;
        id
    }

    /// A parameter of `shape` drawn uniformly in `+-bound`.
    pub fn uniform<const D: usize>(&mut self, shape: [usize; D], bound: f32) -> Param<Tensor<D>> {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|_| self.rng.random_range(-bound..=bound))
            .collect();
        let mut param =
            Param::from_tensor(Tensor::from_data(TensorData::new(v, shape), &self.device));
        param.id = self.id();
        param
    }

    /// A constant parameter.
    pub fn constant<const D: usize>(&mut self, shape: [usize; D], value: f32) -> Param<Tensor<D>> {
        let mut param = Param::from_tensor(Tensor::full(shape, value, &self.device));
        param.id = self.id();
        param
    }

    /// `nn.Linear(i, o)` (weights `[i, o]` as burn stores them).
    pub fn linear(&mut self, i: usize, o: usize, bias: bool) -> Linear {
        let mut layer = LinearConfig::new(i, o)
            .with_bias(bias)
            .init(&Device::flex());
        let bound = 1.0 / (i as f32).sqrt();
        layer.weight = self.uniform([i, o], bound);
        layer.bias = bias.then(|| self.uniform([o], bound));
        layer
    }

    /// `nn.Conv2d(i, o, k, stride, padding = k / 2)`.
    pub fn conv2d(&mut self, i: usize, o: usize, k: usize, stride: usize, bias: bool) -> Conv2d {
        let mut conv = Conv2dConfig::new([i, o], [k, k])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
            .with_bias(bias)
            .init(&Device::flex());
        let bound = 1.0 / ((i * k * k) as f32).sqrt();
        conv.weight = self.uniform([o, i, k, k], bound);
        conv.bias = bias.then(|| self.uniform([o], bound));
        conv
    }

    /// `nn.GroupNorm(groups, channels)` with unit scale and zero shift.
    pub fn group_norm(&mut self, groups: usize, channels: usize) -> GroupNorm {
        let mut norm = GroupNormConfig::new(groups.min(channels), channels).init(&Device::flex());
        norm.gamma = Some(self.constant([channels], 1.0));
        norm.beta = Some(self.constant([channels], 0.0));
        norm
    }
}
