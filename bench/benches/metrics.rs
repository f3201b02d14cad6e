//! Evaluation throughput on real pairs (ICL-NUIM at 128x128; Chamfer on 2 x 16384
//! points):
//! - `eval_one_pair_128`: every metric of one estimate on frames 0 and 20, from the
//!   definition (`chamfer_definition`) and with the pair prepared once (`rre_rte_chamfer`
//!   includes the preparation; `per_estimate` does not, and searches through the images
//!   as eval does; `per_estimate_trees` through k-d trees only);
//! - `eval_ci_job`: what `bench`'s eval stage computes for `.ci/run`'s reference job
//!   (pairs (i, i + 20) for every 10th i, six methods, plus the identity baseline),
//!   parallel over pairs. Its throughput, in estimates per second, is the figure to set
//!   beside the numpy/scipy reference's (`reference/metrics_reference.py` prints its
//!   own on that job's output).

#![allow(missing_docs)] // criterion's macros generate undocumented items

use bench::metrics::chamfer::chamfer_urr;
use bench::metrics::psnr3d::{PsnrParams, psnr3d_db};
use bench::metrics::{PairMetrics, pair_errors};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use rgbd::geometry::backproject::backproject_dense;
use rgbd::geometry::overlap::{OverlapParams, frame_overlap};
use rgbd::preprocess::preprocess_urr;
use rgbd::{FramePair, Pose, Registry};

fn metrics(c: &mut Criterion) {
    let registry = Registry::open(None).expect("registry");
    let seq = registry
        .get("iclnuim_livingroom1_clean_211")
        .and_then(|e| e.sequences(None))
        .expect("the ICL-NUIM sample (../shared/data)")
        .remove(0);
    one_pair(c, &seq);
    ci_job(c, &seq);
}

/// Each metric on one 128 x 128 pair of ICL-NUIM (frames 0 and 20).
fn one_pair(c: &mut Criterion, seq: &rgbd::Sequence) {
    let pair = FramePair::new(
        preprocess_urr(&seq.load(0).unwrap()),
        preprocess_urr(&seq.load(20).unwrap()),
    );
    let gt = pair.gt_ref_from_src.unwrap();
    let est = Pose::from_parts(
        nalgebra::UnitQuaternion::from_euler_angles(0.01, -0.02, 0.015),
        nalgebra::Vector3::new(0.02, -0.01, 0.03),
    ) * gt;
    let src = backproject_dense(&pair.src_frame.depth, &pair.src_frame.intrinsics);
    let reference = backproject_dense(&pair.ref_frame.depth, &pair.ref_frame.intrinsics);
    let mut g = c.benchmark_group("eval_one_pair_128");
    g.bench_function("chamfer_definition", |b| {
        b.iter(|| chamfer_urr(&src, &reference, &est, &gt))
    });
    g.bench_function("rre_rte_chamfer", |b| {
        b.iter(|| pair_errors(&est, &gt, &src, &reference))
    });
    let prepared = PairMetrics::new(&src, &reference, &gt);
    g.bench_function("per_estimate_trees", |b| b.iter(|| prepared.errors(&est)));
    let prepared = PairMetrics::with_images(
        &src,
        &reference,
        &pair.src_frame.intrinsics,
        &pair.ref_frame.intrinsics,
        &gt,
    );
    g.bench_function("per_estimate", |b| b.iter(|| prepared.errors(&est)));
    g.bench_function("overlap", |b| {
        b.iter(|| {
            frame_overlap(
                &pair.ref_frame,
                &pair.src_frame,
                &gt,
                &OverlapParams::default(),
            )
        })
    });
    g.bench_function("psnr3d", |b| {
        b.iter(|| {
            psnr3d_db(
                &pair.ref_frame,
                &pair.src_frame,
                &gt,
                &PsnrParams::default(),
            )
        })
    });
    g.finish();
}

/// The CI job's evaluation: every pair (i, i + 20) of ICL-NUIM with six estimates, with
/// prepared metrics and from the definition.
fn ci_job(c: &mut Criterion, seq: &rgbd::Sequence) {
    // The CI job's pairs, with six estimates each at the spread of real methods' errors.
    let offsets = [
        (0.0, 0.0),
        (0.3, 0.005),
        (1.0, 0.02),
        (2.0, 0.05),
        (10.0, 0.3),
    ];
    let pairs: Vec<_> = (0..seq.len().saturating_sub(20))
        .step_by(10)
        .map(|i| {
            let (r, s) = (seq.load(i).unwrap(), seq.load(i + 20).unwrap());
            let pair = FramePair::new(preprocess_urr(&r), preprocess_urr(&s));
            let gt = pair.gt_ref_from_src.unwrap();
            let mut estimates = vec![Pose::identity()];
            estimates.extend(offsets.iter().map(|&(deg, m): &(f64, f64)| {
                let a = deg.to_radians();
                Pose::from_parts(
                    nalgebra::UnitQuaternion::from_euler_angles(a, -0.5 * a, 0.3 * a),
                    nalgebra::Vector3::new(m, -0.5 * m, 0.7 * m),
                ) * gt
            }));
            let src = backproject_dense(&pair.src_frame.depth, &pair.src_frame.intrinsics);
            let reference = backproject_dense(&pair.ref_frame.depth, &pair.ref_frame.intrinsics);
            let k = (pair.src_frame.intrinsics, pair.ref_frame.intrinsics);
            (src, reference, gt, estimates, k)
        })
        .collect();
    let n_estimates: usize = pairs.iter().map(|p| p.3.len()).sum();
    let mut g = c.benchmark_group("eval_ci_job");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n_estimates as u64));
    g.bench_function(format!("{}_pairs_x_6_estimates", pairs.len()), |b| {
        b.iter(|| {
            pairs
                .par_iter()
                .map(|(src, reference, gt, estimates, (src_k, ref_k))| {
                    // As bench's eval stage: prepared once, the identity baseline, then
                    // every method's estimate.
                    let metrics = PairMetrics::with_images(src, reference, src_k, ref_k, gt);
                    let baseline = metrics.errors(&Pose::identity());
                    let errors: Vec<_> = estimates.iter().map(|e| metrics.errors(e)).collect();
                    (baseline, errors)
                })
                .collect::<Vec<_>>()
        })
    });
    // The same job from the definition, each estimate on its own (the code before
    // PairMetrics).
    g.bench_function(
        format!("{}_pairs_x_6_estimates_definition", pairs.len()),
        |b| {
            b.iter(|| {
                pairs
                    .par_iter()
                    .map(|(src, reference, gt, estimates, _)| {
                        let chamfer = |e: &Pose| chamfer_urr(src, reference, e, gt);
                        let baseline = chamfer(&Pose::identity());
                        let errors: Vec<_> = estimates.iter().map(chamfer).collect();
                        (baseline, errors)
                    })
                    .collect::<Vec<_>>()
            })
        },
    );
    g.finish();
}

criterion_group!(benches, metrics);
criterion_main!(benches);
