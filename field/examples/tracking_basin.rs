//! How well tracking converges, with the mapping taken out of the question: keyframes
//! of a registered sequence are mapped at their reference poses (held fixed), then one
//! more keyframe is tracked from its reference pose and from starts perturbed by a
//! fixed rotation and translation in random directions, for several tracker settings.
//!
//! The reference poses of real data are not exact, so the figure that matters is how
//! far a perturbed start ends from the field's own optimum (tracking from the reference
//! pose with many iterations at small steps), not from the reference.
//!
//! ```sh
//! cargo run --release -p field --example tracking_basin -- \
//!     --dataset sevenscenes_redkitchen_0_199 --map 0,20,40 --track 60 --starts 4
//! ```

use std::path::PathBuf;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use field::device::Device;
use field::{Bounds, FrameToModel, OptimizeConfig};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
use rgbd::{Pose, Registry};

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dataset = arg(&args, "--dataset").ok_or("--dataset NAME")?;
    let map: Vec<usize> = arg(&args, "--map")
        .ok_or("--map I,J,...")?
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let track: usize = arg(&args, "--track").ok_or("--track K")?.parse()?;
    let starts: usize = arg(&args, "--starts").unwrap_or("4").parse()?;
    let deg: f64 = arg(&args, "--deg").unwrap_or("3").parse()?;
    let cm: f64 = arg(&args, "--cm").unwrap_or("5").parse()?;
    let registry = Registry::open(arg(&args, "--datasets").map(PathBuf::from).as_deref())?;
    let sequence = registry
        .get(dataset)?
        .sequences(None)?
        .into_iter()
        .next()
        .ok_or("no sequence")?;
    let frames: Vec<_> = map
        .iter()
        .chain(std::iter::once(&track))
        .map(|&i| sequence.load(i))
        .collect::<Result<_, _>>()?;
    let truth: Vec<Pose> = frames
        .iter()
        .map(|f| f.world_from_camera.ok_or("frames need reference poses"))
        .collect::<Result<_, _>>()?;
    let n = map.len();
    // Mapping at the reference poses: pose learning rates 0 hold them.
    let mut mapping = OptimizeConfig {
        lr_rotation: 0.0,
        lr_translation: 0.0,
        tracking_iters: 0,
        tracking_min_depth_agreement: 0.0,
        tracking_constant_velocity: false,
        ..OptimizeConfig::default()
    };
    if let Some(v) = arg(&args, "--log2-table") {
        mapping.field.log2_table = v.parse()?;
    }
    if let Some(v) = arg(&args, "--voxel-m") {
        mapping.field.voxel_m = v.parse()?;
    }
    if let Some(v) = arg(&args, "--rgb-weight") {
        mapping.losses.rgb = v.parse()?;
    }
    println!(
        "field: 2^{} table, {} m voxels, colour weight {}",
        mapping.field.log2_table, mapping.field.voxel_m, mapping.losses.rgb
    );
    let bounds =
        Bounds::from_depth(&frames, &truth, 8, mapping.bounds_margin_m).ok_or("no depth")?;
    let device = Device::Cpu;
    let mut session = FrameToModel::new(&frames[0], truth[0], bounds, &mapping, device)?;
    for i in 1..n {
        session.add_keyframe(&frames[i], truth[i])?;
    }
    eprintln!("mapped frames {map:?} at their reference poses; tracking frame {track}");
    let target = &frames[n];
    let optimum = {
        let c = OptimizeConfig {
            tracking_iters: 300,
            tracking_lr_start_factor: 1.0,
            tracking_lr_end_factor: 0.03,
            ..OptimizeConfig::default()
        };
        session.track_only(target, truth[n], &c, 0)
    };
    let err = |a: &Pose, b: &Pose| (rotation_error_deg(a, b), 100.0 * translation_error_m(a, b));
    let (r, t) = err(&optimum.pose, &truth[n]);
    println!(
        "field optimum (300 iterations from the reference): {r:.2} deg / {t:.2} cm from the reference, loss {:.4}, depth agreement {:.2}",
        optimum.loss_best, optimum.depth_agreement
    );
    let perturbed = perturbed_starts(&truth[n], starts, deg, cm);
    let variants = trackers(
        arg(&args, "--trackers").unwrap_or("co-slam,1:1,3:0.1,10:0.1,10:0.3,3:0.1:fresh"),
    )?;
    println!(
        "| tracker ({starts} starts at {deg} deg / {cm} cm) | to optimum: rotation mean / max (deg) | translation mean / max (cm) | to reference (deg / cm) | loss | best iteration |"
    );
    println!("|---|---|---|---|---|---|");
    for (label, config) in &variants {
        let outs: Vec<_> = perturbed
            .iter()
            .enumerate()
            .map(|(k, start)| session.track_only(target, *start, config, 1 + k as u64))
            .collect();
        let to_opt: Vec<(f64, f64)> = outs.iter().map(|o| err(&o.pose, &optimum.pose)).collect();
        let to_ref: Vec<(f64, f64)> = outs.iter().map(|o| err(&o.pose, &truth[n])).collect();
        let mean = |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| {
            v.iter().map(f).sum::<f64>() / v.len() as f64
        };
        let max = |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| v.iter().map(f).fold(0.0, f64::max);
        println!(
            "| {label} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.4} | {:.0} |",
            mean(&to_opt, |e| e.0),
            max(&to_opt, |e| e.0),
            mean(&to_opt, |e| e.1),
            max(&to_opt, |e| e.1),
            mean(&to_ref, |e| e.0),
            mean(&to_ref, |e| e.1),
            outs.iter().map(|o| o.loss_best).sum::<f64>() / outs.len() as f64,
            outs.iter().map(|o| o.best_iter as f64).sum::<f64>() / outs.len() as f64,
        );
    }
    Ok(())
}

/// `starts` starts: `reference` perturbed by exactly `deg` and `cm` in random
/// directions, in the camera frame of the tracked keyframe.
fn perturbed_starts(reference: &Pose, starts: usize, deg: f64, cm: f64) -> Vec<Pose> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let unit = |rng: &mut rand_chacha::ChaCha8Rng| loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.norm() > 0.1 && v.norm() <= 1.0 {
            return v.normalize();
        }
    };
    (0..starts)
        .map(|_| {
            let axis = Unit::new_normalize(unit(&mut rng));
            let noise = Pose::from_parts(
                UnitQuaternion::from_axis_angle(&axis, deg.to_radians()),
                unit(&mut rng) * cm / 100.0,
            );
            Pose(reference.0 * noise.0)
        })
        .collect()
}

/// The trackers of `spec`: `co-slam`, or `START:END[:fresh|resample][:ITERS]`
/// (learning-rate factors), comma-separated.
fn trackers(spec: &str) -> Result<Vec<(String, OptimizeConfig)>, Box<dyn std::error::Error>> {
    let mut variants: Vec<(String, OptimizeConfig)> = Vec::new();
    for item in spec.split(',') {
        if item == "co-slam" {
            variants.push((
                "co-slam (constant lr 1x, fresh samples)".into(),
                OptimizeConfig::co_slam_baseline(),
            ));
            continue;
        }
        let parts: Vec<&str> = item.split(':').collect();
        let mut c = OptimizeConfig {
            tracking_lr_start_factor: parts[0].parse()?,
            tracking_lr_end_factor: parts.get(1).ok_or("START:END")?.parse()?,
            ..OptimizeConfig::default()
        };
        for p in &parts[2..] {
            match *p {
                "fresh" => c.tracking_fixed_samples = false,
                "resample" => c.tracking_resample_rays = true,
                iters => c.tracking_iters = iters.parse()?,
            }
        }
        variants.push((
            format!(
                "{} samples, lr {}x -> {}x, {} iterations",
                if c.tracking_resample_rays {
                    "new rays and"
                } else if c.tracking_fixed_samples {
                    "fixed"
                } else {
                    "fresh"
                },
                c.tracking_lr_start_factor,
                c.tracking_lr_end_factor,
                c.tracking_iters
            ),
            c,
        ));
    }
    Ok(variants)
}
