//! Image textures: linear RGBA texels, bilinear lookups with repeat wrapping.
//!
//! Conventions (Mitsuba's `bitmap` on PLY meshes, glTF's): `uv = (0, 0)` is the top-left
//! corner of the image, `u` grows to the right and `v` downwards; texel `(i, j)` is centred
//! at `((i + 0.5) / width, (j + 0.5) / height)`. 8- and 16-bit colour is sRGB-encoded and
//! decoded to linear once, at load time; alpha and float (EXR) images are linear. OBJ's
//! `vt` has `v` upwards; its loader flips it.

use std::path::Path;

/// Linear RGBA texels, row-major from the top row.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Width in texels (at least 1).
    pub width: u32,
    /// Height in texels (at least 1).
    pub height: u32,
    /// Linear RGBA, `width * height` entries.
    pub texels: Vec<[f32; 4]>,
    /// Where it came from (file name or a generator's label), for messages.
    pub name: String,
}

/// The sRGB transfer curve's inverse (IEC 61966-2-1), for one channel in [0, 1].
pub fn srgb_to_linear(s: f32) -> f32 {
    if s <= 0.040_45 {
        s / 12.92
    } else {
        ((s + 0.055) / 1.055).powf(2.4)
    }
}

impl Texture {
    /// A texture of one colour.
    pub fn constant(rgba: [f32; 4]) -> Self {
        Texture {
            width: 1,
            height: 1,
            texels: vec![rgba],
            name: "constant".into(),
        }
    }

    /// From 8-bit sRGB RGBA bytes (colour decoded to linear, alpha kept linear).
    pub fn from_srgb8(width: u32, height: u32, rgba: &[u8], name: &str) -> Result<Self, String> {
        if width == 0 || height == 0 || rgba.len() != (width * height * 4) as usize {
            return Err(format!(
                "{name}: {} bytes do not make a {width}x{height} RGBA image",
                rgba.len()
            ));
        }
        let lut: Vec<f32> = (0..256u32)
            .map(|b| srgb_to_linear(b as f32 / 255.0))
            .collect();
        let texels = rgba
            .chunks_exact(4)
            .map(|p| {
                [
                    lut[p[0] as usize],
                    lut[p[1] as usize],
                    lut[p[2] as usize],
                    f32::from(p[3]) / 255.0,
                ]
            })
            .collect();
        Ok(Texture {
            width,
            height,
            texels,
            name: name.into(),
        })
    }

    /// Loads an image file (PNG, JPEG, ... through `image`; EXR as linear float).
    /// Greyscale images become grey RGB; images without alpha get alpha 1.
    pub fn load(path: &Path) -> rgbd::Result<Self> {
        let name = path.display().to_string();
        let img = image::open(path).map_err(|e| rgbd::Error::invalid(path, e.to_string()))?;
        let is_float = matches!(
            img,
            image::DynamicImage::ImageRgb32F(_) | image::DynamicImage::ImageRgba32F(_)
        );
        if is_float {
            let f = img.to_rgba32f();
            let (w, h) = f.dimensions();
            let texels: Vec<[f32; 4]> = f.pixels().map(|p| p.0).collect();
            if let Some(i) = texels.iter().position(|t| t.iter().any(|c| !c.is_finite())) {
                return Err(rgbd::Error::invalid(
                    path,
                    format!(
                        "texel ({}, {}) is not finite",
                        i as u32 % w.max(1),
                        i as u32 / w.max(1)
                    ),
                ));
            }
            return Ok(Texture {
                width: w,
                height: h,
                texels,
                name,
            });
        }
        let rgba = img.to_rgba8();
        let (w, h) = rgba.dimensions();
        Texture::from_srgb8(w, h, rgba.as_raw(), &name).map_err(|e| rgbd::Error::invalid(path, e))
    }

    /// Loads a scalar map (an MTL `map_d`, a glTF mask) into the alpha channel: the
    /// image's alpha where it has a non-trivial one, else its grey level, both raw
    /// (not sRGB-decoded); `invert` takes `1 - value` (ShapeNet's alpha maps).
    pub fn load_scalar(path: &Path, invert: bool) -> rgbd::Result<Self> {
        let img = image::open(path).map_err(|e| rgbd::Error::invalid(path, e.to_string()))?;
        let rgba = img.to_rgba8();
        let (w, h) = rgba.dimensions();
        let use_alpha = img.color().has_alpha() && rgba.pixels().any(|p| p.0[3] != 255);
        let texels = rgba
            .pixels()
            .map(|p| {
                let v = f32::from(if use_alpha { p.0[3] } else { p.0[0] }) / 255.0;
                [1.0, 1.0, 1.0, if invert { 1.0 - v } else { v }]
            })
            .collect();
        Ok(Texture {
            width: w,
            height: h,
            texels,
            name: path.display().to_string(),
        })
    }

    /// Mean RGB (Mitsuba's `mean()`, used to balance sampling).
    pub fn mean_rgb(&self) -> [f32; 3] {
        let mut s = [0.0f64; 3];
        for t in &self.texels {
            for k in 0..3 {
                s[k] += f64::from(t[k]);
            }
        }
        s.map(|x| (x / self.texels.len() as f64) as f32)
    }

    /// Bilinear lookup at `uv`, repeating outside [0, 1).
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 4] {
        let x = f64::from(uv[0]) * f64::from(self.width) - 0.5;
        let y = f64::from(uv[1]) * f64::from(self.height) - 0.5;
        if !x.is_finite() || !y.is_finite() {
            return self.texels[0];
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        // The two columns and rows, wrapped once each (not per texel: the remainder
        // is an integer division).
        let (i0, i1) = wrapped_pair(x0 as i64, self.width);
        let (j0, j1) = wrapped_pair(y0 as i64, self.height);
        let w = self.width as usize;
        let (a, b, c, d) = (
            self.texels[j0 * w + i0],
            self.texels[j0 * w + i1],
            self.texels[j1 * w + i0],
            self.texels[j1 * w + i1],
        );
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
        })
    }
}

/// `i` and `i + 1` wrapped into `0..n`.
#[inline]
fn wrapped_pair(i: i64, n: u32) -> (usize, usize) {
    let n = i64::from(n);
    let a = if (0..n).contains(&i) {
        i
    } else {
        i.rem_euclid(n)
    };
    let b = if a + 1 == n { 0 } else { a + 1 };
    (a as usize, b as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_decoding_matches_the_standard_and_round_trips_bytes() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-7);
        // Mid-grey 128/255 is 0.2158605 linear (IEC 61966-2-1).
        assert!((srgb_to_linear(128.0 / 255.0) - 0.215_860_5).abs() < 1e-6);
        for b in 0..=255u8 {
            let lin = srgb_to_linear(f32::from(b) / 255.0);
            assert_eq!(crate::integrator::to_srgb8([lin; 3])[0], b, "byte {b}");
        }
    }

    #[test]
    fn bilinear_lookup_interpolates_between_texel_centres_and_repeats() {
        // 2x1: black | white (alpha 0 | 1).
        let t = Texture::from_srgb8(2, 1, &[0, 0, 0, 0, 255, 255, 255, 255], "t").unwrap();
        // Texel centres.
        assert_eq!(t.sample([0.25, 0.5]), [0.0, 0.0, 0.0, 0.0]);
        assert_eq!(t.sample([0.75, 0.5])[0], 1.0);
        // Half-way between them.
        assert!((t.sample([0.5, 0.5])[0] - 0.5).abs() < 1e-6);
        // At u = 0 the left texel blends with the right one across the seam (repeat).
        assert!((t.sample([0.0, 0.5])[3] - 0.5).abs() < 1e-6);
        assert_eq!(t.sample([1.25, 3.5]), t.sample([0.25, 0.5]));
        assert_eq!(t.sample([f32::NAN, 0.5]), t.texels[0]);
    }

    #[test]
    fn bad_texture_files_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("broken.png");
        std::fs::write(&p, b"not a png").unwrap();
        let e = Texture::load(&p).unwrap_err().to_string();
        assert!(e.contains("broken.png"), "{e}");
        let missing = dir.path().join("missing.png");
        assert!(
            Texture::load(&missing)
                .unwrap_err()
                .to_string()
                .contains("missing.png")
        );
        assert!(Texture::from_srgb8(2, 2, &[0; 4], "x").is_err());
    }
}
