//! The two-branch registration model of PointMBF / F2M-Reg (METHOD.md §2,
//! METHOD-SOURCES.md §4): a ResNet-18 U-Net on the image and a 3-layer KPFCN on the
//! back-projected points, fused after every encoder stage and once in the decoder, and
//! a head that concatenates each pixel's image feature with the feature of its nearest
//! point and maps the pair to an L2-normalised descriptor.
//!
//! Conventions: the input is a batch of views (UR&R's 128x128 frames, see [`input`]);
//! the output is one descriptor per pixel, `[views * 128², feature_dim]`, row-major per
//! view; pixels without depth get descriptors too and are masked when matching. The
//! model runs on any libtorch device; [`RegistrationModel::describe`] runs it without a
//! graph, [`RegistrationModel::forward`] inside one (training). All weights come from
//! [`ModelConfig::seed`]; their names and layouts are PyTorch's ([`params`]), so a
//! checkpoint loads into a plain PyTorch module (`registration/reference/`).

pub mod export;
pub mod fusion;
pub mod geometric;
pub mod init;
pub mod input;
pub mod kpconv;
pub mod layers;
pub mod params;
pub mod visual;

use field::tensor::{from_host, sum_dim};
use tch::{Device, Kind, Tensor};

use fusion::{Fusion, pixel_rows};
use geometric::{ResnetBlock, SimpleBlock};
use init::Init;
use input::{LEVELS, ModelInput, conv_radius_m};
use layers::gather_rows;
use params::{Conv2d, GroupNorm, Linear, Params};
use visual::{BasicBlock, ConvNormRelu, upsample2};

/// The model's architecture and its geometry settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Side of the square input (UR&R: 128).
    pub image_size: usize,
    /// Image channels of the first stage (doubling per stage; paper 64).
    pub image_channels: usize,
    /// Point channels of the first layer (doubling per layer; paper 128).
    pub point_channels: usize,
    /// Output descriptor width (32).
    pub feature_dim: usize,
    /// GroupNorm groups (32).
    pub norm_groups: usize,
    /// First voxel size, metres (2.5 cm; the next layers double it).
    pub voxel_m: f64,
    /// Neighbour limits of the three KPConv layers (PointMBF's ScanNet test limits).
    pub neighbour_limits: [usize; 3],
    /// Pixels pooled per point by i2p (16 in training, 32 at test in PointMBF).
    pub k_v2g: usize,
    /// Seed of the weights and kernel points.
    pub seed: u64,
}

impl ModelConfig {
    /// The paper's model (METHOD.md §2): 64 image and 128 point channels.
    pub fn paper() -> Self {
        ModelConfig {
            image_size: 128,
            image_channels: 64,
            point_channels: 128,
            feature_dim: 32,
            norm_groups: 32,
            voxel_m: 0.025,
            neighbour_limits: [30, 30, 35],
            k_v2g: 16,
            seed: 0,
        }
    }

    /// The same architecture at a quarter of the widths (16 image, 32 point channels,
    /// 8 groups) on points voxelised at 5 cm (a quarter of the points of 2.5 cm at
    /// 128x128): about 1/16 of the convolution cost, for CPU training runs and tests.
    pub fn compact() -> Self {
        ModelConfig {
            image_channels: 16,
            point_channels: 32,
            norm_groups: 8,
            voxel_m: 0.05,
            ..ModelConfig::paper()
        }
    }

    /// Checks the widths against the GroupNorm groups.
    pub fn validate(&self) -> Result<(), ModelConfigError> {
        if !self.image_size.is_multiple_of(1 << (LEVELS - 1)) || self.image_size == 0 {
            return Err(ModelConfigError::ImageSize(self.image_size));
        }
        for c in [self.image_channels, self.feature_dim] {
            if c == 0 || c % self.norm_groups.min(c) != 0 {
                return Err(ModelConfigError::Groups {
                    channels: c,
                    groups: self.norm_groups,
                });
            }
        }
        if self.point_channels < 4 || self.voxel_m <= 0.0 || self.k_v2g == 0 {
            return Err(ModelConfigError::PointBranch);
        }
        Ok(())
    }
}

/// What [`ModelConfig::validate`] refuses.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ModelConfigError {
    /// An image size the U-Net's levels cannot halve down to.
    #[error("image_size {0} must be a positive multiple of 4")]
    ImageSize(usize),
    /// A width that GroupNorm cannot split.
    #[error("{channels} channels are not divisible into {groups} groups")]
    Groups {
        /// The width.
        channels: usize,
        /// `norm_groups`.
        groups: usize,
    },
    /// The point branch's settings.
    #[error("point_channels >= 4, voxel_m > 0 and k_v2g >= 1 are required")]
    PointBranch,
}

/// The model: its layers and the named tensors they read ([`params`]). A clone has its
/// own copies of the tensors (see [`Params`]'s `Clone`).
#[derive(Clone, Debug)]
pub struct RegistrationModel {
    params: Params,
    stem: ConvNormRelu,
    image_stages: Vec<[BasicBlock; 2]>,
    up: [ConvNormRelu; 2],
    out_conv: Conv2d,
    out_norm: GroupNorm,
    point_simple: SimpleBlock,
    point_stages: Vec<Vec<ResnetBlock>>,
    point_up: layers::Unary,
    point_last: Linear,
    fusions: Vec<Fusion>,
    decoder_fusion: Fusion,
    head: Linear,
    feature_dim: usize,
    device: Device,
}

impl RegistrationModel {
    /// A freshly initialised model (weights from `config.seed`) on `device`.
    pub fn new(config: &ModelConfig, device: Device) -> Self {
        config.validate().expect("valid model config");
        let mut seeded = Init::new(config.seed, device);
        let init = &mut seeded;
        let g = config.norm_groups;
        let (c0, p0, f) = (
            config.image_channels,
            config.point_channels,
            config.feature_dim,
        );
        // KPConv extent = 0.8 x radius (KP_extent 2.0 x cell, radius 2.5 x cell).
        let geometry = |l: usize| (conv_radius_m(config, l), 0.8 * conv_radius_m(config, l));
        let kseed = |l: usize, b: u64| config.seed ^ (0x6b70_0000 + 16 * l as u64 + b);
        // Construction order is the order of the seeded draws: it must not change.
        let stem = ConvNormRelu::new(init, "stem", 3, c0, 3, g);
        let image_stages = (0..LEVELS)
            .map(|l| {
                let (i, o) = if l == 0 {
                    (c0, c0)
                } else {
                    (c0 << (l - 1), c0 << l)
                };
                let name = |b: usize| format!("image_stages.{l}.{b}");
                [
                    BasicBlock::new(init, &name(0), (i, o), if l == 0 { 1 } else { 2 }, g),
                    BasicBlock::new(init, &name(1), (o, o), 1, g),
                ]
            })
            .collect();
        let point_simple =
            SimpleBlock::new(init, "point_simple", (1, p0 / 2), geometry(0), kseed(0, 0));
        let point_stages = (0..LEVELS)
            .map(|l| {
                let name = |b: usize| format!("point_stages.{l}.{b}");
                if l == 0 {
                    vec![ResnetBlock::new(
                        init,
                        &name(0),
                        (p0 / 2, p0),
                        geometry(0),
                        false,
                        kseed(0, 1),
                    )]
                } else {
                    let (i, o) = (p0 << (l - 1), p0 << l);
                    vec![
                        ResnetBlock::new(
                            init,
                            &name(0),
                            (i, i),
                            geometry(l - 1),
                            true,
                            kseed(l, 0),
                        ),
                        ResnetBlock::new(init, &name(1), (i, o), geometry(l), false, kseed(l, 1)),
                        ResnetBlock::new(init, &name(2), (o, o), geometry(l), false, kseed(l, 2)),
                    ]
                }
            })
            .collect();
        let fusions = (0..LEVELS)
            .map(|l| Fusion::new(init, &format!("fusions.{l}"), c0 << l, p0 << l, g))
            .collect();
        let up = [
            ConvNormRelu::new(init, "up.0", 4 * c0 + 2 * c0, 2 * c0, 3, g),
            ConvNormRelu::new(init, "up.1", 2 * c0 + c0, c0, 3, g),
        ];
        let out_conv = init.conv2d("out_conv", c0, f, 1, 1);
        let out_norm = init.group_norm("out_norm", g, f);
        let point_up = layers::Unary::new(init, "point_up", 4 * p0 + 2 * p0, 2 * p0, true);
        let point_last = init.linear("point_last", 2 * p0 + p0, f, false);
        let decoder_fusion = Fusion::new(init, "decoder_fusion", 2 * c0, 2 * p0, g);
        let head = init.linear("head", 2 * f, f, true);
        let params = seeded.finish();
        RegistrationModel {
            params,
            stem,
            image_stages,
            up,
            out_conv,
            out_norm,
            point_simple,
            point_stages,
            point_up,
            point_last,
            fusions,
            decoder_fusion,
            head,
            feature_dim: f,
            device,
        }
    }

    /// Output descriptor width.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The device the weights are on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The named tensors (read them, save them, step them).
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The named tensors, to replace them (an optimiser step, a checkpoint).
    pub fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }

    /// Unit descriptors `[views * side², feature_dim]` for `input`, without building a
    /// graph (inference).
    pub fn describe(&self, input: &ModelInput) -> Tensor {
        tch::no_grad(|| self.forward(input))
    }

    /// Unit descriptors `[views * side², feature_dim]` for `input`, in the autodiff
    /// graph of the trainable tensors.
    pub fn forward(&self, input: &ModelInput) -> Tensor {
        let p = &self.params;
        let (v, s) = (input.views, input.side);
        let image = from_host(&input.image, &[v, 3, s, s], self.device);
        let n0 = input.layers[0].points.len() as i64;
        let ones = Tensor::ones([n0, 1], (Kind::Float, self.device));
        // Encoder.
        let mut x = self.stem.forward(p, &image);
        let mut q = self.point_simple.forward(p, &ones, &input.conv[0]);
        let mut image_skips = Vec::with_capacity(LEVELS);
        let mut point_skips = Vec::with_capacity(LEVELS);
        for l in 0..LEVELS {
            for block in &self.image_stages[l] {
                x = block.forward(p, &x);
            }
            for (b, block) in self.point_stages[l].iter().enumerate() {
                let hood = if l > 0 && b == 0 {
                    &input.pool[l - 1]
                } else {
                    &input.conv[l]
                };
                q = block.forward(p, &q, hood);
            }
            let (fx, fq) = self.fusions[l].forward(p, &x, &q, &input.p2i[l], &input.i2p[l]);
            image_skips.push(fx.shallow_clone());
            point_skips.push(fq.shallow_clone());
            x = fx;
            q = fq;
        }
        // Decoder, level 1.
        let y = upsample2(&x);
        let y = self.up[0].forward(p, &Tensor::cat(&[&y, &image_skips[1]], 1));
        let r = gather_rows(&q, &input.upsample[1]);
        let r = self
            .point_up
            .forward(p, &Tensor::cat(&[&r, &point_skips[1]], 1));
        let (y, r) = self
            .decoder_fusion
            .forward(p, &y, &r, &input.p2i[1], &input.i2p[1]);
        // Level 0.
        let y = upsample2(&y);
        let y = self.up[1].forward(p, &Tensor::cat(&[&y, &image_skips[0]], 1));
        let y = self.out_norm.forward(p, &self.out_conv.forward(p, &y));
        let r = gather_rows(&r, &input.upsample[0]);
        let r = self
            .point_last
            .forward(p, &Tensor::cat(&[&r, &point_skips[0]], 1));
        // Head: [image feature | nearest point's feature] -> descriptor.
        let pix = pixel_rows(&y);
        let pts = gather_rows(&r, &input.p2i[0]);
        let d = self.head.forward(p, &Tensor::cat(&[&pix, &pts], 1));
        let norm = sum_dim(&d.square(), 1).sqrt().clamp_min(1e-12).unsqueeze(1);
        d / norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_the_layers_cannot_build_are_refused_by_reason() {
        assert_eq!(ModelConfig::paper().validate(), Ok(()));
        assert_eq!(ModelConfig::compact().validate(), Ok(()));
        let odd = ModelConfig {
            image_size: 126,
            ..ModelConfig::compact()
        };
        assert_eq!(odd.validate(), Err(ModelConfigError::ImageSize(126)));
        let groups = ModelConfig {
            feature_dim: 30,
            norm_groups: 8,
            ..ModelConfig::compact()
        };
        assert_eq!(
            groups.validate().unwrap_err().to_string(),
            "30 channels are not divisible into 8 groups"
        );
        let voxel = ModelConfig {
            voxel_m: 0.0,
            ..ModelConfig::compact()
        };
        assert_eq!(voxel.validate(), Err(ModelConfigError::PointBranch));
    }
}
