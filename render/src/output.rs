//! Outputs other tools read: depth as f32 OpenEXR (one `Z` channel, metres, as Blender
//! writes depth), linear colour as f32 RGB OpenEXR, tonemapped colour as 8-bit sRGB
//! PNG, and NumPy `.npy` arrays (float32). Writes are atomic.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::*;
use rgbd::DepthImage;

/// RLE in 64x64 tiles (`exr`'s fast lossless encoding) with the tiles stored in
/// increasing order: `exr` compresses tiles in parallel and, with an unspecified line
/// order, writes them in the order they finish, so the same image would not always
/// give the same bytes.
const ENCODING: Encoding = Encoding {
    line_order: LineOrder::Increasing,
    ..Encoding::FAST_LOSSLESS
};

/// Writes depth as a single-channel (`Z`) f32 EXR, metres, 0 = no hit.
pub fn write_depth_exr(path: &Path, depth: &DepthImage) -> rgbd::Result<()> {
    let channel = AnyChannel::new("Z", FlatSamples::F32(depth.data.clone()));
    let layer = Layer::new(
        (depth.width as usize, depth.height as usize),
        LayerAttributes::named("depth"),
        ENCODING,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    write_exr_layer(path, layer)
}

/// Encodes one f32 layer as EXR in memory, then writes it atomically.
fn write_exr_layer(path: &Path, layer: Layer<AnyChannels<FlatSamples>>) -> rgbd::Result<()> {
    let mut buf = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut buf)
        .map_err(|e| rgbd::Error::invalid(path, format!("EXR encoding failed: {e}")))?;
    rgbd::io::atomic_write_bytes(path, buf.get_ref())
}

/// Reads the `Z` (or only) f32 channel of an EXR written by [`write_depth_exr`].
pub fn read_depth_exr(path: &Path) -> rgbd::Result<DepthImage> {
    let image = read_all_flat_layers_from_file(path)
        .map_err(|e| rgbd::Error::image(path, e.to_string()))?;
    let layer = image
        .layer_data
        .first()
        .ok_or_else(|| rgbd::Error::invalid(path, "EXR has no layer"))?;
    let channel = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.eq("Z"))
        .or(layer.channel_data.list.first())
        .ok_or_else(|| rgbd::Error::invalid(path, "EXR has no channel"))?;
    let data: Vec<f32> = channel.sample_data.values_as_f32().collect();
    Ok(DepthImage {
        width: layer.size.width() as u32,
        height: layer.size.height() as u32,
        data,
    })
}

/// Writes linear RGB as an f32 EXR (`R`, `G`, `B` channels).
pub fn write_color_exr(path: &Path, width: u32, height: u32, rgb: &[[f32; 3]]) -> rgbd::Result<()> {
    write_vec3_exr(path, width, height, rgb, ["R", "G", "B"], "color")
}

/// Writes unit camera-frame normals (OpenCV axes) as an f32 EXR (`X`, `Y`, `Z`).
pub fn write_normals_exr(
    path: &Path,
    width: u32,
    height: u32,
    normals: &[[f32; 3]],
) -> rgbd::Result<()> {
    write_vec3_exr(path, width, height, normals, ["X", "Y", "Z"], "normal")
}

/// Writes instance ids as a 16-bit grey PNG (0 = nothing; ids above 65535 are an
/// error rather than wrapped).
pub fn write_instance_png(path: &Path, width: u32, height: u32, ids: &[u32]) -> rgbd::Result<()> {
    let raw: Vec<u16> = ids
        .iter()
        .map(|&i| u16::try_from(i))
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            rgbd::Error::invalid(path, "instance id above 65535 does not fit a 16-bit PNG")
        })?;
    let img: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
        image::ImageBuffer::from_raw(width, height, raw).expect("size matches");
    let mut bytes = Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma16(img)
        .write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| rgbd::Error::invalid(path, format!("PNG encoding failed: {e}")))?;
    rgbd::io::atomic_write_bytes(path, bytes.get_ref())
}

fn write_vec3_exr(
    path: &Path,
    width: u32,
    height: u32,
    values: &[[f32; 3]],
    names: [&str; 3],
    layer_name: &str,
) -> rgbd::Result<()> {
    let channel = |k: usize| {
        AnyChannel::new(
            names[k],
            FlatSamples::F32(values.iter().map(|c| c[k]).collect()),
        )
    };
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::named(layer_name),
        ENCODING,
        AnyChannels::sort(SmallVec::from_vec(vec![channel(0), channel(1), channel(2)])),
    );
    write_exr_layer(path, layer)
}

/// Writes linear RGB as an 8-bit sRGB PNG (clamped, sRGB transfer curve).
pub fn write_color_png(path: &Path, width: u32, height: u32, rgb: &[[f32; 3]]) -> rgbd::Result<()> {
    let img = rgbd::ColorImage::from_fn(width, height, |u, v| {
        image::Rgb(crate::integrator::to_srgb8(rgb[(v * width + u) as usize]))
    });
    rgbd::image::write_color(path, &img)
}

/// Writes depth as a NumPy `.npy` array (`<f4`, shape `(height, width)`).
pub fn write_depth_npy(path: &Path, depth: &DepthImage) -> rgbd::Result<()> {
    write_npy(
        path,
        &[depth.height as usize, depth.width as usize],
        &depth.data,
    )
}

/// Writes linear RGB as a NumPy `.npy` array (`<f4`, shape `(height, width, 3)`).
pub fn write_color_npy(path: &Path, width: u32, height: u32, rgb: &[[f32; 3]]) -> rgbd::Result<()> {
    let flat: Vec<f32> = rgb.iter().flatten().copied().collect();
    write_npy(path, &[height as usize, width as usize, 3], &flat)
}

fn write_npy(path: &Path, shape: &[usize], data: &[f32]) -> rgbd::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, ), }}",
        dims.join(", ")
    );
    // Magic (6) + version (2) + header length (2) + header, padded to 64 bytes.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + 4 * data.len());
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    rgbd::io::atomic_write_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_ids_round_trip_and_too_large_ids_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ids.png");
        write_instance_png(&p, 3, 1, &[0, 7, 65535]).unwrap();
        let img = image::open(&p).unwrap().into_luma16();
        assert_eq!(img.as_raw(), &vec![0u16, 7, 65535]);
        assert!(write_instance_png(&p, 1, 1, &[70000]).is_err());
    }

    #[test]
    fn exr_round_trips_exactly_and_npy_has_a_valid_header() {
        let dir = tempfile::tempdir().unwrap();
        let mut depth = DepthImage::zeros(7, 5);
        depth.set(3, 2, 1.234_567_8);
        depth.set(6, 4, 9.5);
        let p = dir.path().join("d.exr");
        write_depth_exr(&p, &depth).unwrap();
        assert_eq!(read_depth_exr(&p).unwrap(), depth);
        let n = dir.path().join("d.npy");
        write_depth_npy(&n, &depth).unwrap();
        let bytes = std::fs::read(&n).unwrap();
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert_eq!(bytes.len(), 10 + header_len + 4 * 35);
        let off = 10 + header_len + 4 * (2 * 7 + 3);
        assert_eq!(
            f32::from_le_bytes(bytes[off..off + 4].try_into().unwrap()),
            1.234_567_8
        );
    }

    #[test]
    fn the_same_exr_image_gives_the_same_bytes() {
        // 640x480 is 80 tiles, compressed in parallel.
        let dir = tempfile::tempdir().unwrap();
        let rgb: Vec<[f32; 3]> = (0..640 * 480)
            .map(|i| {
                let x = (i as f32 * 0.618_034).fract();
                [x, x * x, 1.0 - x]
            })
            .collect();
        let first = dir.path().join("a.exr");
        write_color_exr(&first, 640, 480, &rgb).unwrap();
        let bytes = std::fs::read(&first).unwrap();
        for k in 0..4 {
            let p = dir.path().join(format!("b{k}.exr"));
            write_color_exr(&p, 640, 480, &rgb).unwrap();
            assert!(std::fs::read(&p).unwrap() == bytes, "write {k} differs");
        }
        let meta = MetaData::read_from_file(&first, false).unwrap();
        assert_eq!(meta.headers[0].line_order, LineOrder::Increasing);
    }
}
