//! Where the poses of a subsequence come from: the field (frame-to-model), or F's
//! registrations chained (frame-to-frame), with the batches each forms.

use crate::train::error::{Result, bail};
use field::FrameToModel;
use rgbd::{Pose, RgbdFrame};

/// Where the poses of a subsequence come from: the field, or F's chain.
pub(super) enum Poses {
    Field(Box<FrameToModel>),
    Chained {
        poses: Vec<Pose>,
        batch: Vec<usize>,
        batch_size: usize,
    },
}

impl Poses {
    pub(super) fn poses(&self) -> &[Pose] {
        match self {
            Poses::Field(f) => f.poses(),
            Poses::Chained { poses, .. } => poses,
        }
    }

    /// Adds the next keyframe at `untracked`: the pose it goes on with after tracking
    /// (its untracked one when the field did not accept the tracking), why the field
    /// left it out if it did, and, when a batch is complete, the batch.
    /// `recovery`, when given, is the second tracking start (see [`Recovery`]).
    pub(super) fn add(
        &mut self,
        frame: &RgbdFrame,
        untracked: Pose,
        track: bool,
        recovery: Option<&mut dyn FnMut() -> Option<(String, Pose)>>,
    ) -> Result<(Pose, Option<String>, Option<Vec<usize>>)> {
        match self {
            Poses::Field(f) => {
                let added = match (track, recovery) {
                    (true, Some(recovery)) => {
                        f.add_keyframe_with_recovery(frame, untracked, recovery)?
                    }
                    (true, None) => f.add_keyframe(frame, untracked)?,
                    (false, _) => f.add_keyframe_untracked(frame, untracked)?,
                };
                let d = added.diagnostics;
                if d.non_finite {
                    bail!(
                        "keyframe {} ({}): the field met a non-finite loss: {}",
                        d.index,
                        frame.id,
                        d.notes.join("; ")
                    );
                }
                let pose = if d.skipped.is_some() {
                    d.untracked
                } else {
                    d.tracked
                };
                Ok((pose, d.skipped.clone(), added.completed_batch))
            }
            Poses::Chained {
                poses,
                batch,
                batch_size,
            } => {
                poses.push(untracked);
                batch.push(poses.len() - 1);
                let full = (batch.len() >= *batch_size).then(|| {
                    let last = *batch.last().expect("just pushed");
                    std::mem::replace(batch, vec![last])
                });
                Ok((untracked, None, full))
            }
        }
    }

    /// The keyframes of the batch not yet trained on (the last, incomplete one).
    pub(super) fn remaining_batch(&self) -> Vec<usize> {
        match self {
            Poses::Field(f) => f.current_batch().to_vec(),
            Poses::Chained { batch, .. } => batch.clone(),
        }
    }
}
