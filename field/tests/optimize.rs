//! Frame-to-model refinement end to end on the analytic room of `rgbd::synthetic`
//! (exact depth and a procedural texture): poses perturbed per keyframe must come back
//! clearly closer to the truth, and the same seed must give the same poses.

use field::device::Device;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
use field::optimize::{KeyframeDiagnostics, OptimizeConfig};
use field::optimize_poses;
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
use rgbd::synthetic::room_frame;
use rgbd::{Intrinsics, Pose, RgbdFrame};

fn keyframes() -> Vec<RgbdFrame> {
    let k = Intrinsics {
        fx: 60.0,
        fy: 60.0,
        cx: 39.5,
        cy: 29.5,
        width: 80,
        height: 60,
    };
    (0..4).map(|i| room_frame(i, &k, 6.0)).collect()
}

fn small_config() -> OptimizeConfig {
    let mut c = OptimizeConfig {
        rays_per_keyframe: 256,
        tracking_iters: 30,
        mapping_iters: 30,
        first_mapping_iters: 100,
        batch_size: 3,
        edge_px: 4,
        smooth_points: 8,
        ..OptimizeConfig::default()
    };
    c.field.log2_table = 14;
    c.field.voxel_m = 0.08;
    c.sampling.far_m = 6.0;
    c
}

/// Relative pose error (deg, m) of consecutive keyframes.
fn relative_errors(est: &[Pose], gt: &[Pose]) -> Vec<(f64, f64)> {
    (1..est.len())
        .map(|i| {
            let e = Pose(est[i - 1].inverse().0 * est[i].0);
            let g = Pose(gt[i - 1].inverse().0 * gt[i].0);
            (rotation_error_deg(&e, &g), translation_error_m(&e, &g))
        })
        .collect()
}

#[test]
fn refinement_reduces_relative_pose_errors() {
    let frames = keyframes();
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    // Each relative pose perturbed by 2 deg about a fixed-per-keyframe axis and 4 cm.
    let axes = [
        Vector3::new(0.3, 1.0, -0.2),
        Vector3::new(-1.0, 0.2, 0.5),
        Vector3::new(0.1, -0.4, 1.0),
    ];
    let mut init = vec![gt[0]];
    for i in 1..gt.len() {
        let rel = gt[i - 1].inverse().0 * gt[i].0;
        let a = Unit::new_normalize(axes[i - 1]);
        let noise = Pose::from_parts(
            UnitQuaternion::from_axis_angle(&a, 2f64.to_radians()),
            a.into_inner() * 0.04,
        );
        init.push(Pose(init[i - 1].0 * rel * noise.0));
    }
    let config = small_config();
    let mut reports = Vec::new();
    let out = optimize_poses(&frames, &init, &config, Device::Cpu, |p| {
        reports.push(format!("{p:?}"))
    })
    .expect("optimisation runs");
    assert_eq!(reports.len(), frames.len(), "one report per keyframe");
    assert_eq!(out.world_from_camera.len(), 4);
    assert_eq!(out.world_from_camera[0], gt[0], "the anchor stays put");
    let before = relative_errors(&init, &gt);
    let after = relative_errors(&out.world_from_camera, &gt);
    let mean =
        |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
    let (rb, ra) = (mean(&before, |e| e.0), mean(&after, |e| e.0));
    let (tb, ta) = (mean(&before, |e| e.1), mean(&after, |e| e.1));
    eprintln!("rotation {rb:.3} -> {ra:.3} deg, translation {tb:.4} -> {ta:.4} m");
    for d in &out.keyframes {
        eprintln!(
            "keyframe {}: tracking {:.4} -> {:.4} (iter {}), mapping {:.4}",
            d.index,
            d.tracking_loss_first,
            d.tracking_loss_best,
            d.tracking_best_iter,
            d.mapping_loss_last
        );
    }
    assert!(ra < 0.5 * rb, "rotation {rb} -> {ra}");
    assert!(ta < 0.5 * tb, "translation {tb} -> {ta}");
    let tracked_better = out
        .keyframes
        .iter()
        .all(|d: &KeyframeDiagnostics| d.tracking_loss_best < d.tracking_loss_first);
    assert!(tracked_better, "tracking lowers the loss of every keyframe");
}

#[test]
fn the_same_seed_gives_the_same_poses() {
    let frames = &keyframes()[..3];
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let init: Vec<Pose> = gt
        .iter()
        .map(|p| {
            Pose(p.0 * Pose::from_parts(UnitQuaternion::identity(), Vector3::new(0.02, 0.0, 0.0)).0)
        })
        .collect();
    let config = OptimizeConfig {
        tracking_iters: 5,
        ..quick_config()
    };
    let run = |seed: u64| {
        let c = OptimizeConfig {
            seed,
            ..config.clone()
        };
        optimize_poses(frames, &init, &c, Device::Cpu, |_| {})
            .unwrap()
            .world_from_camera
    };
    let a = run(1);
    assert_eq!(a, run(1), "same seed, same poses");
    assert_ne!(a, run(2), "the seed matters");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let frames = keyframes();
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let config = small_config();
    let err = optimize_poses(&frames, &gt[..2], &config, Device::Cpu, |_| {}).unwrap_err();
    assert!(err.to_string().contains("4 frames but 2"), "{err}");
    let mut empty = frames.clone();
    for f in &mut empty {
        f.depth.data.iter_mut().for_each(|d| *d = 0.0);
    }
    let err = optimize_poses(&empty, &gt, &config, Device::Cpu, |_| {}).unwrap_err();
    assert!(
        err.to_string().contains("no keyframe has valid depth"),
        "{err}"
    );
    let bad = OptimizeConfig {
        batch_size: 1,
        ..config
    };
    assert!(optimize_poses(&frames, &gt, &bad, Device::Cpu, |_| {}).is_err());
}

/// Tiny settings for the tests that check behaviour, not accuracy: a field this barely
/// trained renders depth that agrees on few rays, so the depth-agreement gate is off.
fn quick_config() -> OptimizeConfig {
    OptimizeConfig {
        rays_per_keyframe: 64,
        tracking_iters: 4,
        mapping_iters: 5,
        first_mapping_iters: 5,
        tracking_min_depth_agreement: 0.0,
        ..small_config()
    }
}

#[test]
fn keyframe_by_keyframe_batches_complete_and_the_one_shot_entry_agrees() {
    let frames: Vec<RgbdFrame> = {
        let k = Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 39.5,
            cy: 29.5,
            width: 80,
            height: 60,
        };
        (0..5).map(|i| room_frame(i, &k, 6.0)).collect()
    };
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let config = quick_config();
    let bounds = field::Bounds::from_depth(&frames, &gt, 8, config.bounds_margin_m).unwrap();
    let mut session =
        field::FrameToModel::new(&frames[0], gt[0], bounds, &config, Device::Cpu).unwrap();
    let mut completed = Vec::new();
    for i in 1..frames.len() {
        let untracked = Pose(session.poses()[i - 1].0 * (gt[i - 1].inverse().0 * gt[i].0));
        let added = session.add_keyframe(&frames[i], untracked).unwrap();
        assert_eq!(added.diagnostics.index, i);
        if let Some(b) = added.completed_batch {
            completed.push(b);
        }
    }
    // Batches of 3: the anchor with keyframes 1 and 2, then 2 (the next anchor) with 3, 4.
    assert_eq!(completed, vec![vec![0, 1, 2], vec![2, 3, 4]]);
    let one_shot = optimize_poses(&frames, &gt, &config, Device::Cpu, |_| {}).unwrap();
    assert_eq!(one_shot.world_from_camera, session.poses());
}

#[test]
fn a_keyframe_without_depth_is_skipped_with_its_reason() {
    let mut frames = keyframes();
    frames[2].depth.data.iter_mut().for_each(|d| *d = 0.0);
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let out = optimize_poses(&frames, &gt, &quick_config(), Device::Cpu, |_| {}).unwrap();
    let skipped = &out.keyframes[1];
    assert_eq!(skipped.index, 2);
    assert!(
        skipped.skipped.as_deref().unwrap().contains("valid depth"),
        "{skipped:?}"
    );
    assert_eq!(
        out.world_from_camera[2], skipped.untracked,
        "its pose stays untracked"
    );
    assert!(out.keyframes[0].skipped.is_none() && out.keyframes[2].skipped.is_none());
}

/// A learning rate that overflows the pose to NaN: every round stops at the first
/// non-finite loss (or, when the last step broke it, at the check after the round) with
/// a note, keeps its last good state, and every pose stays finite.
#[test]
fn a_diverging_pose_stops_its_round_and_keeps_the_last_good_state() {
    let frames = &keyframes()[..3];
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    // Poses stepped at the round's last iteration (5 of 5), then at every iteration.
    for (pose_every, mapping_note) in [(5, "mapping's last step"), (1, "mapping stopped")] {
        let config = OptimizeConfig {
            lr_rotation: 1e30,
            mapping_pose_every: pose_every,
            ..quick_config()
        };
        let out = optimize_poses(frames, &gt, &config, Device::Cpu, |_| {}).unwrap();
        for d in &out.keyframes {
            assert!(
                d.notes.iter().any(|n| n.contains("tracking stopped")),
                "keyframe {}: {:?}",
                d.index,
                d.notes
            );
            assert!(
                d.notes.iter().any(|n| n.contains(mapping_note)),
                "every {pose_every}: {:?}",
                d.notes
            );
            assert!(d.tracking_loss_best.is_finite() && d.mapping_loss_last.is_finite());
        }
        // The poses kept are those of the last finite loss: the tracked ones here.
        for (d, p) in out.keyframes.iter().zip(&out.world_from_camera[1..]) {
            assert!(p.0.to_matrix().iter().all(|v| v.is_finite()), "{p:?}");
            assert_eq!(*p, d.tracked);
        }
    }
}

/// A keyframe whose depth no pose can explain (scaled by 1.6: a different room) ends
/// tracking with rendered depth that disagrees on most rays: it keeps its untracked pose,
/// is not mapped, and says why; its neighbours are refined.
#[test]
fn a_keyframe_tracking_cannot_explain_keeps_its_untracked_pose() {
    let mut frames = keyframes()[..3].to_vec();
    frames[1].depth.data.iter_mut().for_each(|d| *d *= 1.6);
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let config = OptimizeConfig {
        tracking_iters: 20,
        ..small_config()
    };
    let out = optimize_poses(&frames, &gt, &config, Device::Cpu, |_| {}).unwrap();
    let gated = &out.keyframes[0];
    eprintln!(
        "depth agreement: {:?}",
        out.keyframes
            .iter()
            .map(|d| d.tracking_depth_agreement)
            .collect::<Vec<_>>()
    );
    assert!(
        gated
            .skipped
            .as_deref()
            .is_some_and(|s| s.contains("did not converge")),
        "{gated:?}"
    );
    assert_eq!(out.world_from_camera[1], gated.untracked);
    assert!(out.keyframes[1].skipped.is_none(), "{:?}", out.keyframes[1]);
}

/// A keyframe whose given pose is far off (40 deg, 0.5 m: what a failed frame-to-frame
/// registration gives) does not converge from it; a recovery start at its true relative
/// pose brings it back, and it is kept and mapped with the recovery named. A recovery
/// that is as wrong leaves it skipped, with both agreements in the reason. Keyframes
/// that converge never ask for the recovery.
#[test]
fn a_keyframe_that_does_not_converge_is_recovered_from_a_second_start() {
    let frames = keyframes()[..3].to_vec();
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let wrong = Pose::from_parts(
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 40f64.to_radians()),
        Vector3::new(0.5, 0.0, 0.0),
    );
    let mut init = gt.clone();
    for i in 1..3 {
        init[i] = Pose(init[i - 1].0 * gt[i - 1].inverse().0 * gt[i].0);
    }
    // Keyframe 1's relative pose is off by `wrong`; keyframe 2's is right.
    let true_rel = Pose(gt[0].inverse().0 * gt[1].0);
    init[1] = Pose(gt[0].0 * true_rel.0 * wrong.0);
    init[2] = Pose(init[1].0 * gt[1].inverse().0 * gt[2].0);
    let config = OptimizeConfig {
        tracking_iters: 20,
        tracking_constant_velocity: false,
        ..small_config()
    };
    let mut asked = Vec::new();
    let out = field::optimize_poses_with_recovery(
        &frames,
        &init,
        &config,
        Device::Cpu,
        |i| {
            asked.push(i);
            Some((
                "test recovery".into(),
                Pose(gt[i - 1].inverse().0 * gt[i].0),
            ))
        },
        |_| {},
    )
    .unwrap();
    let k1 = &out.keyframes[0];
    eprintln!("{k1:?}");
    assert_eq!(asked, vec![1], "only the keyframe that failed asks");
    assert!(k1.skipped.is_none(), "{k1:?}");
    assert_eq!(k1.tracking_start, "test recovery");
    assert!(
        k1.notes.iter().any(|n| n.starts_with("recovered")),
        "{k1:?}"
    );
    assert_eq!(k1.tracking_start_losses.len(), 2);
    let e = relative_errors(&out.world_from_camera, &gt);
    assert!(e[0].0 < 2.0 && e[0].1 < 0.05, "recovered pair: {e:?}");
    // The same wrong pose as the recovery: still skipped, and the reason says so.
    let out = field::optimize_poses_with_recovery(
        &frames,
        &init,
        &config,
        Device::Cpu,
        |i| {
            let given = Pose(init[i - 1].inverse().0 * init[i].0);
            Some(("a wrong recovery".into(), given))
        },
        |_| {},
    )
    .unwrap();
    let why = out.keyframes[0].skipped.as_deref().unwrap_or_default();
    assert!(
        why.contains("did not converge") && why.contains("from a wrong recovery"),
        "{:?}",
        out.keyframes[0]
    );
}

/// A keyframe recorded 20 % darker (the camera's auto-exposure): with `exposure` its
/// affine brightness comes out near a gain of 0.8, while an unchanged keyframe's stays
/// near 1.
#[test]
fn a_darker_keyframe_learns_its_exposure() {
    let mut frames = keyframes()[..3].to_vec();
    for p in frames[2].color.pixels_mut() {
        for c in &mut p.0 {
            *c = (f64::from(*c) * 0.8).round() as u8;
        }
    }
    let gt: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let config = OptimizeConfig {
        exposure: true,
        ..small_config()
    };
    let out = optimize_poses(&frames, &gt, &config, Device::Cpu, |_| {}).unwrap();
    let gain = |k: usize| out.keyframes[k].exposure[0].exp();
    let bias = |k: usize| out.keyframes[k].exposure[1];
    eprintln!(
        "keyframe 1: gain {:.3} bias {:+.3}; keyframe 2: gain {:.3} bias {:+.3}",
        gain(0),
        bias(0),
        gain(1),
        bias(1)
    );
    // What matters is the brightness at mid-grey: gain * 0.5 + bias.
    let mid = |k: usize| gain(k) * 0.5 + bias(k);
    assert!(
        (mid(0) - 0.5).abs() < 0.03,
        "unchanged keyframe: {}",
        mid(0)
    );
    assert!((mid(1) - 0.4).abs() < 0.03, "darker keyframe: {}", mid(1));
}
