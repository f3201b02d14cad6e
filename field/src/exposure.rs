//! Per-keyframe affine brightness, learnt with the poses: a keyframe's observed colour is
//! compared with `exp(a) c + b` of the rendered colour `c`, one log-gain `a` and one bias
//! `b` per keyframe for all three channels, as photometric SLAM systems (DSO's affine
//! brightness) model a camera's auto-exposure. The field stores colour in the anchor
//! keyframe's exposure, which stays at `(0, 0)`; every other keyframe's pair starts from
//! its predecessor's (exposure changes slowly) and is optimised by tracking and mapping.

use tch::{Device, Tensor};

use crate::tensor::{from_host, to_host};

/// `(log-gain, bias)` of one keyframe; `(0, 0)` is the identity.
pub type Affine = [f64; 2];

/// Learnable affine brightness of `k` keyframes.
#[derive(Debug)]
pub struct Exposure {
    /// `[k, 2]` rows `(log-gain, bias)`.
    pub values: Tensor,
}

impl Exposure {
    /// Parameters starting at the given values.
    pub fn new(start: &[Affine], device: Device) -> Self {
        let v: Vec<f32> = start
            .iter()
            .flat_map(|[a, b]| [*a as f32, *b as f32])
            .collect();
        Exposure {
            values: from_host(&v, &[start.len(), 2], device).set_requires_grad(true),
        }
    }

    /// The same values sharing the tensor.
    pub fn shallow_clone(&self) -> Self {
        Exposure {
            values: self.values.shallow_clone(),
        }
    }

    /// The current values on the host.
    pub fn host(&self) -> Vec<Affine> {
        to_host(&self.values)
            .chunks(2)
            .map(|c| [f64::from(c[0]), f64::from(c[1])])
            .collect()
    }
}

/// `exp(a) c + b` per ray, with `(a, b)` the values of the ray's slot: `color` is
/// `[rays, 3]`, `values` `[slots, 2]` and `slot_rays[s]` the number of consecutive rays of
/// slot `s`.
pub fn apply(color: &Tensor, values: &Tensor, slot_rays: &[usize]) -> Tensor {
    let mut gains = Vec::with_capacity(slot_rays.len());
    let mut biases = Vec::with_capacity(slot_rays.len());
    for (slot, &n) in slot_rays.iter().enumerate() {
        let row = values.narrow(0, slot as i64, 1);
        gains.push(row.narrow(1, 0, 1).exp().expand([n as i64, 1], false));
        biases.push(row.narrow(1, 1, 1).expand([n as i64, 1], false));
    }
    color * Tensor::cat(&gains, 0) + Tensor::cat(&biases, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_get_their_own_gain_and_bias_and_the_gradient_reaches_them() {
        let device = Device::Cpu;
        let exposure = Exposure::new(&[[0.0, 0.0], [0.2f64.ln(), 0.1]], device);
        let color = from_host(
            &[0.5f32, 0.5, 0.5, 0.5, 0.5, 0.5, 1.0, 0.0, 0.5],
            &[3, 3],
            device,
        );
        let out = apply(&color, &exposure.values, &[1, 2]);
        let v = to_host(&out);
        let expect = [0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 0.3, 0.1, 0.2];
        for (a, b) in v.iter().zip(expect) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
        // d(sum)/d(a_1) = sum of gain * c over slot 1 = 0.2 * (1.5 + 1.5) = 0.6;
        // d(sum)/d(b_1) = 6 (six entries); the anchor slot: 1.5 and 3.
        let loss = out.sum(tch::Kind::Float);
        let g = crate::tensor::gradients(&loss, &[&exposure.values]);
        let g = to_host(g[0].as_ref().unwrap());
        let expect = [1.5, 3.0, 0.6, 6.0];
        for (a, b) in g.iter().zip(expect) {
            assert!((a - b).abs() < 1e-5, "{g:?}");
        }
        assert_eq!(exposure.host()[0], [0.0, 0.0]);
    }
}
