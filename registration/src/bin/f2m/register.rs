//! `f2m register`: two frames registered with a checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use rgbd::RgbdFrame;

use crate::open_sequence;

#[derive(Args, Debug)]
pub(crate) struct RegisterArgs {
    /// Checkpoint directory written by `f2m train`.
    #[arg(long, value_name = "CKPT_DIR")]
    pub(crate) checkpoint: PathBuf,
    /// Registry dataset the frames come from.
    #[arg(long)]
    pub(crate) dataset: String,
    /// Sequence of the dataset (default: its first).
    #[arg(long)]
    pub(crate) sequence: Option<String>,
    /// Reference frame id.
    #[arg(long = "ref", value_name = "FRAME")]
    pub(crate) reference: String,
    /// Source frame id.
    #[arg(long, value_name = "FRAME")]
    pub(crate) src: String,
    /// Write `ref.ply` and `src_in_ref.ply` (the source moved by the estimate) here.
    #[arg(long, value_name = "DIR")]
    pub(crate) ply: Option<PathBuf>,
    /// Write the model's input and descriptors of the pair (view 0 the source, view 1
    /// the reference) to FILE as safetensors, for PyTorch code
    /// (`registration/reference/load_checkpoint.py` checks a checkpoint with it).
    #[arg(long, value_name = "FILE")]
    pub(crate) tensors: Option<PathBuf>,
    /// Device of the model: auto (CUDA when present, else the CPU), cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto", value_name = "DEVICE")]
    pub(crate) device: field::device::DeviceChoice,
}

pub(crate) fn run_register(datasets: Option<&Path>, args: &RegisterArgs) -> Result<()> {
    let sequence = open_sequence(datasets, &args.dataset, args.sequence.as_deref())?;
    let load = |id: &str| -> Result<RgbdFrame> {
        let i = sequence
            .index_of(id)
            .with_context(|| format!("sequence {} has no frame {id}", sequence.name))?;
        Ok(rgbd::preprocess::preprocess_urr(&sequence.load(i)?))
    };
    let pair = rgbd::FramePair::new(load(&args.reference)?, load(&args.src)?);
    let device = args.device.resolve()?;
    let method = registration::learned::load("f2m", &args.checkpoint, device)?;
    if let Some(path) = &args.tensors {
        write_tensors(&args.checkpoint, &pair, device, path)?;
    }
    let estimate = method
        .run(&pair)
        .map_err(|e| anyhow::anyhow!("registration failed: {e}"))?;
    let pose = estimate.est_ref_from_src;
    let correspondences = estimate.correspondences.unwrap_or_default();
    let m = pose.matrix();
    println!("ref_from_src (row-major 4x4; maps source-camera points into the reference camera):");
    for r in 0..4 {
        println!(
            "{:.6} {:.6} {:.6} {:.6}",
            m[(r, 0)],
            m[(r, 1)],
            m[(r, 2)],
            m[(r, 3)]
        );
    }
    let t: Vec<String> = estimate
        .timings
        .iter()
        .map(|(n, d)| format!("{n} {:.3} s", d.as_secs_f64()))
        .collect();
    // The mean weighted distance of the correspondences moved by the final pose (after
    // the test-time RANSAC refit, so not the weighted SVD's own residual).
    let residual_m = correspondences
        .iter()
        .map(|c| {
            f64::from(c.weight) * f64::from((pose.transform_point_f32(&c.src) - c.reference).norm())
        })
        .sum::<f64>()
        / correspondences.len().max(1) as f64;
    log::info!(
        "{} correspondences, weighted residual under the final pose {residual_m:.4} m; {}",
        correspondences.len(),
        t.join(", ")
    );
    if let Some(gt) = pair.gt_ref_from_src {
        log::info!(
            "against the ground truth: rotation error {:.2} deg, translation error {:.1} cm",
            rgbd::geometry::pose_error::rotation_error_deg(&pose, &gt),
            100.0 * rgbd::geometry::pose_error::translation_error_m(&pose, &gt)
        );
    }
    if let Some(dir) = &args.ply {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        pair.ref_frame
            .point_cloud()
            .write_ply(&dir.join("ref.ply"))?;
        let mut src = pair.src_frame.point_cloud();
        for p in &mut src.positions {
            *p = pose.transform_point_f32(p);
        }
        src.normals = None;
        src.write_ply(&dir.join("src_in_ref.ply"))?;
        log::info!("wrote {}/ref.ply and src_in_ref.ply", dir.display());
    }
    Ok(())
}

/// The model input of `pair` at the checkpoint's test settings, and its descriptors, to
/// `path` (written beside it, then renamed).
fn write_tensors(
    checkpoint: &Path,
    pair: &rgbd::FramePair,
    device: tch::Device,
    path: &Path,
) -> Result<()> {
    use registration::model::input::ModelInput;
    let (model, config) = registration::train::checkpoint::load_model(checkpoint, device)?;
    let mut model_config = config.model;
    model_config.k_v2g = config.test_k_v2g;
    let input = ModelInput::new(&[&pair.src_frame, &pair.ref_frame], &model_config)?;
    let descriptors = model.describe(&input);
    let tensors = registration::model::export::named_tensors(&input, Some(&descriptors));
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let tmp = path.with_extension("safetensors.tmp");
    tch::Tensor::write_safetensors(&tensors, &tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("moving {} into place", tmp.display()))?;
    log::info!(
        "wrote the model input and descriptors to {} ({} tensors)",
        path.display(),
        tensors.len()
    );
    Ok(())
}
