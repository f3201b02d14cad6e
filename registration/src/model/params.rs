//! The model's named tensors and the layers that read them.
//!
//! Every weight lives in one [`Params`] under its PyTorch `state_dict` name
//! (`stem.conv.weight`, `image_stages.1.0.shortcut.0.weight`, ...), in PyTorch's layouts:
//! `nn.Linear` `[out, in]`, `nn.Conv2d` `[out, in, k, k]`, `nn.GroupNorm` `weight` and
//! `bias`, KPConv `weights` `[K, in, out]` and its fixed `kernel_points` `[K, 3]`, which
//! are a buffer (saved, never trained). Layers hold [`Slot`]s into it, so the optimiser
//! sees one ordered list of trainable tensors and a checkpoint is the list with its names.

use tch::{Kind, Tensor};

/// A tensor's place in [`Params`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slot(usize);

/// Named tensors, in construction order.
#[derive(Debug)]
pub struct Params {
    names: Vec<String>,
    values: Vec<Tensor>,
    trainable: Vec<bool>,
}

/// Why a set of named tensors does not fit a model.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LoadError {
    /// A tensor the model has and the file lacks.
    #[error("tensor `{0}` is missing")]
    Missing(String),
    /// A tensor the model does not have.
    #[error("unexpected tensor `{0}` (another model configuration?)")]
    Unexpected(String),
    /// A tensor of another shape or type.
    #[error("tensor `{name}` has shape {found:?} ({kind}), the model expects {expected:?} (f32)")]
    Shape {
        /// The name.
        name: String,
        /// Its shape in the file.
        found: Vec<i64>,
        /// Its element type in the file.
        kind: String,
        /// The model's shape.
        expected: Vec<i64>,
    },
}

/// An independent copy: new tensors with the same values (and whether they take
/// gradients). The trainers step a model's tensors in place, so a copy kept to return
/// to (the start of a run) must not share them.
impl Clone for Params {
    fn clone(&self) -> Self {
        Params {
            names: self.names.clone(),
            values: self
                .values
                .iter()
                .map(|t| t.detach().copy().set_requires_grad(t.requires_grad()))
                .collect(),
            trainable: self.trainable.clone(),
        }
    }
}

impl Params {
    pub(crate) fn new() -> Self {
        Params {
            names: Vec::new(),
            values: Vec::new(),
            trainable: Vec::new(),
        }
    }

    pub(crate) fn push(&mut self, name: String, value: Tensor, trainable: bool) -> Slot {
        debug_assert!(!self.names.contains(&name), "duplicate parameter {name}");
        self.names.push(name);
        self.values.push(value.set_requires_grad(trainable));
        self.trainable.push(trainable);
        Slot(self.values.len() - 1)
    }

    /// The tensor in `slot`.
    pub fn get(&self, slot: Slot) -> &Tensor {
        &self.values[slot.0]
    }

    /// Every tensor with its name, in construction order (buffers included).
    pub fn named(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.names.iter().map(String::as_str).zip(&self.values)
    }

    /// Names of the trainable tensors, in [`Params::trainable`] order.
    pub fn trainable_names(&self) -> Vec<&str> {
        self.names
            .iter()
            .zip(&self.trainable)
            .filter(|(_, t)| **t)
            .map(|(n, _)| n.as_str())
            .collect()
    }

    /// The trainable tensors (leaves that require a gradient), in construction order.
    pub fn trainable(&self) -> Vec<&Tensor> {
        self.values
            .iter()
            .zip(&self.trainable)
            .filter(|(_, t)| **t)
            .map(|(v, _)| v)
            .collect()
    }

    /// Number of trainable values.
    pub fn num_trainable(&self) -> i64 {
        self.trainable().iter().map(|t| t.numel() as i64).sum()
    }

    /// Replaces every tensor by the one of the same name in `tensors` (moved to the
    /// current tensor's device); every name must match and every shape agree.
    pub fn load(&mut self, tensors: Vec<(String, Tensor)>) -> Result<(), LoadError> {
        let mut by_name: std::collections::BTreeMap<String, Tensor> = tensors.into_iter().collect();
        let mut next = Vec::with_capacity(self.values.len());
        for (name, current) in self.names.iter().zip(&self.values) {
            let t = by_name
                .remove(name)
                .ok_or_else(|| LoadError::Missing(name.clone()))?;
            if t.size() != current.size() || t.kind() != Kind::Float {
                return Err(LoadError::Shape {
                    name: name.clone(),
                    found: t.size(),
                    kind: format!("{:?}", t.kind()),
                    expected: current.size(),
                });
            }
            next.push(t.to_device(current.device()));
        }
        if let Some(name) = by_name.into_keys().next() {
            return Err(LoadError::Unexpected(name));
        }
        for ((v, t), n) in self.values.iter_mut().zip(&self.trainable).zip(next) {
            *v = n.detach().set_requires_grad(*t);
        }
        Ok(())
    }
}

/// `nn.Linear`: weight `[out, in]`, optional bias `[out]`.
#[derive(Clone, Copy, Debug)]
pub struct Linear {
    pub(crate) weight: Slot,
    pub(crate) bias: Option<Slot>,
}

impl Linear {
    /// `[n, in] -> [n, out]`.
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        x.linear(p.get(self.weight), self.bias.map(|b| p.get(b)))
    }

    /// The same map over the channels of every pixel, as a 1x1 convolution:
    /// `[b, in, h, w] -> [b, out, h, w]` (no permutes, so no copies of the image).
    pub fn forward_pixels(&self, p: &Params, x: &Tensor) -> Tensor {
        let weight = p.get(self.weight);
        let (out, input) = weight.size2().expect("a [out, in] weight");
        x.conv2d(
            &weight.reshape([out, input, 1, 1]),
            self.bias.map(|b| p.get(b)),
            [1, 1],
            [0, 0],
            [1, 1],
            1,
        )
    }
}

/// `nn.Conv2d` with padding `k / 2` and no bias.
#[derive(Clone, Copy, Debug)]
pub struct Conv2d {
    pub(crate) weight: Slot,
    pub(crate) stride: i64,
    pub(crate) padding: i64,
}

impl Conv2d {
    /// `[b, in, h, w] -> [b, out, h / stride, w / stride]`.
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        x.conv2d(
            p.get(self.weight),
            None::<Tensor>,
            [self.stride, self.stride],
            [self.padding, self.padding],
            [1, 1],
            1,
        )
    }
}

/// `nn.GroupNorm` (eps 1e-5) with its affine weight and bias.
#[derive(Clone, Copy, Debug)]
pub struct GroupNorm {
    pub(crate) groups: i64,
    pub(crate) weight: Slot,
    pub(crate) bias: Slot,
}

impl GroupNorm {
    /// The normalisation of `[b, c, ...]`.
    pub fn forward(&self, p: &Params, x: &Tensor) -> Tensor {
        x.group_norm(
            self.groups,
            Some(p.get(self.weight)),
            Some(p.get(self.bias)),
            1e-5,
            true,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::init::Init;
    use field::optim::{Adam, AdamConfig};
    use field::tensor::{from_host, to_host};
    use tch::Device;

    /// A clone keeps its values when the original is stepped in place (as the trainers
    /// step), and its tensors still take gradients; the 1x1 convolution over pixels is
    /// the linear map over each pixel's channels.
    #[test]
    fn a_clone_is_independent_and_forward_pixels_is_the_linear_map() {
        let mut init = Init::new(3, Device::Cpu);
        let linear = init.linear("head", 3, 2, true);
        let params = init.finish();
        let copy = params.clone();
        let before = to_host(copy.get(linear.weight));
        let trainable = params.trainable();
        let grads: Vec<_> = trainable.iter().map(|t| Some(t.ones_like())).collect();
        Adam::new(AdamConfig::default()).step_in_place(0.1, &trainable, &grads);
        let (stepped, kept) = (
            to_host(params.get(linear.weight)),
            to_host(copy.get(linear.weight)),
        );
        assert!(
            stepped
                .iter()
                .zip(&before)
                .all(|(a, b)| (a - b).abs() > 0.05)
        );
        assert_eq!(kept, before);
        assert!(copy.get(linear.weight).requires_grad());
        // [1, 3, 1, 2]: two pixels of three channels.
        let x = from_host(&[1.0, -2.0, 0.5, 3.0, 0.0, 1.5], &[1, 3, 1, 2], Device::Cpu);
        let by_conv = to_host(&linear.forward_pixels(&params, &x));
        let rows = x.permute([0, 2, 3, 1]).reshape([2, 3]);
        let by_rows = to_host(&linear.forward(&params, &rows).transpose(0, 1));
        assert_eq!(by_conv.len(), 4);
        for (a, b) in by_conv.iter().zip(&by_rows) {
            assert!((a - b).abs() < 1e-6, "{by_conv:?} vs {by_rows:?}");
        }
    }
}
