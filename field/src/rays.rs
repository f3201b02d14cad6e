//! Keyframe pixels as rays in the camera frame (OpenCV axes, `rgbd`'s pixel convention:
//! integer pixel coordinates are pixel centres, as `Intrinsics::backproject`).
//!
//! A ray's direction has unit z, `((u - cx) / fx, (v - cy) / fy, 1)`, so a sample at `z`
//! along it lies at z-depth `z`: sample depths and measured depths are the same quantity.
//! Co-SLAM's OpenGL rays `(x, -y, -1)` are the same rays in its flipped camera frame.

use rand::Rng;
use rgbd::RgbdFrame;

/// One keyframe's pixels, ready to be sampled.
pub struct KeyframePixels {
    /// Colour per pixel in [0, 1], row-major.
    color: Vec<[f32; 3]>,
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

impl KeyframePixels {
    /// The pixels of `frame` at least `edge_px` away from every border (Co-SLAM ignores 20).
    pub fn new(frame: &RgbdFrame, edge_px: u32) -> Self {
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
        KeyframePixels {
            color,
            depth: frame.depth.data.clone(),
            direction,
            candidates,
        }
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
        };
        if self.candidates.is_empty() {
            return out;
        }
        for _ in 0..n {
            let p = self.candidates[rng.random_range(0..self.candidates.len())] as usize;
            out.direction.extend(self.direction[p]);
            out.color.extend(self.color[p]);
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
}
