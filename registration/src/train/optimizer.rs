//! The trainers' optimiser: [`field::optim::Adam`] over the model's trainable tensors,
//! with its state saved by parameter name as PyTorch's `Adam.state_dict()` holds it
//! (`{name}.exp_avg`, `{name}.exp_avg_sq`, `{name}.step`), in safetensors.

use std::path::Path;

use field::optim::{Adam, AdamConfig, Moments};
use field::tensor::{from_host, gradients, scalar};
use tch::Tensor;

use crate::model::RegistrationModel;
use crate::train::TrainConfig;
use crate::train::error::{Result, TrainError};

/// Adam for one model.
#[derive(Debug)]
pub struct Optimizer {
    adam: Adam,
}

impl Optimizer {
    /// A fresh Adam with the configuration's epsilon and weight decay.
    pub fn new(config: &TrainConfig) -> Self {
        Optimizer {
            adam: Adam::new(adam_config(config)),
        }
    }

    /// One step at `lr` down the gradient of `loss` (a scalar in `model`'s graph),
    /// written into the model's tensors (a clone made before keeps its values: it
    /// copied them, [`crate::model::Params`]'s `Clone`). A loss outside the graph (a batch whose pairs defined no loss term) leaves every
    /// parameter and moment as it is.
    pub fn step(&mut self, lr: f64, model: &mut RegistrationModel, loss: &Tensor) {
        let params = model.params().trainable();
        let grads = if loss.requires_grad() {
            gradients(loss, &params)
        } else {
            params.iter().map(|_| None).collect()
        };
        // In place, as PyTorch's Adam: the model's tensors are only ever read through
        // the model, and a step makes no copies of them.
        self.adam.step_in_place(lr, &params, &grads);
    }

    /// Writes the moments of `model`'s parameters to `path` (safetensors).
    pub fn save(&self, model: &RegistrationModel, path: &Path) -> Result<()> {
        let names = model.params().trainable_names();
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        for (name, m) in names.iter().zip(self.adam.moments()) {
            if let Some(m) = m {
                tensors.push((format!("{name}.exp_avg"), m.m.shallow_clone()));
                tensors.push((format!("{name}.exp_avg_sq"), m.v.shallow_clone()));
                let step = from_host(&[m.step as f32], &[], tch::Device::Cpu);
                tensors.push((format!("{name}.step"), step));
            }
        }
        let tensors: Vec<(String, Tensor)> = tensors
            .into_iter()
            .map(|(n, t)| (n, t.to_device(tch::Device::Cpu)))
            .collect();
        Tensor::write_safetensors(&tensors, path).map_err(|e| TrainError::file("writing", path, e))
    }

    /// Reads the moments saved by [`Optimizer::save`] for `model`'s parameters.
    pub fn load(config: &TrainConfig, model: &RegistrationModel, path: &Path) -> Result<Self> {
        let mut saved: std::collections::BTreeMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| TrainError::file("reading", path, e))?
            .into_iter()
            .collect();
        let device = model.device();
        let params = model.params().trainable();
        let mut state = Vec::with_capacity(params.len());
        for (name, p) in model.params().trainable_names().iter().zip(&params) {
            let m = saved.remove(&format!("{name}.exp_avg"));
            let v = saved.remove(&format!("{name}.exp_avg_sq"));
            let step = saved.remove(&format!("{name}.step"));
            state.push(match (m, v, step) {
                (Some(m), Some(v), Some(step)) => {
                    if m.size() != p.size() || v.size() != p.size() {
                        return Err(TrainError::file(
                            "reading",
                            path,
                            format!("the moments of `{name}` have another shape than the model's"),
                        ));
                    }
                    Some(Moments {
                        step: scalar(&step) as u32,
                        m: m.to_device(device),
                        v: v.to_device(device),
                    })
                }
                (None, None, None) => None,
                _ => {
                    return Err(TrainError::file(
                        "reading",
                        path,
                        format!("incomplete Adam state for `{name}`"),
                    ));
                }
            });
        }
        if let Some(name) = saved.into_keys().next() {
            return Err(TrainError::file(
                "reading",
                path,
                format!("unexpected tensor `{name}` (another model configuration?)"),
            ));
        }
        Ok(Optimizer {
            adam: Adam::with_moments(adam_config(config), state),
        })
    }
}

fn adam_config(config: &TrainConfig) -> AdamConfig {
    AdamConfig {
        epsilon: f64::from(config.adam_epsilon),
        weight_decay: config.weight_decay,
        ..AdamConfig::default()
    }
}
