//! One tracking iteration and one mapping iteration at the paper's sizes (1024 rays per
//! keyframe, 32 + 21 samples, 16 levels x 2 features, table 2^19 per level as in
//! LEARNING.md's hash step), on frames of the analytic room at 640 x 480.
//!
//! `cargo bench -p field --bench iteration [-- ITERS [LOG2_TABLE] [--device=DEVICE]]`
//! prints seconds per iteration (median over ITERS, default 6, after one warm-up), on
//! DEVICE (`auto|cpu|cuda[:N]`, default cpu). LEARNING.md's reference
//! for the comparable hash-grid step is PyTorch 2.13 on the CPU: 1.02 s.

use std::time::Instant;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use field::device::Device;
use field::optimize::{OptimizeConfig, Progress};
use field::optimize_poses;
use rgbd::synthetic::room_frame;
use rgbd::{Intrinsics, Pose};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    field::process::keep_freed_memory();
    let choice: field::device::DeviceChoice = std::env::args()
        .find_map(|a| a.strip_prefix("--device=").map(str::to_string))
        .map_or(Ok(field::device::DeviceChoice::Cpu), |d| d.parse())
        .unwrap_or_else(|e| panic!("{e}"));
    let device = choice.resolve().unwrap_or_else(|e| panic!("{e}"));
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
        "field iteration benchmark: {} rays x {} samples per keyframe, table 2^{log2_table}, {} threads (rayon), {} (libtorch {}), on {device:?}",
        base.rays_per_keyframe,
        base.sampling.per_ray(),
        rayon::current_num_threads(),
        tch::get_num_threads(),
        field::device::LIBTORCH_VERSION
    );
    parts(
        base.rays_per_keyframe * base.sampling.per_ray(),
        log2_table,
        device,
    );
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
            optimize_poses(&frames[..2], &poses[..2], &config, device, |p| {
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
fn parts(n: usize, log2_table: u32, device: Device) {
    use field::decoder::one_blob_tensor;
    use field::optim::{Adam, AdamConfig};
    use field::pose::PoseDeltas;
    use field::tensor::{from_host, gradients};
    use field::{Bounds, Field, FieldConfig};
    use tch::{Kind, Tensor};
    let bounds = Bounds {
        min_m: [-4.2, -3.2, -1.7],
        max_m: [4.2, 3.2, 1.7],
    };
    let config = FieldConfig {
        log2_table,
        ..FieldConfig::default()
    };
    let field = Field::new(bounds, &config, 1, device);
    let frozen = field.frozen();
    let pts: Vec<f32> = (0..3 * n)
        .map(|i| ((i * 7919) % 10007) as f32 / 10007.0)
        .collect();
    let x = || from_host(&pts, &[n, 3], device).set_requires_grad(true);
    let backward = |loss: &Tensor, inputs: &[&Tensor]| {
        let _ = gradients(loss, inputs);
    };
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
        backward(&frozen.grid.forward(&x).sum(Kind::Float), &[&x]);
    });
    time("hash grid, table trained (mapping)", &|| {
        let x = x();
        backward(
            &field.grid.forward(&x).sum(Kind::Float),
            &[&x, &field.grid.table],
        );
    });
    time("one-blob", &|| {
        let x = x();
        backward(&one_blob_tensor(&x, 16).sum(Kind::Float), &[&x]);
    });
    time("decoders", &|| {
        let g = Tensor::ones([n as i64, 32], (Kind::Float, device)).set_requires_grad(true);
        let b = Tensor::ones([n as i64, 48], (Kind::Float, device)).set_requires_grad(true);
        let (s, c) = field.decoders.forward(&g, &b);
        let mut inputs = vec![&g, &b];
        inputs.extend(field.decoders.weights());
        backward(&(s.sum(Kind::Float) + c.sum(Kind::Float)), &inputs);
    });
    // LEARNING.md's step (c) with this field: points through a learnable pose, the
    // query, an MSE on the SDF, backward, Adam on the table, the decoders and the pose.
    {
        let mut f = field.shallow_clone();
        let mut deltas = PoseDeltas::identity(1, device);
        let mut opt_field = Adam::new(AdamConfig::default());
        let mut opt_pose = Adam::new(AdamConfig::default());
        let base = [Pose::identity()];
        let target = Tensor::ones([n as i64, 1], (Kind::Float, device)) * 0.3;
        let mut t = Vec::new();
        for _ in 0..4 {
            let s = Instant::now();
            let (r, tr) = deltas.compose(&base);
            let p = from_host(&pts, &[n, 3], device) * 8.0 - 4.0;
            let world = p.matmul(&r.reshape([3, 3]).tr()) + tr;
            let (sdf, _) = f.query(&world);
            let e = sdf - &target;
            let loss = (&e * &e).mean(Kind::Float);
            let params = f.parameters();
            let mut inputs = params.to_vec();
            inputs.extend([&deltas.rotation, &deltas.translation]);
            let mut g = gradients(&loss, &inputs);
            let pose_g = g.split_off(5);
            let stepped = opt_field.step(0.01, &params, &g);
            let poses = opt_pose.step(1e-3, &[&deltas.rotation, &deltas.translation], &pose_g);
            let mut stepped = stepped.into_iter();
            f.grid.table = stepped.next().unwrap();
            f.decoders =
                field::decoder::Decoders::from_weights([0; 4].map(|_| stepped.next().unwrap()));
            let mut poses = poses.into_iter();
            deltas = PoseDeltas {
                rotation: poses.next().unwrap(),
                translation: poses.next().unwrap(),
            };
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
        let (s, c) = field.query(&x);
        let mut inputs = vec![&x];
        inputs.extend(field.parameters());
        backward(&(s.sum(Kind::Float) + c.sum(Kind::Float)), &inputs);
    });
}
