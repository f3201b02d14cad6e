//! The pose optimisers of one tracking or mapping round: rotation, translation and (with
//! exposure) the affine brightness, each its own Adam (default betas, epsilon 1e-8), at
//! the configuration's learning rates times a factor.

use tch::Tensor;

use super::OptimizeConfig;
use super::objective::adam;
use crate::exposure::Exposure;
use crate::optim::Adam;
use crate::pose::PoseDeltas;
use crate::tensor::gradients;

/// Fresh moments for one round.
pub(super) struct PoseSteps {
    rotation: Adam,
    translation: Adam,
    exposure: Option<Adam>,
}

/// Gradients of the rotation, translation and exposure tensors (`None`: no gradient,
/// that tensor stays as it is).
pub(super) type PoseGradients = [Option<Tensor>; 3];

impl PoseSteps {
    pub(super) fn new(with_exposure: bool) -> Self {
        PoseSteps {
            rotation: adam(),
            translation: adam(),
            exposure: with_exposure.then(adam),
        }
    }

    /// Whether the exposures are optimised.
    pub(super) fn with_exposure(&self) -> bool {
        self.exposure.is_some()
    }

    /// The tensors [`PoseSteps::step`] takes gradients of, in [`PoseGradients`]' order:
    /// rotation, translation, and the exposures when they are optimised.
    pub(super) fn inputs<'a>(
        &self,
        deltas: &'a PoseDeltas,
        exposure: &'a Exposure,
    ) -> Vec<&'a Tensor> {
        let mut inputs = vec![&deltas.rotation, &deltas.translation];
        if self.with_exposure() {
            inputs.push(&exposure.values);
        }
        inputs
    }

    /// One step down the gradients of `loss`, learning rates times `factor`.
    pub(super) fn step(
        &mut self,
        config: &OptimizeConfig,
        factor: f64,
        loss: &Tensor,
        deltas: &PoseDeltas,
        exposure: &Exposure,
    ) -> (PoseDeltas, Exposure) {
        let mut g = gradients(loss, &self.inputs(deltas, exposure)).into_iter();
        let grads = [g.next().flatten(), g.next().flatten(), g.next().flatten()];
        self.step_with(config, factor, grads, deltas, exposure)
    }

    /// One step with the given gradients (accumulated over iterations, say), learning
    /// rates times `factor`; the exposure gradient is ignored without exposure.
    pub(super) fn step_with(
        &mut self,
        config: &OptimizeConfig,
        factor: f64,
        [rotation, translation, exposure_grad]: PoseGradients,
        deltas: &PoseDeltas,
        exposure: &Exposure,
    ) -> (PoseDeltas, Exposure) {
        let next = PoseDeltas {
            rotation: self
                .rotation
                .step(
                    config.lr_rotation * factor,
                    &[&deltas.rotation],
                    &[rotation],
                )
                .remove(0),
            translation: self
                .translation
                .step(
                    config.lr_translation * factor,
                    &[&deltas.translation],
                    &[translation],
                )
                .remove(0),
        };
        let exposure = match &mut self.exposure {
            Some(opt) => Exposure {
                values: opt
                    .step(
                        config.lr_exposure * factor,
                        &[&exposure.values],
                        &[exposure_grad],
                    )
                    .remove(0),
            },
            None => exposure.shallow_clone(),
        };
        (next, exposure)
    }
}
