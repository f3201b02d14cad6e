//! One tracking iteration and one mapping iteration at the paper's sizes (1024 rays per
//! keyframe, 32 + 21 samples, 16 levels x 2 features, table 2^19 per level as in
//! LEARNING.md's hash step), on frames of the analytic room at 640 x 480.
//!
//! `cargo bench -p field --bench iteration [-- ITERS [LOG2_TABLE]]` prints seconds per
//! iteration (median over ITERS, default 6, after one warm-up). LEARNING.md's reference
//! for the comparable hash-grid step is PyTorch 2.13 on the CPU: 1.02 s.

use std::time::Instant;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use burn::module::Module;
use burn::tensor::Device;
use field::optimize::{OptimizeConfig, Progress};
use field::optimize_poses;
use rgbd::synthetic::room_frame;
use rgbd::{Intrinsics, Pose};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let iters: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(6);
    let log2_table: u32 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(19);
    let k = Intrinsics::PRIMESENSE_640X480;
    let frames: Vec<_> = (0..3).map(|i| room_frame(i, &k, 5.0)).collect();
    let poses: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.unwrap())
        .collect();
    let mut base = OptimizeConfig::default();
    base.field.log2_table = log2_table;
    println!(
        "field iteration benchmark: {} rays x {} samples per keyframe, table 2^{log2_table}, {} threads",
        base.rays_per_keyframe,
        base.sampling.per_ray(),
        rayon::current_num_threads()
    );
    parts(base.rays_per_keyframe * base.sampling.per_ray(), log2_table);
    if args.get(2).map(String::as_str) == Some("parts") {
        return;
    }
    // Tracking: keyframe 1 against the field mapped on keyframe 0 (1 + iters iterations,
    // each timed by the optimiser's own clock as one block; divide).
    for (label, tracking, mapping) in [
        ("tracking (1 keyframe, field frozen)", iters + 1, 0),
        ("mapping, batch of 2 (field + 1 pose)", 0, iters + 1),
    ] {
        let config = OptimizeConfig {
            tracking_iters: tracking,
            mapping_iters: mapping,
            first_mapping_iters: 1,
            // The field is barely mapped: its depth agreement gates every keyframe.
            tracking_min_depth_agreement: 0.0,
            ..base.clone()
        };
        let mut times = Vec::new();
        for _ in 0..2 {
            let t = Instant::now();
            let mut per_keyframe = Vec::new();
            optimize_poses(&frames[..2], &poses[..2], &config, &Device::flex(), |p| {
                if let Progress::Keyframe { diagnostics, .. } = p {
                    per_keyframe.push(if tracking > 0 {
                        diagnostics.tracking_s
                    } else {
                        diagnostics.mapping_s
                    });
                }
            })
            .expect("runs");
            let _ = t;
            times.push(per_keyframe[0] / (iters + 1) as f64);
        }
        println!(
            "{label}: {:.3} s per iteration (runs: {:?})",
            median(times.clone()),
            times.iter().map(|t| format!("{t:.3}")).collect::<Vec<_>>()
        );
    }
}

/// Forward + backward time of each piece of the field at `n` points, seconds (median of 3).
fn parts(n: usize, log2_table: u32) {
    use burn::tensor::{Tensor, TensorData};
    use field::decoder::one_blob_tensor;
    use field::{Bounds, Field, FieldConfig};
    let device = Device::flex().autodiff();
    let bounds = Bounds {
        min_m: [-4.2, -3.2, -1.7],
        max_m: [4.2, 3.2, 1.7],
    };
    let config = FieldConfig {
        log2_table,
        ..FieldConfig::default()
    };
    let field = Field::new(bounds, &config, 1, &device);
    let frozen = field.clone().no_grad();
    let pts: Vec<f32> = (0..3 * n)
        .map(|i| ((i * 7919) % 10007) as f32 / 10007.0)
        .collect();
    let x = || Tensor::<2>::from_data(TensorData::new(pts.clone(), [n, 3]), &device).require_grad();
    let time = |label: &str, f: &dyn Fn()| {
        let mut t = Vec::new();
        for _ in 0..3 {
            let s = Instant::now();
            f();
            t.push(s.elapsed().as_secs_f64());
        }
        println!("  {label}: {:.3} s", median(t));
    };
    println!("pieces at {n} points (forward + backward):");
    time("hash grid, table frozen (tracking)", &|| {
        let x = x();
        let _ = frozen.grid.forward(x.clone()).sum().backward();
    });
    time("hash grid, table trained (mapping)", &|| {
        let x = x();
        let _ = field.grid.forward(x.clone()).sum().backward();
    });
    time("one-blob", &|| {
        let x = x();
        let _ = one_blob_tensor(x.clone(), 16).sum().backward();
    });
    time("decoders", &|| {
        let g = Tensor::<2>::ones([n, 32], &device).require_grad();
        let b = Tensor::<2>::ones([n, 48], &device).require_grad();
        let (s, c) = field.decoders.forward(g, b);
        let _ = (s.sum() + c.sum()).backward();
    });
    // LEARNING.md's step (c) with this field: points through a learnable pose, the
    // query, an MSE on the SDF, backward, Adam on the table, the decoders and the pose.
    {
        use burn::optim::{AdamConfig, GradientsParams};
        use field::pose::PoseDeltas;
        let mut f = field.clone();
        let mut deltas = PoseDeltas::identity(1, &device);
        let mut opt_grid = AdamConfig::new().init();
        let mut opt_dec = AdamConfig::new().init();
        let mut opt_pose = AdamConfig::new().init();
        let base = [Pose::identity()];
        let target = Tensor::<2>::ones([n, 1], &device).mul_scalar(0.3);
        let mut t = Vec::new();
        for _ in 0..4 {
            let s = Instant::now();
            let (r, tr) = deltas.compose(&base);
            let p = Tensor::<2>::from_data(TensorData::new(pts.clone(), [n, 3]), &device)
                .mul_scalar(8.0)
                .add_scalar(-4.0);
            let world = p.matmul(r.reshape([3, 3]).transpose()) + tr;
            let (sdf, _) = f.query(world);
            let e = sdf - target.clone();
            let loss = (e.clone() * e).mean();
            let mut grads = loss.backward();
            let gg = GradientsParams::from_module(&mut grads, &f.grid);
            let gd = GradientsParams::from_module(&mut grads, &f.decoders);
            let gp = GradientsParams::from_module(&mut grads, &deltas);
            f.grid = opt_grid.step(0.01, f.grid, gg);
            f.decoders = opt_dec.step(0.01, f.decoders, gd);
            deltas = opt_pose.step(1e-3, deltas, gp);
            t.push(s.elapsed().as_secs_f64());
        }
        println!(
            "  LEARNING.md hash step with this field (pose, query, MSE, backward, Adam): {:.3} s (first {:.3}; PyTorch 2.13 CPU: 1.02 s)",
            median(t[1..].to_vec()),
            t[0]
        );
    }
    time("whole query (trained)", &|| {
        let x = x();
        let (s, c) = field.query(x);
        let _ = (s.sum() + c.sum()).backward();
    });
}
