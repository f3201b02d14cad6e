//! Image textures: RGBA texels, bilinear lookups with repeat wrapping.
//!
//! Conventions (Mitsuba's `bitmap` on PLY meshes, glTF's): `uv = (0, 0)` is the top-left
//! corner of the image, `u` grows to the right and `v` downwards; texel `(i, j)` is centred
//! at `((i + 0.5) / width, (j + 0.5) / height)`. 8- and 16-bit colour is sRGB-encoded;
//! alpha and float (EXR) images are linear. Lookups filter in linear space. 8-bit
//! images keep their bytes (4 per texel) and are decoded through a 256-entry table at
//! each lookup, which gives the same values as decoding at load time in a quarter of
//! the memory (a 2048x2048 ShapeNet texture: 16 MB instead of 64 MB; on the dataset's
//! scenes texel loads were 5 % of a render, mostly cache misses). OBJ's `vt` has `v`
//! upwards; its loader flips it.

use std::path::Path;
use std::sync::LazyLock;

/// An RGBA image for lookups.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Width in texels (at least 1).
    pub width: u32,
    /// Height in texels (at least 1).
    pub height: u32,
    /// `width * height` texels, row-major from the top row.
    texels: Texels,
    /// Where it came from (file name or a generator's label), for messages.
    pub name: String,
}

/// How a texture stores its texels.
#[derive(Clone, Debug, PartialEq)]
enum Texels {
    /// sRGB-encoded colour bytes and a linear alpha byte.
    Srgb8(Vec<[u8; 4]>),
    /// Linear RGBA (float images, generated environments).
    Linear(Vec<[f32; 4]>),
}

/// The sRGB transfer curve's inverse (IEC 61966-2-1), for one channel in [0, 1].
pub fn srgb_to_linear(s: f32) -> f32 {
    if s <= 0.040_45 {
        s / 12.92
    } else {
        ((s + 0.055) / 1.055).powf(2.4)
    }
}

/// The nearest 8-bit sRGB code of linear `x` (clamped to [0, 1]; IEC 61966-2-1).
pub fn linear_to_srgb8(x: f32) -> u8 {
    let x = x.clamp(0.0, 1.0);
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// [`srgb_to_linear`] of every byte value.
static SRGB8_TO_LINEAR: LazyLock<[f32; 256]> =
    LazyLock::new(|| std::array::from_fn(|b| srgb_to_linear(b as f32 / 255.0)));

/// The linear RGBA of an 8-bit texel (`lut`: [`SRGB8_TO_LINEAR`]).
#[inline]
fn decode(lut: &[f32; 256], t: [u8; 4]) -> [f32; 4] {
    [
        lut[t[0] as usize],
        lut[t[1] as usize],
        lut[t[2] as usize],
        f32::from(t[3]) / 255.0,
    ]
}

/// RGBA bytes that do not make an image of the size given ([`Texture::from_srgb8`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{name}: {bytes} bytes do not make a {width}x{height} RGBA image")]
pub struct TextureSizeError {
    /// The texture's name.
    pub name: String,
    /// How many bytes were given.
    pub bytes: usize,
    /// The width given, pixels.
    pub width: u32,
    /// The height given, pixels.
    pub height: u32,
}

impl Texture {
    /// A texture of one colour.
    pub fn constant(rgba: [f32; 4]) -> Self {
        Texture::linear(1, 1, vec![rgba], "constant")
    }

    /// From linear RGBA texels, row-major from the top row (`width * height` of them;
    /// [`crate::scene::Scene::validate`] checks the count and the values).
    pub fn linear(width: u32, height: u32, texels: Vec<[f32; 4]>, name: &str) -> Self {
        Texture {
            width,
            height,
            texels: Texels::Linear(texels),
            name: name.into(),
        }
    }

    /// Linear RGBA texels stored as 8-bit sRGB colour and 8-bit alpha (each channel
    /// clamped to [0, 1] and rounded to the nearest byte): what an image file of
    /// them would hold.
    pub fn srgb8_from_linear(width: u32, height: u32, texels: &[[f32; 4]], name: &str) -> Self {
        let bytes = texels
            .iter()
            .map(|t| {
                [
                    linear_to_srgb8(t[0]),
                    linear_to_srgb8(t[1]),
                    linear_to_srgb8(t[2]),
                    (t[3].clamp(0.0, 1.0) * 255.0 + 0.5) as u8,
                ]
            })
            .collect();
        Texture {
            width,
            height,
            texels: Texels::Srgb8(bytes),
            name: name.into(),
        }
    }

    /// From 8-bit sRGB RGBA bytes (colour decoded to linear, alpha kept linear).
    pub fn from_srgb8(
        width: u32,
        height: u32,
        rgba: &[u8],
        name: &str,
    ) -> Result<Self, TextureSizeError> {
        if width == 0 || height == 0 || rgba.len() != (width * height * 4) as usize {
            return Err(TextureSizeError {
                name: name.into(),
                bytes: rgba.len(),
                width,
                height,
            });
        }
        let texels = rgba
            .chunks_exact(4)
            .map(|p| [p[0], p[1], p[2], p[3]])
            .collect();
        Ok(Texture {
            width,
            height,
            texels: Texels::Srgb8(texels),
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
            return Ok(Texture::linear(w, h, texels, &name));
        }
        let rgba = img.to_rgba8();
        let (w, h) = rgba.dimensions();
        Texture::from_srgb8(w, h, rgba.as_raw(), &name)
            .map_err(|e| rgbd::Error::invalid(path, e.to_string()))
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
                let v = if use_alpha { p.0[3] } else { p.0[0] };
                [255, 255, 255, if invert { 255 - v } else { v }]
            })
            .collect();
        Ok(Texture {
            width: w,
            height: h,
            texels: Texels::Srgb8(texels),
            name: path.display().to_string(),
        })
    }

    /// Mean RGB (Mitsuba's `mean()`, used to balance sampling).
    pub fn mean_rgb(&self) -> [f32; 3] {
        let mut s = [0.0f64; 3];
        for t in self.texels() {
            for k in 0..3 {
                s[k] += f64::from(t[k]);
            }
        }
        s.map(|x| (x / self.len() as f64) as f32)
    }

    /// The number of texels stored (`width * height` in a valid texture).
    pub fn len(&self) -> usize {
        match &self.texels {
            Texels::Srgb8(t) => t.len(),
            Texels::Linear(t) => t.len(),
        }
    }

    /// Whether no texel is stored (never, in a valid texture).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Texel `i` (row-major from the top row) as linear RGBA.
    pub fn texel(&self, i: usize) -> [f32; 4] {
        match &self.texels {
            Texels::Srgb8(t) => decode(&SRGB8_TO_LINEAR, t[i]),
            Texels::Linear(t) => t[i],
        }
    }

    /// Every texel as linear RGBA, row-major from the top row.
    pub fn texels(&self) -> impl Iterator<Item = [f32; 4]> + '_ {
        (0..self.len()).map(|i| self.texel(i))
    }

    /// Bilinear lookup at `uv`, repeating outside [0, 1).
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 4] {
        let Some(Footprint { at, fx, fy }) = self.footprint(uv) else {
            return self.texel(0);
        };
        let [a, b, c, d] = match &self.texels {
            Texels::Srgb8(t) => {
                let lut = &*SRGB8_TO_LINEAR;
                at.map(|i| decode(lut, t[i]))
            }
            Texels::Linear(t) => at.map(|i| t[i]),
        };
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
        })
    }

    /// Hints the CPU to fetch the texels [`Texture::sample`] reads at `uv` (see
    /// [`crate::prefetch`]).
    #[inline]
    pub fn prefetch(&self, uv: [f32; 2]) {
        if let Some(Footprint { at, .. }) = self.footprint(uv) {
            // The two rows; a row's two texels are almost always one cache line.
            for i in [at[0], at[2]] {
                match &self.texels {
                    Texels::Srgb8(t) => crate::prefetch::prefetch(&t[i]),
                    Texels::Linear(t) => crate::prefetch::prefetch(&t[i]),
                }
            }
        }
    }

    /// The four texels around `uv` and the bilinear weights (None for a non-finite
    /// `uv`).
    #[inline]
    fn footprint(&self, uv: [f32; 2]) -> Option<Footprint> {
        let x = f64::from(uv[0]) * f64::from(self.width) - 0.5;
        let y = f64::from(uv[1]) * f64::from(self.height) - 0.5;
        if !x.is_finite() || !y.is_finite() {
            return None;
        }
        let (x0, y0) = (x.floor(), y.floor());
        // The two columns and rows, wrapped once each (not per texel: the remainder
        // is an integer division).
        let (i0, i1) = wrapped_pair(x0 as i64, self.width);
        let (j0, j1) = wrapped_pair(y0 as i64, self.height);
        let w = self.width as usize;
        Some(Footprint {
            at: [j0 * w + i0, j0 * w + i1, j1 * w + i0, j1 * w + i1],
            fx: (x - x0) as f32,
            fy: (y - y0) as f32,
        })
    }
}

/// The texels of a bilinear lookup (top-left, top-right, bottom-left, bottom-right)
/// and the weights of the right column and bottom row.
struct Footprint {
    at: [usize; 4],
    fx: f32,
    fy: f32,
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
            assert_eq!(linear_to_srgb8(lin), b, "byte {b}");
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
        assert_eq!(t.sample([f32::NAN, 0.5]), t.texel(0));
    }

    #[test]
    fn byte_texels_look_up_the_values_of_their_decoded_floats() {
        let (w, h) = (5u32, 3u32);
        let bytes: Vec<u8> = (0..w * h * 4).map(|i| (i * 37 % 256) as u8).collect();
        let packed = Texture::from_srgb8(w, h, &bytes, "packed").unwrap();
        let decoded: Vec<[f32; 4]> = packed.texels().collect();
        assert_eq!(decoded[1][0], srgb_to_linear(f32::from(bytes[4]) / 255.0));
        assert_eq!(decoded[1][3], f32::from(bytes[7]) / 255.0);
        let floats = Texture::linear(w, h, decoded.clone(), "floats");
        for k in 0..200 {
            let uv = [k as f32 * 0.013_7 - 0.9, k as f32 * 0.029_1 + 0.05];
            assert_eq!(packed.sample(uv), floats.sample(uv), "uv {uv:?}");
        }
        assert_eq!(packed.mean_rgb(), floats.mean_rgb());
        // Encoding the decoded values gives the bytes back.
        assert_eq!(Texture::srgb8_from_linear(w, h, &decoded, "packed"), packed);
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
        assert_eq!(
            Texture::from_srgb8(2, 2, &[0; 4], "x")
                .unwrap_err()
                .to_string(),
            "x: 4 bytes do not make a 2x2 RGBA image"
        );
    }
}
