//! Colour cameras that are not the depth camera: registering colour onto the depth grid,
//! and estimating the colour camera from the images when a dataset does not give it.
//!
//! Some sensors store colour as the colour camera saw it, not registered to depth:
//! 7-Scenes (Kinect v1) is the known case, whose colour camera has a focal length about
//! 0.90 of the depth camera's and sits a centimetre or two beside it. Every consumer of an
//! [`RgbdFrame`] assumes that colour pixel `(u, v)` shows the point that depth pixel
//! `(u, v)` measured, so such colour is resampled at load time:
//!
//! - a depth pixel `(u, v)` with depth `z` back-projects to `p_depth` (depth intrinsics);
//! - `p_color = p_depth + color_from_depth_translation_m` (the two cameras are taken as
//!   parallel: their rotation is the identity);
//! - the colour camera's intrinsics project `p_color` into the stored colour image, which
//!   is sampled bilinearly (clamped at its borders).
//!
//! Pixels without valid depth use the frame's median depth for the parallax (a few
//! pixels at most for centimetre baselines).
//!
//! [`estimate`] fits such a camera from the images alone: it aligns the occluding depth
//! edges of a few frames with the colour image's edges (Canny), scoring a candidate by
//! the mean distance in pixels from each projected depth edge to the nearest colour edge
//! (clamped at [`EDGE_DISTANCE_CAP_PX`]), by a coarse grid and then a pattern search.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::frame::RgbdFrame;
use crate::image::{ColorImage, DepthImage, is_valid_depth};
use crate::intrinsics::{CameraError, Intrinsics};

/// Distances to the nearest colour edge are clamped here when scoring, pixels.
pub const EDGE_DISTANCE_CAP_PX: f32 = 10.0;

/// A colour camera beside the depth camera: its intrinsics in the stored colour image's
/// pixels and its position relative to the depth camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorCamera {
    /// Focal length along x, colour pixels.
    pub fx: f64,
    /// Focal length along y, colour pixels.
    pub fy: f64,
    /// Principal point x, colour pixels.
    pub cx: f64,
    /// Principal point y, colour pixels.
    pub cy: f64,
    /// `p_color = p_depth + t`, metres, depth-camera axes (the cameras are parallel).
    #[serde(default)]
    pub color_from_depth_translation_m: [f64; 3],
}

impl ColorCamera {
    /// The camera that is the depth camera itself (colour already registered).
    pub fn same_as(depth: &Intrinsics) -> Self {
        ColorCamera {
            fx: depth.fx,
            fy: depth.fy,
            cx: depth.cx,
            cy: depth.cy,
            color_from_depth_translation_m: [0.0; 3],
        }
    }

    /// Checks that the numbers describe a camera.
    pub fn validate(&self) -> Result<(), CameraError> {
        let all = [self.fx, self.fy, self.cx, self.cy]
            .into_iter()
            .chain(self.color_from_depth_translation_m);
        if all.clone().any(|v| !v.is_finite()) {
            return Err(CameraError::ColorNotFinite);
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::ColorFocalLength {
                fx: self.fx,
                fy: self.fy,
            });
        }
        Ok(())
    }

    /// Where depth pixel `(u, v)` at depth `z_m` lands in the colour image.
    #[inline]
    pub fn project_depth_pixel(&self, depth: &Intrinsics, u: f64, v: f64, z_m: f64) -> (f64, f64) {
        let t = &self.color_from_depth_translation_m;
        let x = (u - depth.cx) * z_m / depth.fx + t[0];
        let y = (v - depth.cy) * z_m / depth.fy + t[1];
        let z = z_m + t[2];
        (self.fx * x / z + self.cx, self.fy * y / z + self.cy)
    }
}

/// The median of the valid depths (2 m when there are none).
fn median_depth(depth: &DepthImage) -> f64 {
    let mut valid: Vec<f32> = depth
        .data
        .iter()
        .copied()
        .filter(|d| is_valid_depth(*d))
        .collect();
    if valid.is_empty() {
        return 2.0;
    }
    let mid = valid.len() / 2;
    let (_, m, _) = valid.select_nth_unstable_by(mid, f32::total_cmp);
    f64::from(*m)
}

/// Bilinear sample of `image` at continuous pixel coordinates, clamped to its borders.
fn bilinear(image: &ColorImage, x: f64, y: f64) -> [u8; 3] {
    let (w, h) = image.dimensions();
    let x = x.clamp(0.0, f64::from(w - 1));
    let y = y.clamp(0.0, f64::from(h - 1));
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - f64::from(x0), y - f64::from(y0));
    let p = |u: u32, v: u32| image.get_pixel(u, v).0.map(f64::from);
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    std::array::from_fn(|k| {
        let top = a[k] + (b[k] - a[k]) * fx;
        let bottom = c[k] + (d[k] - c[k]) * fx;
        (top + (bottom - top) * fy).round().clamp(0.0, 255.0) as u8
    })
}

/// Colour resampled onto the depth grid: pixel `(u, v)` of the result shows what the
/// colour camera saw of depth pixel `(u, v)`'s point.
pub fn register_to_depth(
    color: &ColorImage,
    depth: &DepthImage,
    depth_intrinsics: &Intrinsics,
    camera: &ColorCamera,
) -> ColorImage {
    let fallback = median_depth(depth);
    let (w, h) = (depth.width, depth.height);
    let rows: Vec<Vec<u8>> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut row = Vec::with_capacity(3 * w as usize);
            for u in 0..w {
                let d = depth.get(u, v);
                let z = if is_valid_depth(d) {
                    f64::from(d)
                } else {
                    fallback
                };
                let (x, y) =
                    camera.project_depth_pixel(depth_intrinsics, f64::from(u), f64::from(v), z);
                row.extend(bilinear(color, x, y));
            }
            row
        })
        .collect();
    ColorImage::from_raw(w, h, rows.concat()).expect("one RGB triple per depth pixel")
}

/// An occluding depth edge: a pixel on the near side of a depth jump.
#[derive(Clone, Copy, Debug)]
struct EdgePoint {
    u: f64,
    v: f64,
    z_m: f64,
}

/// Depth pixels (at least `margin` from the border) whose 4-neighbour is farther by more
/// than 10 cm and 4 % of the depth: the near side of an occluding contour, where the
/// colour image has an edge too.
fn depth_edges(depth: &DepthImage, margin: u32) -> Vec<EdgePoint> {
    let (w, h) = (depth.width, depth.height);
    let mut out = Vec::new();
    if w <= 2 * margin + 1 || h <= 2 * margin + 1 {
        return out;
    }
    for v in margin..h - margin {
        for u in margin..w - margin {
            let d = depth.get(u, v);
            if !is_valid_depth(d) {
                continue;
            }
            let jump = [(u - 1, v), (u + 1, v), (u, v - 1), (u, v + 1)]
                .into_iter()
                .any(|(a, b)| {
                    let n = depth.get(a, b);
                    is_valid_depth(n) && n - d > 0.1f32.max(0.04 * d)
                });
            if jump {
                out.push(EdgePoint {
                    u: f64::from(u),
                    v: f64::from(v),
                    z_m: f64::from(d),
                });
            }
        }
    }
    out
}

/// Per colour pixel, the distance to the nearest Canny edge in pixels, clamped at
/// [`EDGE_DISTANCE_CAP_PX`].
struct EdgeDistance {
    width: u32,
    height: u32,
    values: Vec<f32>,
}

impl EdgeDistance {
    /// The (clamped) distance at `(x, y)`, bilinear between pixel centres so that the
    /// score changes smoothly with the camera; the cap outside the image.
    fn at(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        if !(x >= 0.0 && y >= 0.0 && x <= w - 1.0 && y <= h - 1.0) {
            return f64::from(EDGE_DISTANCE_CAP_PX);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (x1, y1) = ((x0 + 1.0).min(w - 1.0), (y0 + 1.0).min(h - 1.0));
        let (fx, fy) = (x - x0, y - y0);
        let v =
            |a: f64, b: f64| f64::from(self.values[b as usize * self.width as usize + a as usize]);
        let top = v(x0, y0) + (v(x1, y0) - v(x0, y0)) * fx;
        let bottom = v(x0, y1) + (v(x1, y1) - v(x0, y1)) * fx;
        top + (bottom - top) * fy
    }
}

fn edge_distance(color: &ColorImage) -> EdgeDistance {
    let gray = image::DynamicImage::ImageRgb8(color.clone()).to_luma8();
    let edges = imageproc::edges::canny(&gray, 30.0, 90.0);
    let dist2 = imageproc::distance_transform::euclidean_squared_distance_transform(&edges);
    let cap = EDGE_DISTANCE_CAP_PX;
    let values = dist2
        .pixels()
        .map(|p| (p.0[0].sqrt() as f32).min(cap))
        .collect();
    EdgeDistance {
        width: color.width(),
        height: color.height(),
        values,
    }
}

/// What [`estimate`] found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ColorCameraFit {
    /// The fitted colour camera.
    pub camera: ColorCamera,
    /// Mean distance from the projected depth edges to the nearest colour edge under the
    /// fitted camera, pixels (clamped at [`EDGE_DISTANCE_CAP_PX`]).
    pub score_px: f64,
    /// The same under the assumption that colour is already registered.
    pub registered_score_px: f64,
    /// Depth-edge pixels scored.
    pub edge_pixels: usize,
    /// Frames used.
    pub frames: usize,
}

impl ColorCameraFit {
    /// True when the fit moves colour by more than `px` pixels somewhere in the image
    /// and scores better than the registered assumption by 20 % or more: the colour is
    /// then not registered to depth.
    pub fn is_misregistered(&self, depth: &Intrinsics, px: f64) -> bool {
        let same = ColorCamera::same_as(depth);
        let z = 2.0;
        let corners = [
            (0.0, 0.0),
            (f64::from(depth.width - 1), 0.0),
            (0.0, f64::from(depth.height - 1)),
            (f64::from(depth.width - 1), f64::from(depth.height - 1)),
        ];
        let moved = corners.iter().any(|&(u, v)| {
            let (a, b) = self.camera.project_depth_pixel(depth, u, v, z);
            let (c, d) = same.project_depth_pixel(depth, u, v, z);
            (a - c).hypot(b - d) > px
        });
        moved && self.score_px < 0.8 * self.registered_score_px
    }
}

/// The search's parameters: a scale of the depth focal lengths, principal-point
/// offsets and a sideways baseline.
#[derive(Clone, Copy, Debug)]
struct Params {
    scale: f64,
    dcx: f64,
    dcy: f64,
    tx: f64,
}

impl Params {
    fn camera(&self, depth: &Intrinsics, base_scale: f64) -> ColorCamera {
        let s = base_scale * self.scale;
        ColorCamera {
            fx: depth.fx * s,
            fy: depth.fy * s,
            cx: (depth.cx + 0.5) * base_scale - 0.5 + self.dcx,
            cy: (depth.cy + 0.5) * base_scale - 0.5 + self.dcy,
            color_from_depth_translation_m: [self.tx, 0.0, 0.0],
        }
    }
}

/// Fits the colour camera of `frames` (colour as stored, depth with its intrinsics) by
/// aligning depth edges with colour edges. `None` when the frames have fewer than 200
/// occluding depth-edge pixels in all (nothing to align).
pub fn estimate(frames: &[RgbdFrame]) -> Option<ColorCameraFit> {
    let first = frames.first()?;
    let depth_k = first.intrinsics;
    let base_scale = f64::from(first.color.width()) / f64::from(first.depth.width);
    // Edge points (at most 4000 per frame, evenly strided) and distance maps.
    let prepared: Vec<(Vec<EdgePoint>, EdgeDistance)> = frames
        .par_iter()
        .map(|f| {
            let edges = depth_edges(&f.depth, 20);
            let stride = edges.len().div_ceil(4000).max(1);
            let edges = edges.into_iter().step_by(stride).collect();
            (edges, edge_distance(&f.color))
        })
        .collect();
    let edge_pixels: usize = prepared.iter().map(|(e, _)| e.len()).sum();
    if edge_pixels < 200 {
        return None;
    }
    let score = |p: &Params| -> f64 {
        let cam = p.camera(&depth_k, base_scale);
        let total: f64 = prepared
            .iter()
            .map(|(edges, dist)| {
                edges
                    .iter()
                    .map(|e| {
                        let (x, y) = cam.project_depth_pixel(&depth_k, e.u, e.v, e.z_m);
                        dist.at(x, y)
                    })
                    .sum::<f64>()
            })
            .sum();
        total / edge_pixels as f64
    };
    let registered = Params {
        scale: 1.0,
        dcx: 0.0,
        dcy: 0.0,
        tx: 0.0,
    };
    // Coarse grid: focal scale 0.80-1.20, offsets +-24 px, baseline +-4 cm.
    let mut grid = Vec::new();
    for si in 0..=20 {
        for xi in -6..=6 {
            for yi in -6..=6 {
                for ti in -2..=2 {
                    grid.push(Params {
                        scale: 0.8 + 0.02 * f64::from(si),
                        dcx: 4.0 * f64::from(xi),
                        dcy: 4.0 * f64::from(yi),
                        tx: 0.02 * f64::from(ti),
                    });
                }
            }
        }
    }
    let scored: Vec<(f64, usize)> = grid
        .par_iter()
        .enumerate()
        .map(|(i, p)| (score(p), i))
        .collect();
    // Ties resolve to the earliest grid point, so the result does not depend on threads.
    let (mut best_score, best_i) = scored
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))?;
    let mut best = grid[best_i];
    // Pattern search: halve the steps until they are below a tenth of a pixel.
    let mut steps = [0.01, 2.0, 2.0, 0.01];
    for _ in 0..6 {
        loop {
            let mut improved = false;
            for (axis, step) in steps.iter().enumerate() {
                for sign in [-1.0, 1.0] {
                    let mut p = best;
                    let delta = sign * step;
                    match axis {
                        0 => p.scale += delta,
                        1 => p.dcx += delta,
                        2 => p.dcy += delta,
                        _ => p.tx += delta,
                    }
                    let s = score(&p);
                    if s < best_score - 1e-9 {
                        best_score = s;
                        best = p;
                        improved = true;
                    }
                }
            }
            if !improved {
                break;
            }
        }
        for s in &mut steps {
            *s *= 0.5;
        }
    }
    Some(ColorCameraFit {
        camera: best.camera(&depth_k, base_scale),
        score_px: best_score,
        registered_score_px: score(&registered),
        edge_pixels,
        frames: frames.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;
    use crate::synthetic::{room_pose, room_view};
    use nalgebra::Vector3;

    /// A 7-Scenes-like colour camera: focal 0.9 of the depth camera's, principal point
    /// moved by (-3, 2) px, 2 cm to the side.
    fn kinect_like(depth: &Intrinsics) -> ColorCamera {
        ColorCamera {
            fx: 0.9 * depth.fx,
            fy: 0.9 * depth.fy,
            cx: depth.cx - 3.0,
            cy: depth.cy + 2.0,
            color_from_depth_translation_m: [-0.02, 0.0, 0.0],
        }
    }

    /// Depth from the depth camera, colour as the colour camera saw it.
    fn misregistered_frame(index: usize, depth_k: &Intrinsics, cam: &ColorCamera) -> RgbdFrame {
        let pose = room_pose(index, 9.0);
        let mut frame = room_view(&pose, depth_k);
        let color_k = Intrinsics {
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            ..*depth_k
        };
        // world_from_color = world_from_depth * depth_from_color; the colour camera's
        // centre is at -t in depth axes.
        let t = cam.color_from_depth_translation_m;
        let depth_from_color = Pose::from_parts(
            nalgebra::UnitQuaternion::identity(),
            Vector3::new(-t[0], -t[1], -t[2]),
        );
        frame.color = room_view(&Pose(pose.0 * depth_from_color.0), &color_k).color;
        frame
    }

    fn mean_abs_difference(a: &ColorImage, b: &ColorImage, margin: u32) -> f64 {
        let (w, h) = a.dimensions();
        let mut total = 0.0;
        let mut n = 0.0;
        for v in margin..h - margin {
            for u in margin..w - margin {
                let (p, q) = (a.get_pixel(u, v).0, b.get_pixel(u, v).0);
                for k in 0..3 {
                    total += (f64::from(p[k]) - f64::from(q[k])).abs();
                }
                n += 3.0;
            }
        }
        total / n
    }

    #[test]
    fn registration_recovers_the_depth_cameras_colour() {
        let depth_k = Intrinsics::PRIMESENSE_640X480.resized(320, 240);
        let cam = kinect_like(&depth_k);
        let frame = misregistered_frame(3, &depth_k, &cam);
        let truth = room_view(&frame.world_from_camera.unwrap(), &depth_k).color;
        let stored = mean_abs_difference(&frame.color, &truth, 10);
        let registered = register_to_depth(&frame.color, &frame.depth, &depth_k, &cam);
        let fixed = mean_abs_difference(&registered, &truth, 10);
        // The stored colour is far off (the texture is moved by up to 20 px); the
        // registered colour differs only by resampling and at occlusion edges.
        assert!(stored > 25.0, "stored colour already close: {stored}");
        assert!(
            fixed < 0.2 * stored,
            "registered {fixed} vs stored {stored}"
        );
        // The identity camera changes nothing.
        let same = register_to_depth(
            &truth,
            &frame.depth,
            &depth_k,
            &ColorCamera::same_as(&depth_k),
        );
        assert_eq!(same, truth);
    }

    #[test]
    fn the_estimate_finds_a_known_colour_camera_and_no_offset_on_registered_colour() {
        let depth_k = Intrinsics::PRIMESENSE_640X480.resized(320, 240);
        let cam = kinect_like(&depth_k);
        let frames: Vec<RgbdFrame> = (0..4)
            .map(|i| misregistered_frame(3 * i, &depth_k, &cam))
            .collect();
        let fit = estimate(&frames).expect("the room has occluding edges");
        assert!(fit.is_misregistered(&depth_k, 2.0), "{fit:?}");
        // Where the fit sends pixels matters, not its parameters one by one: a baseline
        // trades against the principal point, and the room's edges lie 1.5-4 m away, so
        // within 1.5 px of the truth everywhere at the depths the frames have.
        for (u, v) in [(20.0, 20.0), (160.0, 120.0), (300.0, 220.0), (40.0, 200.0)] {
            for z in [2.0, 3.0] {
                let (a, b) = fit.camera.project_depth_pixel(&depth_k, u, v, z);
                let (c, d) = cam.project_depth_pixel(&depth_k, u, v, z);
                assert!(
                    (a - c).hypot(b - d) < 1.5,
                    "pixel ({u}, {v}) at {z} m: fit ({a:.1}, {b:.1}) vs truth ({c:.1}, {d:.1}); {fit:?}"
                );
            }
        }
        assert!(fit.score_px < 0.5 * fit.registered_score_px, "{fit:?}");
        // Colour that is registered already: the fit stays at the depth camera.
        let registered: Vec<RgbdFrame> = frames
            .iter()
            .map(|f| room_view(&f.world_from_camera.unwrap(), &depth_k))
            .collect();
        let fit = estimate(&registered).unwrap();
        assert!(!fit.is_misregistered(&depth_k, 2.0), "{fit:?}");
    }

    #[test]
    fn invalid_cameras_are_refused() {
        let mut c = ColorCamera::same_as(&Intrinsics::PRIMESENSE_640X480);
        assert!(c.validate().is_ok());
        c.fx = -1.0;
        assert!(c.validate().unwrap_err().to_string().contains("positive"));
        c.fx = 500.0;
        c.color_from_depth_translation_m[1] = f64::NAN;
        assert_eq!(c.validate().unwrap_err(), CameraError::ColorNotFinite);
    }
}
