//! The trained model as a registration method: the [`crate::pipeline`] with the model as
//! its describer and the pose estimator of [`crate::matching`] over the pixels with
//! depth (METHOD.md §3). `bench` runs checkpoints through [`load`]
//! (`--methods f2m:CKPT_DIR`); training estimates its poses with [`features_and_pose`].

use std::path::Path;

use tch::{Device, Tensor};

use crate::classic::ClassicConfig;
use crate::matching::{Match, MatchConfig, PoseResult, register};
use crate::model::input::ModelInput;
use crate::pipeline::describe::{Network, model_views};
use crate::pipeline::{Describer, Estimator, Matcher, Pipeline, Refiner, Seed};
use crate::train::checkpoint;
use crate::train::error::Result;

/// The pose of view 0 (source) onto view 1 (reference) of `input` from `features`
/// (`[2 * side², dim]`), with the matches it came from; `None` when too few matches.
pub fn features_and_pose(
    input: &ModelInput,
    features: &Tensor,
    config: &MatchConfig,
) -> Option<(PoseResult, Vec<Match>)> {
    let views = model_views(input, features);
    let (src, reference) = (&views.src, &views.reference);
    register(
        &src.points,
        &src.as_descriptors(),
        &src.valid,
        &reference.points,
        &reference.as_descriptors(),
        &reference.valid,
        config,
    )
}

/// The checkpoint in `dir`, loaded on `device`, as a pipeline named
/// `name` in tables: the model's descriptors of 128x128 frames, the checkpoint's test-time
/// K_v2g and matching (mutual top-k, randomised weighted SVD with RANSAC, its seed the
/// same for every pair), no refinement.
pub fn load(name: &str, dir: &Path, device: Device) -> Result<Pipeline> {
    let (model, config) = checkpoint::load_model(dir, device)?;
    let mut model_config = config.model;
    model_config.k_v2g = config.test_k_v2g;
    let matching = config.test_matching;
    Ok(Pipeline {
        name: name.into(),
        // Unused: no stage of this pipeline works on clouds.
        clouds: ClassicConfig::default().clouds(),
        describe: Describer::Model(Box::new(Network {
            model,
            config: model_config,
        })),
        matcher: Matcher::MutualTopK(matching),
        estimate: Estimator::WeightedSvd(matching),
        refine: Refiner::None,
        seed: Seed::Fixed(matching.seed),
    })
}
