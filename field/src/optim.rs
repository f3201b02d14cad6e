//! Adam (Kingma and Ba), as PyTorch's `torch.optim.Adam` computes it, over parameters
//! held as libtorch tensors.
//!
//! Per parameter `p` with gradient `g` at step `t` (from 1):
//! `g <- g + wd p` (L2 weight decay, PyTorch's `Adam(weight_decay=...)`),
//! `m <- b1 m + (1 - b1) g`, `v <- b2 v + (1 - b2) g^2`,
//! `p <- p - lr (m / (1 - b1^t)) / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
//!
//! [`Adam::step`] is functional: it returns new parameter tensors and never writes into
//! the old ones, so a kept copy of a parameter (a frozen field, the last good state)
//! stays what it was; the field steps this way. [`Adam::step_in_place`] writes into the
//! parameters and moments, as PyTorch's `Adam` does, for a model no one keeps an old
//! copy of (the registration model's trainers). The moments are host-readable
//! ([`Adam::moments`]) so that a run can save and restore them.

use tch::Tensor;

/// Adam's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// First-moment decay (0.9).
    pub beta_1: f64,
    /// Second-moment decay (0.999).
    pub beta_2: f64,
    /// Added to the denominator (1e-8).
    pub epsilon: f64,
    /// L2 penalty added to the gradient (0).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// One parameter's moments.
#[derive(Debug)]
pub struct Moments {
    /// Steps taken.
    pub step: u32,
    /// First moment.
    pub m: Tensor,
    /// Second moment.
    pub v: Tensor,
}

/// Adam over an ordered list of parameters (slot `i` is the `i`-th parameter passed to
/// every [`Adam::step`]).
#[derive(Debug)]
pub struct Adam {
    config: AdamConfig,
    state: Vec<Option<Moments>>,
}

impl Adam {
    /// An optimiser with no moments yet.
    pub fn new(config: AdamConfig) -> Self {
        Adam {
            config,
            state: Vec::new(),
        }
    }

    /// An optimiser that resumes from saved moments (slot `i` for the `i`-th
    /// parameter).
    pub fn with_moments(config: AdamConfig, state: Vec<Option<Moments>>) -> Self {
        Adam { config, state }
    }

    /// Its constants.
    pub fn config(&self) -> AdamConfig {
        self.config
    }

    /// The moments of each slot (`None` before its first step).
    pub fn moments(&self) -> &[Option<Moments>] {
        &self.state
    }

    /// One step at learning rate `lr`: the new values of `params`, given their
    /// gradients. A parameter whose gradient is `None` (or undefined: it took no part in
    /// the loss) is returned unchanged and its moments are left as they are.
    pub fn step(&mut self, lr: f64, params: &[&Tensor], grads: &[Option<Tensor>]) -> Vec<Tensor> {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        if self.state.len() < params.len() {
            self.state.resize_with(params.len(), || None);
        }
        let c = self.config;
        let _guard = tch::no_grad_guard();
        params
            .iter()
            .zip(grads)
            .zip(&mut self.state)
            .map(|((p, g), state)| {
                let Some(g) = g.as_ref().filter(|g| g.defined()) else {
                    return p.shallow_clone();
                };
                let g = if c.weight_decay != 0.0 {
                    g + p.detach() * c.weight_decay
                } else {
                    g.shallow_clone()
                };
                let moments = match state.take() {
                    Some(s) => Moments {
                        step: s.step + 1,
                        m: s.m * c.beta_1 + &g * (1.0 - c.beta_1),
                        v: s.v * c.beta_2 + g.square() * (1.0 - c.beta_2),
                    },
                    None => Moments {
                        step: 1,
                        m: &g * (1.0 - c.beta_1),
                        v: g.square() * (1.0 - c.beta_2),
                    },
                };
                let t = f64::from(moments.step);
                let correction_1 = 1.0 - c.beta_1.powf(t);
                let correction_2 = (1.0 - c.beta_2.powf(t)).sqrt();
                let denominator = moments.v.sqrt() / correction_2 + c.epsilon;
                let update = &moments.m / denominator * (lr / correction_1);
                let next = p.detach() - update;
                *state = Some(moments);
                next.set_requires_grad(p.requires_grad())
            })
            .collect()
    }

    /// The same step as [`Adam::step`], written into the parameters and moments in
    /// place, as PyTorch's `Adam` does: no new parameter or moment tensors, only
    /// temporaries (the decayed gradient, the squared gradient, the denominator, the
    /// update). Only for parameters no one keeps an old copy of (a model being
    /// trained); a parameter without a gradient is left as it is.
    pub fn step_in_place(&mut self, lr: f64, params: &[&Tensor], grads: &[Option<Tensor>]) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        if self.state.len() < params.len() {
            self.state.resize_with(params.len(), || None);
        }
        let c = self.config;
        let _guard = tch::no_grad_guard();
        for ((p, g), state) in params.iter().zip(grads).zip(&mut self.state) {
            let Some(g) = g.as_ref().filter(|g| g.defined()) else {
                continue;
            };
            // Out of place: autograd's gradient may be expanded or shared between leaves.
            let g = if c.weight_decay != 0.0 {
                g + p.detach() * c.weight_decay
            } else {
                g.shallow_clone()
            };
            let s = state.get_or_insert_with(|| Moments {
                step: 0,
                m: g.zeros_like(),
                v: g.zeros_like(),
            });
            s.step += 1;
            let _ = s.m.lerp_(&g, 1.0 - c.beta_1);
            let _ = s.v.g_mul_scalar_(c.beta_2);
            let _ = s.v.addcmul_(&(&g * (1.0 - c.beta_2)), &g);
            let t = f64::from(s.step);
            let correction_1 = 1.0 - c.beta_1.powf(t);
            let correction_2 = (1.0 - c.beta_2.powf(t)).sqrt();
            let mut denominator = s.v.sqrt();
            let _ = denominator.g_mul_scalar_(1.0 / correction_2);
            let _ = denominator.g_add_scalar_(c.epsilon);
            let _ = p
                .detach()
                .addcdiv_(&(&s.m * (-lr / correction_1)), &denominator);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::{from_host, to_host};
    use tch::Device;

    /// Three steps on one parameter against the formula evaluated by hand in f64, with
    /// weight decay; a parameter without a gradient keeps its value and gets no moments.
    #[test]
    fn steps_follow_the_adam_formula() {
        let config = AdamConfig {
            beta_1: 0.9,
            beta_2: 0.99,
            epsilon: 1e-8,
            weight_decay: 0.1,
        };
        let mut adam = Adam::new(config);
        let mut p = from_host(&[1.0, -2.0], &[2], Device::Cpu).set_requires_grad(true);
        let idle = from_host(&[5.0], &[1], Device::Cpu).set_requires_grad(true);
        let grads = [[0.5f64, -1.0], [0.25, 0.0], [-0.5, 2.0]];
        let (mut x, mut m, mut v) = ([1.0f64, -2.0], [0.0f64; 2], [0.0f64; 2]);
        for (k, g) in grads.iter().enumerate() {
            let gt = from_host(&[g[0] as f32, g[1] as f32], &[2], Device::Cpu);
            let next = adam.step(0.01, &[&p, &idle], &[Some(gt), None]);
            let t = (k + 1) as f64;
            for i in 0..2 {
                let gi = g[i] + 0.1 * x[i];
                m[i] = 0.9 * m[i] + 0.1 * gi;
                v[i] = 0.99 * v[i] + 0.01 * gi * gi;
                let denom = v[i].sqrt() / (1.0 - 0.99f64.powf(t)).sqrt() + 1e-8;
                x[i] -= 0.01 * m[i] / (1.0 - 0.9f64.powf(t)) / denom;
            }
            let got = to_host(&next[0]);
            for i in 0..2 {
                assert!(
                    (f64::from(got[i]) - x[i]).abs() < 1e-6,
                    "step {k}: {got:?} vs {x:?}"
                );
            }
            assert!(next[0].requires_grad());
            assert_eq!(to_host(&next[1]), [5.0]);
            p = next[0].shallow_clone();
        }
        // The first step moves each coordinate by about lr, whatever the gradient's size.
        assert!((x[0] - 1.0).abs() > 0.005);
        assert_eq!(adam.moments()[0].as_ref().map(|s| s.step), Some(3));
        assert!(adam.moments()[1].is_none());
    }

    /// The in-place step gives the functional step's values and moments, step after
    /// step (with weight decay), and writes into the very tensor it was given.
    #[test]
    fn in_place_steps_equal_the_functional_steps() {
        let config = AdamConfig {
            weight_decay: 0.05,
            ..AdamConfig::default()
        };
        let (mut functional, mut in_place) = (Adam::new(config), Adam::new(config));
        let start = [0.3f32, -1.2, 2.0, 0.0];
        let mut p = from_host(&start, &[4], Device::Cpu).set_requires_grad(true);
        let q = from_host(&start, &[4], Device::Cpu).set_requires_grad(true);
        let idle = from_host(&[7.0], &[1], Device::Cpu).set_requires_grad(true);
        for k in 0..4 {
            let g = [0.5f32 - k as f32, 1.5, -0.25 * k as f32, 3.0];
            let g = || Some(from_host(&g, &[4], Device::Cpu));
            p = functional.step(0.02, &[&p], &[g()]).remove(0);
            in_place.step_in_place(0.02, &[&q, &idle], &[g(), None]);
            let (want, got) = (to_host(&p), to_host(&q));
            for (w, x) in want.iter().zip(&got) {
                assert!((w - x).abs() < 1e-6, "step {k}: {got:?} vs {want:?}");
            }
            let (a, b) = (
                functional.moments()[0].as_ref(),
                in_place.moments()[0].as_ref(),
            );
            let (a, b) = (a.unwrap(), b.unwrap());
            assert_eq!(a.step, b.step);
            for (x, y) in to_host(&a.v).iter().zip(&to_host(&b.v)) {
                assert!((x - y).abs() < 1e-7 * x.abs().max(1.0), "second moment");
            }
        }
        // It moved (about lr per step), stayed a leaf that takes gradients, and left the
        // parameter without a gradient alone.
        assert!((to_host(&q)[3] - start[3]).abs() > 0.05);
        assert!(q.requires_grad() && q.is_leaf());
        assert_eq!(to_host(&idle), [7.0]);
        assert!(in_place.moments()[1].is_none());
    }
}
