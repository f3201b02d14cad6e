//! One warm-up training step (batch of pairs, 128x128, the full model: geometry, forward,
//! losses, backward, Adam) and one inference per pair, on frames of the analytic room
//! (`rgbd::synthetic`, no data needed). Prints medians over the timed iterations.
//!
//! `cargo bench -p registration --bench train_step -- [paper|compact] [ITERS] [BATCH]`
//!
//! `cargo bench -p registration --bench train_step -- unet [ITERS]` times LEARNING.md's
//! U-Net step (b) built from the model's own visual blocks, the like-for-like partner of
//! `registration/reference/unet_step.py` (PyTorch): its upsampling (align_corners =
//! False), its 1x1 head convolution, and Adam in place, as the trainers step it.
//!
//! `cargo bench -p registration --bench train_step -- network [paper|compact] [ITERS]
//! [BATCH] [INPUT.safetensors]` times the network's own step on one fixed batch (forward,
//! a fixed linear loss of the descriptors, backward, Adam: no geometry, no host-side
//! losses) and writes the batch's input to INPUT, so that
//! `registration/reference/model_step.py` times the same step in PyTorch on it.
//!
//! `F2M_BENCH_DEVICE=cuda` (or `cuda:N`, `auto`) runs on a GPU; the CPU by default.

use std::time::Instant;

use field::optim::{Adam, AdamConfig};
use field::tensor::gradients;
use registration::learned::features_and_pose;
use registration::model::input::ModelInput;
use registration::model::params::{Conv2d, GroupNorm, Params};
use registration::model::{ModelConfig, RegistrationModel};
use registration::train::objective::{ObjectiveConfig, PairTargets, objective};
use rgbd::preprocess::preprocess_urr;
use rgbd::{FramePair, Intrinsics};
use tch::{Device, Kind, Tensor};

/// The allocator of `f2m`, so the step is timed as the trainer runs it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// LEARNING.md's U-Net (b) from the visual branch's blocks.
struct UNet {
    stem: Conv2d,
    stem_norm: GroupNorm,
    blocks: Vec<registration::model::visual::BasicBlock>,
    up: Vec<registration::model::visual::ConvNormRelu>,
    head: registration::model::params::Linear,
}

fn unet_step(iters: usize, device: Device) {
    use registration::model::init::Init;
    use registration::model::visual::{BasicBlock, ConvNormRelu};
    let mut init = Init::new(0, device);
    let model = UNet {
        stem: init.conv2d("stem", 3, 64, 7, 2),
        stem_norm: init.group_norm("stem_norm", 32, 64),
        blocks: [
            (64, 64, 1),
            (64, 64, 1),
            (64, 128, 2),
            (128, 128, 1),
            (128, 256, 2),
            (256, 256, 1),
        ]
        .iter()
        .enumerate()
        .map(|(i, &(a, b, s))| BasicBlock::new(&mut init, &format!("blocks.{i}"), (a, b), s, 32))
        .collect(),
        up: vec![
            ConvNormRelu::new(&mut init, "up.0", 384, 128, 3, 32),
            ConvNormRelu::new(&mut init, "up.1", 192, 64, 3, 32),
        ],
        // The 1x1 head convolution with its bias (`Linear::forward_pixels`).
        head: init.linear("head", 64, 32, true),
    };
    let params: Params = init.finish();
    let mut optimizer = Adam::new(AdamConfig::default());
    let x = Tensor::randn([4, 3, 128, 128], (Kind::Float, device));
    let t = Tensor::randn([4, 32, 64, 64], (Kind::Float, device));
    let mut times = Vec::new();
    // The reference's upsampling (align_corners = False; the model's own aligns them).
    let up2 = |x: &Tensor| {
        let (_, _, h, w) = x.size4().expect("an image batch");
        x.upsample_bilinear2d([2 * h, 2 * w], false, None, None)
    };
    for _ in 0..iters.max(2) {
        let t0 = Instant::now();
        let p = &params;
        let a = model
            .stem_norm
            .forward(p, &model.stem.forward(p, &x))
            .relu();
        let a = model.blocks[1].forward(p, &model.blocks[0].forward(p, &a));
        let b = model.blocks[3].forward(p, &model.blocks[2].forward(p, &a));
        let c = model.blocks[5].forward(p, &model.blocks[4].forward(p, &b));
        let y = model.up[0].forward(p, &Tensor::cat(&[&up2(&c), &b], 1));
        let y = model.up[1].forward(p, &Tensor::cat(&[&up2(&y), &a], 1));
        let f = model.head.forward_pixels(p, &y);
        let norm = f
            .square()
            .sum_dim_intlist(Some([1i64].as_slice()), true, Kind::Float)
            .sqrt()
            .clamp_min(1e-12);
        let f = f / norm;
        let loss = -(f * &t)
            .sum_dim_intlist(Some([1i64].as_slice()), false, Kind::Float)
            .mean(Kind::Float);
        let trainable = params.trainable();
        let grads = gradients(&loss, &trainable);
        // In place, as the trainers' optimiser and PyTorch's Adam step.
        optimizer.step_in_place(1e-4, &trainable, &grads);
        times.push(t0.elapsed().as_secs_f64());
    }
    let first = times[0];
    println!(
        "U-Net step (LEARNING.md b, {:.2} M parameters, {device:?}, {} threads): median {:.3} s (first {first:.3} s)",
        params.num_trainable() as f64 / 1e6,
        tch::get_num_threads(),
        median(&mut times[1..])
    );
}

fn main() {
    registration::process::keep_freed_memory();
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let device = match std::env::var("F2M_BENCH_DEVICE") {
        Ok(d) => d
            .parse::<field::device::DeviceChoice>()
            .expect("F2M_BENCH_DEVICE"),
        Err(_) => field::device::DeviceChoice::Cpu,
    }
    .resolve()
    .expect("device");
    if args.first().map(String::as_str) == Some("unet") {
        unet_step(
            args.get(1).and_then(|a| a.parse().ok()).unwrap_or(6),
            device,
        );
        return;
    }
    let network_only = args.first().map(String::as_str) == Some("network");
    let args = if network_only { &args[1..] } else { &args[..] };
    let model_config = match args.first().map(String::as_str) {
        Some("compact") => ModelConfig::compact(),
        _ => ModelConfig::paper(),
    };
    let iters: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(4);
    let batch: usize = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(4);
    let intr = Intrinsics::PRIMESENSE_640X480;
    let pairs: Vec<FramePair> = (0..batch)
        .map(|i| {
            let r = preprocess_urr(&rgbd::synthetic::room_frame(2 * i, &intr, 3.0));
            let s = preprocess_urr(&rgbd::synthetic::room_frame(2 * i + 1, &intr, 3.0));
            FramePair::new(r, s)
        })
        .collect();
    let frames: Vec<&rgbd::RgbdFrame> = pairs
        .iter()
        .flat_map(|p| [&p.src_frame, &p.ref_frame])
        .collect();
    let mut model = RegistrationModel::new(&model_config, device);
    if network_only {
        network_step(&mut model, &model_config, &frames, iters, args.get(3));
        return;
    }
    let objective_config = ObjectiveConfig::default();
    let mut optimizer = registration::train::optimizer::Optimizer::new(
        &registration::train::TrainConfig::warmup("bench"),
    );
    println!(
        "model: {} parameters ({} image / {} point channels), batch {batch} pairs of 128x128, {device:?}, {} threads",
        model.params().num_trainable(),
        model_config.image_channels,
        model_config.point_channels,
        tch::get_num_threads()
    );
    let (mut geo, mut fwd, mut bwd, mut total) = (vec![], vec![], vec![], vec![]);
    for it in 0..iters + 1 {
        let t0 = Instant::now();
        let input = ModelInput::new(&frames, &model_config).expect("input");
        let targets: Vec<PairTargets> = pairs
            .iter()
            .enumerate()
            .map(|(k, p)| {
                PairTargets::new(
                    &input,
                    2 * k,
                    2 * k + 1,
                    &p.gt_ref_from_src.unwrap(),
                    &objective_config,
                    k as u64,
                )
            })
            .collect();
        let t1 = Instant::now();
        let features = model.forward(&input);
        let (surrogate, loss) = objective(&features, input.side, &targets, &objective_config);
        let t2 = Instant::now();
        optimizer.step(1e-4, &mut model, &surrogate);
        let t3 = Instant::now();
        let s = |a: Instant, b: Instant| (b - a).as_secs_f64();
        println!(
            "step {it}: geometry {:.3} s, forward + losses {:.3} s, backward + Adam {:.3} s, total {:.3} s (loss {:.4})",
            s(t0, t1),
            s(t1, t2),
            s(t2, t3),
            s(t0, t3),
            loss.total
        );
        if it > 0 {
            geo.push(s(t0, t1));
            fwd.push(s(t1, t2));
            bwd.push(s(t2, t3));
            total.push(s(t0, t3));
        }
        if it == 0 {
            let n: Vec<usize> = input.layers.iter().map(|l| l.points.len()).collect();
            let k: Vec<usize> = input.conv.iter().map(|c| c.neighbours.k).collect();
            println!("  points per layer {n:?}, neighbour slots {k:?}");
        }
    }
    println!(
        "training step median of {iters}: {:.3} s (geometry {:.3}, forward + losses {:.3}, backward + Adam {:.3})",
        median(&mut total),
        median(&mut geo),
        median(&mut fwd),
        median(&mut bwd)
    );
    inference(&model, &model_config, &pairs, iters);
}

/// The network's step on one batch: forward, `sum(d * w)` for a fixed `w`, backward,
/// Adam; the median over `iters` after one untimed step.
fn network_step(
    model: &mut RegistrationModel,
    model_config: &ModelConfig,
    frames: &[&rgbd::RgbdFrame],
    iters: usize,
    dump: Option<&String>,
) {
    let input = ModelInput::new(frames, model_config).expect("input");
    if let Some(path) = dump {
        let tensors = registration::model::export::named_tensors(&input, None);
        Tensor::write_safetensors(&tensors, path).expect("writing the input");
        println!("wrote the batch's input to {path}");
    }
    let rows = (input.views * input.side * input.side) as i64;
    let w = Tensor::randn(
        [rows, model.feature_dim() as i64],
        (Kind::Float, model.device()),
    );
    let mut optimizer = registration::train::optimizer::Optimizer::new(
        &registration::train::TrainConfig::warmup("bench"),
    );
    let mut times = Vec::new();
    for _ in 0..iters + 1 {
        let t0 = Instant::now();
        let d = model.forward(&input);
        let loss = (d * &w).sum(Kind::Float);
        optimizer.step(1e-4, model, &loss);
        let _ = field::tensor::scalar(&loss);
        times.push(t0.elapsed().as_secs_f64());
    }
    println!(
        "network step ({} views of {}x{}, {} points at layer 0, {device:?}, {} threads): median {:.3} s (first {:.3} s)",
        input.views,
        input.side,
        input.side,
        input.layers[0].points.len(),
        tch::get_num_threads(),
        median(&mut times[1..]),
        times[0],
        device = model.device(),
    );
}

/// Inference per pair (geometry, network, matching), the median over `iters` pairs.
fn inference(
    model: &RegistrationModel,
    model_config: &ModelConfig,
    pairs: &[FramePair],
    iters: usize,
) {
    let mut test = *model_config;
    test.k_v2g = 32;
    let (mut g, mut f, mut m) = (vec![], vec![], vec![]);
    for p in pairs.iter().take(iters.max(1)) {
        let t0 = Instant::now();
        let input = ModelInput::new(&[&p.src_frame, &p.ref_frame], &test).expect("input");
        let t1 = Instant::now();
        let features = model.describe(&input);
        let _ = field::tensor::to_host(&features);
        let t2 = Instant::now();
        let _ = features_and_pose(
            &input,
            &features,
            &registration::matching::MatchConfig::paper(),
        );
        let t3 = Instant::now();
        g.push((t1 - t0).as_secs_f64());
        f.push((t2 - t1).as_secs_f64());
        m.push((t3 - t2).as_secs_f64());
    }
    let (g, f, m) = (median(&mut g), median(&mut f), median(&mut m));
    println!(
        "inference per pair: {:.3} s (geometry {g:.3}, network {f:.3}, matching {m:.3})",
        g + f + m
    );
}
