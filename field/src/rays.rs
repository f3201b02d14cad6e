//! Keyframe pixels as rays in the camera frame (OpenCV axes, `rgbd`'s pixel convention:
//! integer pixel coordinates are pixel centres, as `Intrinsics::backproject`).
//!
//! A ray's direction has unit z, `((u - cx) / fx, (v - cy) / fy, 1)`, so a sample at `z`
//! along it lies at z-depth `z`: sample depths and measured depths are the same quantity.
//! Co-SLAM's OpenGL rays `(x, -y, -1)` are the same rays in its flipped camera frame.
//!
//! Each pixel carries a colour weight (1 or 0) that multiplies its colour loss: with
//! [`ColorMask::edge_px`] > 0, pixels that close to a depth discontinuity or to a pixel
//! without depth get 0. There colour and depth disagree on real sensors: colour bleeds
//! across occluding contours, the colour camera sees round the edge from a few
//! centimetres away, and depth edges carry flying pixels. A keyframe whose colour is
//! almost all clipped (at 255) or black has weight 0 everywhere and is refined on depth
//! alone ([`KeyframePixels::color_note`] says so).

use rand::Rng;
use rgbd::RgbdFrame;

/// Which pixels' colour the losses may use.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ColorMask {
    /// Drop colour within this many pixels of a depth discontinuity (a jump of more than
    /// 5 cm and 3 % of the depth) or of a pixel without depth; 0 keeps every pixel.
    pub edge_px: u32,
}

impl ColorMask {
    /// The edge band of colour that the dataset did not store on the depth grid.
    pub const UNREGISTERED_EDGE_PX: u32 = 4;

    /// The mask for colour stored as `registration` says. Colour stored registered at
    /// the depth's size (ICL-NUIM, TUM, Redwood, the simple layout) keeps every pixel: its
    /// edges are the depth's, and dropping them only removes information (on ICL-NUIM the
    /// band costs 0.15 cm of the chained-ICP translation median, reports/pose-refinement/).
    /// Colour resampled or reprojected from another camera (ScanNet, 7-Scenes with the
    /// registry's `color_camera`) still disagrees with depth near its edges, so it is
    /// dropped within [`ColorMask::UNREGISTERED_EDGE_PX`] of them. A registry entry of
    /// unregistered colour without a `color_camera` (7-Scenes as stored) is read as
    /// registered and gets no band: declare its `color_camera`
    /// (`bench datasets calibrate-color`) or pass `--color-edge-px`.
    pub fn for_registration(registration: &rgbd::sequence::ColorRegistration) -> Self {
        let edge_px = match registration {
            rgbd::sequence::ColorRegistration::SameSize => 0,
            rgbd::sequence::ColorRegistration::ResampleToDepth
            | rgbd::sequence::ColorRegistration::Reproject(_) => Self::UNREGISTERED_EDGE_PX,
        };
        ColorMask { edge_px }
    }
}

/// Below this fraction of pixels with usable colour (neither clipped nor black) a
/// keyframe's colour is not used at all.
pub const MIN_USABLE_COLOR_FRACTION: f64 = 0.05;

/// One keyframe's pixels, ready to be sampled.
pub struct KeyframePixels {
    /// Colour per pixel in [0, 1], row-major.
    color: Vec<[f32; 3]>,
    /// Colour-loss weight per pixel (1 or 0).
    color_weight: Vec<f32>,
    /// Why the keyframe's colour is not used, if it is not.
    color_note: Option<String>,
    /// z-depth per pixel, metres (0 = invalid).
    depth: Vec<f32>,
    /// Camera-frame direction per pixel (unit z).
    direction: Vec<[f32; 3]>,
    /// Pixels that may be sampled: inside the border margin.
    candidates: Vec<u32>,
}

/// A set of rays with their observations, host side.
#[derive(Clone, Debug, Default)]
pub struct RaySet {
    /// Camera-frame directions, `[n, 3]` row-major.
    pub direction: Vec<f32>,
    /// Observed colour, `[n, 3]` row-major, [0, 1].
    pub color: Vec<f32>,
    /// Observed z-depth per ray, metres (0 = none).
    pub depth_m: Vec<f32>,
    /// Colour-loss weight per ray (1 or 0).
    pub color_weight: Vec<f32>,
}

impl RaySet {
    /// Number of rays.
    pub fn len(&self) -> usize {
        self.depth_m.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.depth_m.is_empty()
    }
}

/// Per pixel, true within `radius` pixels (Chebyshev distance) of a depth discontinuity
/// or of a pixel without valid depth.
fn near_depth_edges(depth: &rgbd::DepthImage, radius: u32) -> Vec<bool> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let valid = |d: f32| rgbd::image::is_valid_depth(d);
    let mut seed = vec![false; w * h];
    for v in 0..h {
        for u in 0..w {
            let d = depth.data[v * w + u];
            if !valid(d) {
                seed[v * w + u] = true;
                continue;
            }
            for (du, dv) in [(1usize, 0usize), (0, 1)] {
                let (a, b) = (u + du, v + dv);
                if a >= w || b >= h {
                    continue;
                }
                let n = depth.data[b * w + a];
                if valid(n) && (n - d).abs() > 0.05f32.max(0.03 * d.min(n)) {
                    seed[v * w + u] = true;
                    seed[b * w + a] = true;
                }
            }
        }
    }
    // Dilate by `radius` with a square structuring element (Chebyshev distance). The u8
    // distance transform saturates (at 255, or w + h on small images, where no pixel is
    // a seed), so an image without seeds is answered here and radii are capped at 254.
    if !seed.contains(&true) {
        return seed;
    }
    let seeds = image::GrayImage::from_fn(w as u32, h as u32, |u, v| {
        image::Luma([if seed[v as usize * w + u as usize] {
            255
        } else {
            0
        }])
    });
    let k = radius.min(254) as u8;
    imageproc::morphology::dilate(&seeds, imageproc::distance_transform::Norm::LInf, k)
        .into_raw()
        .into_iter()
        .map(|p| p > 0)
        .collect()
}

impl KeyframePixels {
    /// The pixels of `frame` at least `edge_px` away from every border (Co-SLAM ignores
    /// 20), every colour used.
    pub fn new(frame: &RgbdFrame, edge_px: u32) -> Self {
        Self::with_color_mask(frame, edge_px, &ColorMask::default())
    }

    /// As [`KeyframePixels::new`], with colour weights from `mask`.
    pub fn with_color_mask(frame: &RgbdFrame, edge_px: u32, mask: &ColorMask) -> Self {
        let (w, h) = (frame.depth.width, frame.depth.height);
        let k = &frame.intrinsics;
        let mut color = Vec::with_capacity((w * h) as usize);
        let mut direction = Vec::with_capacity((w * h) as usize);
        let mut candidates = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let c = frame.color.get_pixel(u, v).0;
                color.push(c.map(|x| f32::from(x) / 255.0));
                direction.push([
                    ((f64::from(u) - k.cx) / k.fx) as f32,
                    ((f64::from(v) - k.cy) / k.fy) as f32,
                    1.0,
                ]);
                if u >= edge_px && v >= edge_px && u + edge_px < w && v + edge_px < h {
                    candidates.push(v * w + u);
                }
            }
        }
        let usable = frame
            .color
            .pixels()
            .filter(|p| p.0.iter().all(|c| *c < 255) && p.0.iter().any(|c| *c > 5))
            .count();
        let usable_fraction = usable as f64 / (w as f64 * h as f64).max(1.0);
        let (color_weight, color_note) = if usable_fraction < MIN_USABLE_COLOR_FRACTION {
            (
                vec![0.0; color.len()],
                Some(format!(
                    "{:.1} % of its pixels have usable colour (neither clipped at 255 nor black): refined on depth alone",
                    100.0 * usable_fraction
                )),
            )
        } else if mask.edge_px > 0 {
            let near = near_depth_edges(&frame.depth, mask.edge_px);
            (
                near.iter().map(|n| if *n { 0.0 } else { 1.0 }).collect(),
                None,
            )
        } else {
            (vec![1.0; color.len()], None)
        };
        KeyframePixels {
            color,
            color_weight,
            color_note,
            depth: frame.depth.data.clone(),
            direction,
            candidates,
        }
    }

    /// Why this keyframe's colour is not used, if it is not.
    pub fn color_note(&self) -> Option<&str> {
        self.color_note.as_deref()
    }

    /// Fraction of the candidate pixels whose colour the losses use.
    pub fn color_fraction(&self) -> f64 {
        let used = self
            .candidates
            .iter()
            .filter(|&&p| self.color_weight[p as usize] > 0.0)
            .count();
        used as f64 / self.candidates.len().max(1) as f64
    }

    /// Fraction of the candidate pixels with valid depth.
    pub fn depth_fraction(&self) -> f64 {
        let valid = self
            .candidates
            .iter()
            .filter(|&&p| rgbd::image::is_valid_depth(self.depth[p as usize]))
            .count();
        valid as f64 / self.candidates.len().max(1) as f64
    }

    /// Pixels available for sampling.
    pub fn candidate_count(&self) -> usize {
        self.candidates.len()
    }

    /// `n` rays drawn uniformly (with replacement) from the candidate pixels.
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> RaySet {
        let mut out = RaySet {
            direction: Vec::with_capacity(3 * n),
            color: Vec::with_capacity(3 * n),
            depth_m: Vec::with_capacity(n),
            color_weight: Vec::with_capacity(n),
        };
        if self.candidates.is_empty() {
            return out;
        }
        for _ in 0..n {
            let p = self.candidates[rng.random_range(0..self.candidates.len())] as usize;
            out.direction.extend(self.direction[p]);
            out.color.extend(self.color[p]);
            out.color_weight.push(self.color_weight[p]);
            let d = self.depth[p];
            out.depth_m.push(if rgbd::image::is_valid_depth(d) {
                d
            } else {
                0.0
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rgbd::{DepthImage, Intrinsics};

    #[test]
    fn rays_back_project_to_the_pixels_points_and_respect_the_margin() {
        let k = Intrinsics {
            fx: 50.0,
            fy: 60.0,
            cx: 9.5,
            cy: 7.0,
            width: 20,
            height: 16,
        };
        let mut depth = DepthImage::zeros(20, 16);
        for v in 0..16 {
            for u in 0..20 {
                depth.set(u, v, 1.0 + 0.01 * (u + v) as f32);
            }
        }
        let frame = RgbdFrame {
            id: "0".into(),
            timestamp: None,
            color: rgbd::ColorImage::from_fn(20, 16, |u, v| image::Rgb([u as u8, v as u8, 255])),
            depth,
            intrinsics: k,
            world_from_camera: None,
        };
        let px = KeyframePixels::new(&frame, 3);
        assert_eq!(px.candidate_count(), 14 * 10);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let rays = px.sample(200, &mut rng);
        for r in 0..rays.len() {
            let d = &rays.direction[3 * r..3 * r + 3];
            let (u, v) = (rays.color[3 * r] * 255.0, rays.color[3 * r + 1] * 255.0);
            assert!((3.0..17.0).contains(&u) && (3.0..13.0).contains(&v));
            // direction * depth is the back-projected point of that pixel.
            let z = rays.depth_m[r];
            let p = k.backproject(f64::from(u.round()), f64::from(v.round()), f64::from(z));
            assert!((f64::from(d[0] * z) - p.x).abs() < 1e-5);
            assert!((f64::from(d[1] * z) - p.y).abs() < 1e-5);
            assert!((d[2] - 1.0).abs() < 1e-12);
        }
    }

    /// Colour stored registered keeps its edges; colour resampled or reprojected from
    /// another camera loses the band.
    #[test]
    fn the_colour_mask_follows_how_the_colour_was_stored() {
        use rgbd::sequence::ColorRegistration;
        let camera = rgbd::ColorCamera {
            fx: 528.0,
            fy: 528.0,
            cx: 319.0,
            cy: 239.0,
            color_from_depth_translation_m: [-0.02, 0.0, 0.0],
        };
        assert_eq!(
            ColorMask::for_registration(&ColorRegistration::SameSize).edge_px,
            0
        );
        for stored in [
            ColorRegistration::ResampleToDepth,
            ColorRegistration::Reproject(camera),
        ] {
            let mask = ColorMask::for_registration(&stored);
            assert_eq!(mask.edge_px, ColorMask::UNREGISTERED_EDGE_PX, "{stored:?}");
            assert!(mask.edge_px > 0);
        }
    }

    /// A depth step down the middle (2 m left, 3 m right) and one hole: with a 2 px
    /// mask the pixels within 2 columns of the step and 2 px of the hole lose colour,
    /// all others keep it; without the mask every pixel keeps it.
    #[test]
    fn the_colour_mask_drops_pixels_near_depth_edges_and_holes() {
        let k = Intrinsics {
            fx: 20.0,
            fy: 20.0,
            cx: 9.5,
            cy: 7.5,
            width: 20,
            height: 16,
        };
        let mut depth = DepthImage::zeros(20, 16);
        for v in 0..16 {
            for u in 0..20 {
                depth.set(u, v, if u < 10 { 2.0 } else { 3.0 });
            }
        }
        depth.set(15, 12, 0.0);
        let frame = RgbdFrame {
            id: "0".into(),
            timestamp: None,
            color: rgbd::ColorImage::from_fn(20, 16, |_, _| image::Rgb([100, 120, 140])),
            depth,
            intrinsics: k,
            world_from_camera: None,
        };
        let all = KeyframePixels::with_color_mask(&frame, 0, &ColorMask { edge_px: 0 });
        assert!(all.color_weight.iter().all(|w| *w == 1.0));
        let masked = KeyframePixels::with_color_mask(&frame, 0, &ColorMask { edge_px: 2 });
        for v in 0..16u32 {
            for u in 0..20u32 {
                let near_step = (7..=12).contains(&u);
                let near_hole = u.abs_diff(15) <= 2 && v.abs_diff(12) <= 2;
                let w = masked.color_weight[(v * 20 + u) as usize];
                assert_eq!(
                    w == 0.0,
                    near_step || near_hole,
                    "pixel ({u}, {v}): weight {w}"
                );
            }
        }
        assert!(masked.color_note().is_none());
        // 6 masked columns of 16 rows and the 5 x 5 square round the hole.
        let expected = (320.0 - 6.0 * 16.0 - 25.0) / 320.0;
        assert!((masked.color_fraction() - expected).abs() < 1e-12);
        // Rays carry their pixel's weight.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let rays = masked.sample(500, &mut rng);
        assert!(rays.color_weight.contains(&0.0) && rays.color_weight.contains(&1.0));
        // A clipped (all-white) keyframe keeps its depth but no colour, and says why.
        let mut white = frame.clone();
        white.color = rgbd::ColorImage::from_fn(20, 16, |_, _| image::Rgb([255, 255, 255]));
        let px = KeyframePixels::with_color_mask(&white, 0, &ColorMask { edge_px: 0 });
        assert_eq!(px.color_fraction(), 0.0);
        assert!(px.color_note().unwrap().contains("usable colour"));
        assert!(px.depth_fraction() > 0.99);
    }
}
