//! The data model on real RGB-D samples: back-projected frames moved by their poses
//! land on each other (the samples are consistent to about 0.5 cm).

use f2m_toolkit::rgbd::color_camera;
use f2m_toolkit::rgbd::geometry::knn::{NearestNeighbors, median};
use f2m_toolkit::rgbd::geometry::overlap::{OverlapParams, frame_overlap};
use f2m_toolkit::rgbd::preprocess::preprocess_urr;
use f2m_toolkit::rgbd::sequence::ColorRegistration;
use f2m_toolkit::rgbd::{FramePair, Pose, Sequence};

use crate::common::shared_sequence;

/// Median distance from the source's points, moved into the reference frame by the
/// ground truth, to the reference cloud (every `stride`-th source point).
fn median_nn_m(pair: &FramePair, stride: usize) -> f32 {
    let reference = pair.ref_frame.point_cloud();
    let gt = pair.gt_ref_from_src.expect("posed pair");
    let moved: Vec<_> = pair
        .src_frame
        .point_cloud()
        .positions
        .iter()
        .step_by(stride)
        .map(|p| gt.transform_point_f32(p))
        .collect();
    let tree = NearestNeighbors::new(&reference.positions);
    median(&tree.nearest_distances(&moved)).expect("non-empty")
}

fn pair(seq: &Sequence, ref_index: usize, src_index: usize) -> FramePair {
    FramePair::new(seq.load(ref_index).unwrap(), seq.load(src_index).unwrap())
}

#[test]
fn iclnuim_pairs_20_frames_apart_align_under_their_poses() {
    let seq = shared_sequence("iclnuim_livingroom1_clean_211");
    assert_eq!(seq.len(), 211);
    let mut medians = Vec::new();
    for i in (0..seq.len() - 20).step_by(20) {
        let p = pair(&seq, i, i + 20);
        let m = median_nn_m(&p, 7);
        assert!(m < 0.01, "pair ({i}, {}): median NN {m} m", i + 20);
        medians.push(m);
    }
    // Identity (no pose) must be clearly worse: the check can fail.
    let mut p = pair(&seq, 0, 20);
    p.gt_ref_from_src = Some(Pose::identity());
    let identity = median_nn_m(&p, 7);
    assert!(identity > 0.03, "identity baseline {identity}");
    eprintln!("ICL-NUIM 20-frame median NN (m): {medians:?}; identity {identity}");
}

#[test]
fn tum_pairs_align_under_their_mocap_poses() {
    let seq = shared_sequence("tum_fr1_pairs_2");
    let pairs = seq.defined_pairs.clone().expect("pairs.txt");
    assert_eq!(pairs, vec![(0, 1), (2, 3)]);
    for (a, b) in pairs {
        let m = median_nn_m(&pair(&seq, a, b), 3);
        assert!(m < 0.01, "TUM pair ({a}, {b}): median NN {m} m");
    }
}

#[test]
fn redwood_noisy_frames_align_under_gt_poses() {
    let seq = shared_sequence("redwood_livingroom1_noisy_5");
    let m = median_nn_m(&pair(&seq, 0, 4), 3);
    assert!(m < 0.01, "median NN {m}");
}

#[test]
fn overlap_of_real_pairs_falls_with_frame_gap() {
    let seq = shared_sequence("iclnuim_livingroom1_clean_211");
    let params = OverlapParams::default();
    let overlap = |a: usize, b: usize| {
        let p = pair(&seq, a, b);
        let (r, s) = (preprocess_urr(&p.ref_frame), preprocess_urr(&p.src_frame));
        frame_overlap(&r, &s, &p.gt_ref_from_src.unwrap(), &params)
    };
    let (o0, o20, o50) = (overlap(100, 100), overlap(100, 120), overlap(100, 150));
    assert_eq!(o0, 1.0);
    assert!(o20 > o50 && o50 < 0.95, "overlaps {o20} {o50}");
    eprintln!("ICL-NUIM overlap at 128x128: 20 frames {o20:.3}, 50 frames {o50:.3}");
}

/// RMS difference of grey levels (0-1) between source pixels and the reference pixels
/// they land on under the ground truth, where the reference depth agrees within 3 cm
/// (every `stride`-th source pixel).
fn photometric_rms(pair: &FramePair, stride: u32) -> f64 {
    let gt = pair.gt_ref_from_src.expect("posed pair");
    let (src, reference) = (&pair.src_frame, &pair.ref_frame);
    let k = &src.intrinsics;
    let grey = |c: [u8; 3]| c.iter().map(|v| f64::from(*v)).sum::<f64>() / 765.0;
    let (mut sum, mut n) = (0.0, 0usize);
    for v in (20..src.depth.height - 20).step_by(stride as usize) {
        for u in (20..src.depth.width - 20).step_by(stride as usize) {
            let d = src.depth.get(u, v);
            if d <= 0.0 {
                continue;
            }
            let p = gt.transform_point(&k.backproject(f64::from(u), f64::from(v), f64::from(d)));
            let Some((x, y)) = reference.intrinsics.project(&p) else {
                continue;
            };
            let (x, y) = (x.round(), y.round());
            if x < 0.0 || y < 0.0 || x >= f64::from(k.width) || y >= f64::from(k.height) {
                continue;
            }
            let dr = reference.depth.get(x as u32, y as u32);
            if dr <= 0.0 || (f64::from(dr) - p.z).abs() > 0.03 {
                continue;
            }
            let e = grey(src.color.get_pixel(u, v).0)
                - grey(reference.color.get_pixel(x as u32, y as u32).0);
            sum += e * e;
            n += 1;
        }
    }
    assert!(n > 1000, "only {n} corresponding pixels");
    (sum / n as f64).sqrt()
}

/// 7-Scenes stores colour unregistered to depth; the registry's colour camera
/// reprojects it, and pixels that the reference poses put on the same point then show
/// the same colour (the RMS grey difference falls by more than a third), while the
/// depth (0 and 65535 invalid) aligns under the poses.
#[test]
fn sevenscenes_colour_registered_through_its_colour_camera_agrees_across_frames() {
    let seq = shared_sequence("sevenscenes_redkitchen_0_199");
    assert_eq!(seq.len(), 200);
    let ColorRegistration::Reproject(registered_camera) = seq.color_registration else {
        panic!(
            "7-Scenes needs a colour camera: {:?}",
            seq.color_registration
        );
    };
    let mut stored = seq.clone();
    stored.color_registration = ColorRegistration::SameSize;
    for (a, b) in [(0, 20), (100, 120)] {
        let registered = pair(&seq, a, b);
        let m = median_nn_m(&registered, 7);
        assert!(m < 0.015, "pair ({a}, {b}): median NN {m} m");
        let before = photometric_rms(&pair(&stored, a, b), 3);
        let after = photometric_rms(&registered, 3);
        eprintln!("7-Scenes ({a}, {b}): grey RMS {before:.4} as stored, {after:.4} registered");
        assert!(after < 0.67 * before, "({a}, {b}): {before} -> {after}");
    }
    // The estimate from the stored colour finds the registry's camera again.
    let frames: Vec<_> = (0..4).map(|i| stored.load(50 * i).unwrap()).collect();
    let fit = color_camera::estimate(&frames).expect("edges");
    assert!(fit.is_misregistered(&seq.intrinsics, 2.0), "{fit:?}");
    assert!(
        (fit.camera.fx / registered_camera.fx - 1.0).abs() < 0.02,
        "{fit:?} vs {registered_camera:?}"
    );
}
