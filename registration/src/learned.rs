//! The trained model as a registration method: descriptors for the two views, then the
//! pose estimator of [`crate::matching`] over the pixels with depth (METHOD.md §3).
//! `bench` runs checkpoints through [`LearnedMethod`] (`--methods f2m:CKPT_DIR`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::{Device, Tensor};
use nalgebra::Point3;
use rgbd::{Correspondence, Estimate, FramePair, MethodError, RegistrationMethod};

use crate::matching::{Descriptors, Match, MatchConfig, PoseResult, register};
use crate::model::input::ModelInput;
use crate::model::{ModelConfig, RegistrationModel};
use crate::train::checkpoint;
use crate::train::error::Result;

/// The pose of view 0 (source) onto view 1 (reference) of `input` from `features`
/// (`[2 * side², dim]`), with the matches it came from; `None` when too few matches.
pub fn features_and_pose(
    input: &ModelInput,
    features: &Tensor<2>,
    config: &MatchConfig,
) -> Option<(PoseResult, Vec<Match>)> {
    let [_, dim] = features.dims();
    let host: Vec<f32> = features.to_data().try_to_vec().expect("float features");
    let level = &input.pixels[0];
    let n = level.side * level.side;
    let (src_pts, ref_pts) = (&level.points[..n], &level.points[n..2 * n]);
    let (src_valid, ref_valid) = (&level.valid[..n], &level.valid[n..2 * n]);
    let src = Descriptors {
        data: &host[..n * dim],
        dim,
    };
    let reference = Descriptors {
        data: &host[n * dim..2 * n * dim],
        dim,
    };
    register(
        src_pts, &src, src_valid, ref_pts, &reference, ref_valid, config,
    )
}

/// A pose with the correspondences it came from and named stage timings.
pub type Registration = (
    PoseResult,
    Vec<Correspondence>,
    Vec<(String, std::time::Duration)>,
);

/// A checkpoint as a [`RegistrationMethod`].
pub struct LearnedMethod {
    name: String,
    model: RegistrationModel,
    model_config: ModelConfig,
    matching: MatchConfig,
    checkpoint: PathBuf,
}

impl LearnedMethod {
    /// Loads the checkpoint in `dir` on `device` (plain, not autodiff), named `name` in
    /// tables; inference uses the checkpoint's test-time K_v2g and matching (with RANSAC).
    pub fn load(name: &str, dir: &Path, device: &Device) -> Result<Self> {
        let (model, config) = checkpoint::load_model(dir, device)?;
        let mut model_config = config.model;
        model_config.k_v2g = config.test_k_v2g;
        Ok(LearnedMethod {
            name: name.into(),
            model,
            model_config,
            matching: config.test_matching,
            checkpoint: dir.to_path_buf(),
        })
    }

    /// The checkpoint folder.
    pub fn checkpoint(&self) -> &Path {
        &self.checkpoint
    }

    /// Registers a pair of 128x128 frames, with the matches and stage timings.
    pub fn estimate(&self, pair: &FramePair) -> Result<Registration, MethodError> {
        let t0 = Instant::now();
        let input = ModelInput::new(&[&pair.src_frame, &pair.ref_frame], &self.model_config)
            .map_err(|e| MethodError::InsufficientData(e.to_string()))?;
        let t1 = Instant::now();
        let features = self.model.forward(&input);
        let t2 = Instant::now();
        let (pose, matches) = features_and_pose(&input, &features, &self.matching)
            .ok_or_else(|| MethodError::InsufficientData("fewer than 3 matches".into()))?;
        let t3 = Instant::now();
        let level = &input.pixels[0];
        let n = level.side * level.side;
        let point = |i: usize| -> Point3<f32> { level.points[i] };
        let correspondences = matches
            .iter()
            .map(|m| Correspondence {
                src: point(m.src),
                reference: point(n + m.reference),
                weight: m.weight as f32,
            })
            .collect();
        let timings = vec![
            ("geometry".to_string(), t1 - t0),
            ("network".to_string(), t2 - t1),
            ("matching".to_string(), t3 - t2),
        ];
        Ok((pose, correspondences, timings))
    }
}

impl RegistrationMethod for LearnedMethod {
    fn name(&self) -> &str {
        &self.name
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let (pose, correspondences, timings) = self.estimate(pair)?;
        Ok(Estimate {
            est_ref_from_src: pose.ref_from_src,
            correspondences: Some(correspondences),
            timings,
        })
    }
}
