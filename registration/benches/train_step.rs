//! One warm-up training step (batch of pairs, 128x128, the full model: geometry, forward,
//! losses, backward, Adam) and one inference per pair, on frames of the analytic room
//! (`rgbd::synthetic`, no data needed). Prints medians over the timed iterations.
//!
//! `cargo bench -p registration --bench train_step -- [paper|compact] [ITERS] [BATCH]`
//!
//! `cargo bench -p registration --bench train_step -- unet [ITERS]` times LEARNING.md's
//! U-Net step (b) built from the model's own visual blocks, the like-for-like partner of
//! `registration/reference/unet_step.py` (PyTorch).

use std::time::Instant;

use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use registration::learned::features_and_pose;
use registration::model::input::ModelInput;
use registration::model::{ModelConfig, RegistrationModel};
use registration::train::objective::{ObjectiveConfig, PairTargets, objective};
use rgbd::preprocess::preprocess_urr;
use rgbd::{FramePair, Intrinsics};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// LEARNING.md's U-Net (b) from the visual branch's blocks.
#[derive(burn::module::Module, Debug)]
struct UNet {
    stem: burn::nn::conv::Conv2d,
    stem_norm: burn::nn::GroupNorm,
    blocks: Vec<registration::model::visual::BasicBlock>,
    up: Vec<registration::model::visual::ConvNormRelu>,
    head: burn::nn::conv::Conv2d,
}

fn unet_step(iters: usize) {
    use burn::tensor::activation::relu;
    use burn::tensor::{Distribution, Tensor};
    use registration::model::init::Init;
    use registration::model::visual::{BasicBlock, ConvNormRelu};
    let device = Device::flex().autodiff();
    let mut init = Init::new(0, &device);
    let mut model = UNet {
        stem: init.conv2d(3, 64, 7, 2, false),
        stem_norm: init.group_norm(32, 64),
        blocks: vec![
            BasicBlock::new(&mut init, 64, 64, 1, 32),
            BasicBlock::new(&mut init, 64, 64, 1, 32),
            BasicBlock::new(&mut init, 64, 128, 2, 32),
            BasicBlock::new(&mut init, 128, 128, 1, 32),
            BasicBlock::new(&mut init, 128, 256, 2, 32),
            BasicBlock::new(&mut init, 256, 256, 1, 32),
        ],
        up: vec![
            ConvNormRelu::new(&mut init, 384, 128, 3, 32),
            ConvNormRelu::new(&mut init, 192, 64, 3, 32),
        ],
        head: init.conv2d(64, 32, 1, 1, true),
    };
    let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
    let x = Tensor::<4>::random([4, 3, 128, 128], Distribution::Normal(0.0, 1.0), &device);
    let t = Tensor::<4>::random([4, 32, 64, 64], Distribution::Normal(0.0, 1.0), &device);
    let up = |x: Tensor<4>| registration::model::visual::upsample2(x, &device);
    let mut times = Vec::new();
    for _ in 0..iters.max(2) {
        let t0 = Instant::now();
        let a = relu(model.stem_norm.forward(model.stem.forward(x.clone())));
        let a = model.blocks[1].forward(model.blocks[0].forward(a));
        let b = model.blocks[3].forward(model.blocks[2].forward(a.clone()));
        let c = model.blocks[5].forward(model.blocks[4].forward(b.clone()));
        let y = model.up[0].forward(Tensor::cat(vec![up(c), b], 1));
        let y = model.up[1].forward(Tensor::cat(vec![up(y), a], 1));
        let f = model.head.forward(y);
        let f = f.clone() / f.powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-12);
        let loss = (f * t.clone()).sum_dim(1).mean().neg();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optimizer.step(1e-4, model, grads);
        times.push(t0.elapsed().as_secs_f64());
    }
    let first = times[0];
    use burn::module::Module;
    println!(
        "U-Net step (LEARNING.md b, {:.2} M parameters): median {:.3} s (first {first:.3} s)",
        model.num_params() as f64 / 1e6,
        median(&mut times[1..])
    );
}

fn main() {
    registration::process::keep_freed_memory();
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.first().map(String::as_str) == Some("unet") {
        unet_step(args.get(1).and_then(|a| a.parse().ok()).unwrap_or(6));
        return;
    }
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
    let device = Device::flex().autodiff();
    let mut model = RegistrationModel::new(&model_config, &device);
    let objective_config = ObjectiveConfig::default();
    let mut optimizer: ModuleOptimizer = AdamConfig::new()
        .with_weight_decay(Some(WeightDecayConfig::new(1e-6)))
        .init();
    use burn::module::Module;
    println!(
        "model: {} parameters ({} image / {} point channels), batch {batch} pairs of 128x128",
        model.num_params(),
        model_config.image_channels,
        model_config.point_channels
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
        let grads = GradientsParams::from_grads(surrogate.backward(), &model);
        model = optimizer.step(1e-4, model, grads);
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

/// Inference per pair (geometry, network, matching), the median over `iters` pairs.
fn inference(
    model: &RegistrationModel,
    model_config: &ModelConfig,
    pairs: &[FramePair],
    iters: usize,
) {
    use burn::module::Module;
    let plain = model.valid();
    let mut test = *model_config;
    test.k_v2g = 32;
    let (mut g, mut f, mut m) = (vec![], vec![], vec![]);
    for p in pairs.iter().take(iters.max(1)) {
        let t0 = Instant::now();
        let input = ModelInput::new(&[&p.src_frame, &p.ref_frame], &test).expect("input");
        let t1 = Instant::now();
        let features = plain.forward(&input);
        let _ = features.to_data();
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
