//! The classic baselines on one real pair (ICL-NUIM frames 0 and 50 at UR&R's 128x128, as
//! bench feeds them), stage by stage:
//! - `prepare`: voxel down-sampling, normals and k-d tree of both clouds;
//! - `icp`: point-to-plane ICP from the identity, both stages (the clouds prepared);
//! - `sift`: SIFT features of both frames, matching and depth lifting;
//! - `register/{icp,fpfh,sift}`: each method's whole `register`.
//!
//! The comparison with Open3D is bench's side-by-side (`reports/bench-baselines`: each
//! method's own time per pair on the same exported frames); this bench splits ours into
//! its stages.

#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{Criterion, criterion_group, criterion_main};
use registration::classic::cloud::PreparedCloud;
use registration::classic::icp::icp_point_to_plane;
use registration::classic::{self, ClassicConfig};
use registration::pipeline::Matcher;
use registration::pipeline::describe::{Described, sift_view};
use rgbd::preprocess::preprocess_urr;
use rgbd::{FramePair, Pose, RegistrationMethod, Registry};

fn classic(c: &mut Criterion) {
    let registry = Registry::open(None).expect("registry");
    let seq = registry
        .get("iclnuim_livingroom1_clean_211")
        .and_then(|e| e.sequences(None))
        .expect("the ICL-NUIM sample (../shared/data)")
        .remove(0);
    let pair = FramePair::new(
        preprocess_urr(&seq.load(0).unwrap()),
        preprocess_urr(&seq.load(50).unwrap()),
    );
    let config = ClassicConfig::default();
    let prepare = |f: &rgbd::RgbdFrame| {
        PreparedCloud::new(&f.point_cloud(), config.voxel_m, config.normal_radius_m, 30)
    };
    let mut g = c.benchmark_group("classic_icl_0_50");
    g.bench_function("prepare", |b| {
        b.iter(|| (prepare(&pair.ref_frame), prepare(&pair.src_frame)))
    });
    let (r, s) = (prepare(&pair.ref_frame), prepare(&pair.src_frame));
    eprintln!(
        "clouds: {} reference and {} source points",
        r.len(),
        s.len()
    );
    g.bench_function("icp", |b| {
        b.iter(|| icp_point_to_plane(&s, &r, &Pose::identity(), &config.icp))
    });
    g.bench_function("sift", |b| {
        b.iter(|| {
            let described = Described {
                reference: sift_view(&pair.ref_frame, &config.sift.sift),
                src: sift_view(&pair.src_frame, &config.sift.sift),
            };
            Matcher::Ratio {
                ratio: config.sift.ratio,
                min_matches: 0,
            }
            .correspond(&described)
        })
    });
    g.bench_function("register/icp", |b| {
        b.iter(|| classic::icp(&config).register(&pair))
    });
    g.bench_function("register/fpfh", |b| {
        b.iter(|| classic::fpfh(&config).register(&pair))
    });
    g.bench_function("register/sift", |b| {
        b.iter(|| classic::sift(&config).register(&pair))
    });
    g.finish();
}

criterion_group!(benches, classic);
criterion_main!(benches);
