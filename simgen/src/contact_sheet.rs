//! A contact sheet per scene: up to four pairs (or, for sequences, frames spread over
//! the sequence), each row showing the reference colour, the source colour and their
//! depths (grey, near is bright, black where no surface), at 160 pixels wide.

use std::path::Path;

use image::{GenericImage, Rgb, RgbImage, imageops};

const THUMB_W: u32 = 160;

fn thumbs(dir: &Path, frame: u32, th: u32) -> rgbd::Result<(RgbImage, RgbImage)> {
    let stem = format!("{frame:06}");
    let cpath = dir.join(format!("color/{stem}.png"));
    let color = image::open(&cpath)
        .map_err(|e| rgbd::Error::invalid(&cpath, e.to_string()))?
        .to_rgb8();
    let dpath = dir.join(format!("depth/{stem}.png"));
    let depth = image::open(&dpath)
        .map_err(|e| rgbd::Error::invalid(&dpath, e.to_string()))?
        .to_luma16();
    let max = depth.pixels().map(|p| p.0[0]).max().unwrap_or(1).max(1);
    let grey = RgbImage::from_fn(depth.width(), depth.height(), |x, y| {
        let d = depth.get_pixel(x, y).0[0];
        if d == 0 {
            Rgb([0, 0, 0])
        } else {
            let v = (255.0 * (1.0 - 0.85 * f64::from(d) / f64::from(max))) as u8;
            Rgb([v, v, v])
        }
    });
    let f = imageops::FilterType::Triangle;
    Ok((
        imageops::resize(&color, THUMB_W, th, f),
        imageops::resize(&grey, THUMB_W, th, f),
    ))
}

/// Writes `dir/contact_sheet.png` for a scene of `frames` frames of `width` x `height`
/// pixels whose pairs are `pairs` (reference, source) frame ids; a sequence has none.
pub fn write(
    dir: &Path,
    (width, height): (u32, u32),
    frames: u32,
    pairs: &[(u32, u32)],
) -> rgbd::Result<()> {
    let th = (THUMB_W * height / width).max(1);
    let rows: Vec<(u32, u32)> = if pairs.is_empty() {
        (0..2)
            .map(|r| (r * frames / 2, (2 * r + 1) * frames / 4))
            .collect()
    } else {
        let step = (pairs.len() / 4).max(1);
        pairs.iter().step_by(step).take(4).copied().collect()
    };
    let mut sheet = RgbImage::from_pixel(
        4 * THUMB_W + 6,
        rows.len() as u32 * (th + 2),
        Rgb([40, 40, 40]),
    );
    for (r, (a, b)) in rows.iter().enumerate() {
        let (ca, da) = thumbs(dir, *a, th)?;
        let (cb, db) = thumbs(dir, *b, th)?;
        for (c, img) in [ca, cb, da, db].iter().enumerate() {
            sheet
                .copy_from(img, c as u32 * (THUMB_W + 2), r as u32 * (th + 2))
                .expect("thumbnails fit the sheet");
        }
    }
    rgbd::image::write_color(&dir.join("contact_sheet.png"), &sheet)
}
