//! Moving values between the host and libtorch tensors (f32 throughout), and the small
//! tensor idioms the crate repeats.

use tch::{Device, Kind, Tensor};

/// A float tensor of shape `shape` holding `values` (row-major), on `device`.
pub fn from_host(values: &[f32], shape: &[usize], device: Device) -> Tensor {
    let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
    debug_assert_eq!(values.len(), shape.iter().product::<usize>());
    Tensor::from_slice(values).reshape(dims).to_device(device)
}

/// An i64 index tensor holding `values`, on `device`.
pub fn indices(values: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(values).to_device(device)
}

/// A tensor's values on the host, row-major (any device, any layout).
pub fn to_host(t: &Tensor) -> Vec<f32> {
    let t = if t.kind() == Kind::Float {
        t.detach()
    } else {
        t.to_kind(Kind::Float)
    };
    Vec::<f32>::try_from(&t.contiguous().reshape([-1])).expect("a float tensor")
}

/// The value of a one-element tensor, in double precision.
pub fn scalar(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// A tensor's shape as `usize`.
pub fn dims(t: &Tensor) -> Vec<usize> {
    t.size().into_iter().map(|d| d as usize).collect()
}

/// `sum` over dimension `dim`, dropping it.
pub fn sum_dim(t: &Tensor, dim: i64) -> Tensor {
    t.sum_dim_intlist(Some([dim].as_slice()), false, Kind::Float)
}

/// `t - stop_grad(t)`: zero in value, the identity in the gradient.
pub fn delta(t: &Tensor) -> Tensor {
    t - t.detach()
}

/// A leaf parameter with `t`'s values (sharing its storage) that gradients are computed
/// for. The field's parameters are never changed in place ([`crate::optim::Adam::step`]
/// makes new tensors), so the storage can be shared; a parameter stepped with
/// [`crate::optim::Adam::step_in_place`] must not share storage that is kept elsewhere.
pub fn leaf(t: &Tensor) -> Tensor {
    t.detach().set_requires_grad(true)
}

/// `t`'s values without a gradient (sharing its storage).
pub fn frozen(t: &Tensor) -> Tensor {
    t.detach()
}

/// The gradients of `loss` with respect to `inputs` (`None` for an input that does not
/// require one or took no part in the loss), without accumulating into the inputs.
pub fn gradients(loss: &Tensor, inputs: &[&Tensor]) -> Vec<Option<Tensor>> {
    let wanted: Vec<&Tensor> = inputs
        .iter()
        .copied()
        .filter(|t| t.requires_grad())
        .collect();
    let mut grads = if wanted.is_empty() {
        Vec::new()
    } else {
        Tensor::run_backward(&[loss], &wanted, false, false)
    }
    .into_iter();
    inputs
        .iter()
        .map(|t| {
            if t.requires_grad() {
                grads.next().filter(Tensor::defined)
            } else {
                None
            }
        })
        .collect()
}
