//! Writes this crate's SIFT keypoints and descriptors of colour images as JSON, for the
//! cross-check against OpenCV (`registration/reference/sift_reference.py`):
//!
//!     sift_features OUT_DIR IMAGE...
//!
//! The N-th IMAGE (from 0) gives `OUT_DIR/NNNN.png`, its pixels as decoded here (so
//! that both sides see the same pixels whatever their JPEG decoders), and
//! `OUT_DIR/NNNN.json`: `{"source", "width", "height", "keypoints": [[x, y, size,
//! angle_deg, response, octave], ...], "descriptors": [[128 values], ...]}`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use registration::classic::sift::{SiftConfig, detect_and_describe, opencv_grey};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 || args[0].starts_with('-') {
        bail!("usage: sift_features OUT_DIR IMAGE...");
    }
    let out = PathBuf::from(&args[0]);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    for (n, path) in args[1..].iter().enumerate() {
        let rgb = image::open(path)
            .with_context(|| format!("reading {path}"))?
            .to_rgb8();
        let (kps, descriptors) = detect_and_describe(&opencv_grey(&rgb), &SiftConfig::default());
        let doc = serde_json::json!({
            "source": path,
            "width": rgb.width(),
            "height": rgb.height(),
            "keypoints": kps
                .iter()
                .map(|k| serde_json::json!([k.x, k.y, k.size, k.angle_deg, k.response, k.octave]))
                .collect::<Vec<_>>(),
            "descriptors": descriptors.iter().map(|d| d.to_vec()).collect::<Vec<_>>(),
        });
        let png = out.join(format!("{n:04}.png"));
        rgb.save(&png)
            .with_context(|| format!("writing {}", png.display()))?;
        let file = out.join(format!("{n:04}.json"));
        rgbd::io::atomic_write_bytes(&file, doc.to_string().as_bytes())
            .with_context(|| format!("writing {}", file.display()))?;
        println!("{path}: {} keypoints -> {}", kps.len(), file.display());
    }
    Ok(())
}
