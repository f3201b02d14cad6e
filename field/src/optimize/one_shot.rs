//! The one-shot entry: every keyframe of a sequence refined in order, the initial poses'
//! relative motion chained onto the mapped previous keyframe.

use rgbd::{Pose, RgbdFrame};
use tch::Device;

use super::{FrameToModel, OptimizeConfig, OptimizeError, PoseRefinement, Progress};
use crate::model::Bounds;
use crate::rays::KeyframePixels;
/// Refines the `world_from_camera` poses of `keyframes` (in order; the first is the
/// anchor and keeps its pose) by frame-to-model optimisation. Only the initial poses'
/// relative motion between consecutive keyframes is used, as registration would give it.
pub fn optimize_poses(
    keyframes: &[RgbdFrame],
    initial_world_from_camera: &[Pose],
    config: &OptimizeConfig,
    device: Device,
    progress: impl FnMut(&Progress),
) -> Result<PoseRefinement, OptimizeError> {
    optimize_poses_with_recovery(
        keyframes,
        initial_world_from_camera,
        config,
        device,
        |_| None,
        progress,
    )
}

/// [`optimize_poses`], where a keyframe whose tracking does not converge gets a second
/// start from `recovery(i)`: a relative pose from keyframe `i - 1` to `i` and its label
/// (see [`FrameToModel::add_keyframe_with_recovery`]); it is asked only for those
/// keyframes.
pub fn optimize_poses_with_recovery(
    keyframes: &[RgbdFrame],
    initial_world_from_camera: &[Pose],
    config: &OptimizeConfig,
    device: Device,
    mut recovery: impl FnMut(usize) -> Option<(String, Pose)>,
    mut progress: impl FnMut(&Progress),
) -> Result<PoseRefinement, OptimizeError> {
    if keyframes.len() != initial_world_from_camera.len() {
        return Err(OptimizeError::Mismatch {
            frames: keyframes.len(),
            poses: initial_world_from_camera.len(),
        });
    }
    config.validate()?;
    let bounds = Bounds::from_depth(
        keyframes,
        initial_world_from_camera,
        8,
        config.bounds_margin_m,
    )
    .ok_or(OptimizeError::NoDepth)?;
    if let Some(i) = keyframes
        .iter()
        .position(|f| KeyframePixels::new(f, config.edge_px).candidate_count() == 0)
    {
        return Err(OptimizeError::TooSmall {
            index: i,
            id: keyframes[i].id.clone(),
            edge_px: config.edge_px,
        });
    }
    let Some(anchor) = keyframes.first() else {
        return Ok(PoseRefinement {
            world_from_camera: Vec::new(),
            keyframes: Vec::new(),
            bounds,
        });
    };
    let mut session =
        FrameToModel::new(anchor, initial_world_from_camera[0], bounds, config, device)?;
    progress(&Progress::FirstMapping {
        loss: session.first_mapping_loss(),
    });
    for i in 1..keyframes.len() {
        let prev_from_this =
            initial_world_from_camera[i - 1].inverse().0 * initial_world_from_camera[i].0;
        let untracked = Pose(session.poses()[i - 1].0 * prev_from_this);
        let added =
            session.add_keyframe_with_recovery(&keyframes[i], untracked, &mut || recovery(i))?;
        progress(&Progress::Keyframe {
            index: i,
            total: keyframes.len(),
            diagnostics: Box::new(added.diagnostics.clone()),
        });
    }
    Ok(PoseRefinement {
        world_from_camera: session.poses().to_vec(),
        keyframes: session.diagnostics(),
        bounds,
    })
}
