//! The Gaussian and difference-of-Gaussian pyramids, the DoG extrema with their
//! sub-pixel refinement, contrast and edge tests, and the orientation histogram.

use super::image::{Plane, cv_round, downsample2, fast_atan2_deg, gaussian_blur, upsample2};
use super::*;

/// The Gaussian and difference-of-Gaussian pyramids.
pub(super) struct Pyramids {
    layers: usize,
    gauss: Vec<Plane>,
    dog: Vec<Plane>,
}

impl Pyramids {
    pub(super) fn build(grey: &Plane, config: &SiftConfig) -> Pyramids {
        let layers = config.octave_layers;
        let sigma = f64::from(config.sigma);
        let sig_diff = (config.sigma * config.sigma - INIT_SIGMA * INIT_SIGMA * 4.0)
            .max(0.01)
            .sqrt();
        let base = gaussian_blur(&upsample2(grey), f64::from(sig_diff));
        // `cvRound(log2(min side of the base) - 2) - firstOctave`, first octave -1.
        let octaves = ((base.width.min(base.height) as f64).ln() / 2f64.ln() - 2.0)
            .round_ties_even()
            .max(0.0) as usize
            + 1;
        let k = 2f64.powf(1.0 / layers as f64);
        let sig: Vec<f64> = (0..layers + 3)
            .map(|i| {
                if i == 0 {
                    return sigma;
                }
                let prev = k.powi(i as i32 - 1) * sigma;
                let total = prev * k;
                (total * total - prev * prev).sqrt()
            })
            .collect();
        let mut gauss: Vec<Plane> = Vec::with_capacity(octaves * (layers + 3));
        for o in 0..octaves {
            for (i, &s) in sig.iter().enumerate() {
                let next = match (o, i) {
                    (0, 0) => base.clone(),
                    (_, 0) => downsample2(&gauss[(o - 1) * (layers + 3) + layers]),
                    _ => gaussian_blur(&gauss[o * (layers + 3) + i - 1], s),
                };
                gauss.push(next);
            }
            if gauss.last().is_some_and(|p| p.width < 2 || p.height < 2) {
                // OpenCV would go on with images of one pixel; nothing can be found there.
                gauss.truncate(o * (layers + 3));
                break;
            }
        }
        let dog = gauss
            .chunks(layers + 3)
            .flat_map(|oct| {
                oct.windows(2).map(|p| Plane {
                    width: p[0].width,
                    height: p[0].height,
                    data: p[1]
                        .data
                        .iter()
                        .zip(&p[0].data)
                        .map(|(a, b)| a - b)
                        .collect(),
                })
            })
            .collect();
        Pyramids { layers, gauss, dog }
    }

    pub(super) fn octaves(&self) -> usize {
        self.gauss.len() / (self.layers + 3)
    }

    pub(super) fn dog(&self, octave: usize, layer: usize) -> &Plane {
        &self.dog[octave * (self.layers + 2) + layer]
    }

    pub(super) fn gauss(&self, octave: usize, layer: usize) -> &Plane {
        &self.gauss[octave * (self.layers + 3) + layer]
    }
}

/// Sub-pixel, sub-scale refinement and the contrast and edge tests
/// (OpenCV's `adjustLocalExtrema`). Returns the keypoint in doubled-image octave
/// coordinates with the refined integer position and layer.
pub(super) fn adjust_local_extremum(
    pyr: &Pyramids,
    config: &SiftConfig,
    octave: usize,
    mut layer: usize,
    mut r: usize,
    mut c: usize,
) -> Option<(SiftKeypoint, usize, usize, usize)> {
    let img_scale = 1.0 / 255.0f32;
    let deriv_scale = img_scale * 0.5;
    let second_deriv_scale = img_scale;
    let cross_deriv_scale = img_scale * 0.25;
    let layers = pyr.layers;
    let (mut xi, mut xr, mut xc) = (0.0f32, 0.0f32, 0.0f32);
    let gradient = |layer: usize, r: usize, c: usize| {
        let (img, prev, next) = (
            pyr.dog(octave, layer),
            pyr.dog(octave, layer - 1),
            pyr.dog(octave, layer + 1),
        );
        [
            (img.at(r, c + 1) - img.at(r, c - 1)) * deriv_scale,
            (img.at(r + 1, c) - img.at(r - 1, c)) * deriv_scale,
            (next.at(r, c) - prev.at(r, c)) * deriv_scale,
        ]
    };
    let mut step = 0;
    while step < MAX_INTERP_STEPS {
        let (img, prev, next) = (
            pyr.dog(octave, layer),
            pyr.dog(octave, layer - 1),
            pyr.dog(octave, layer + 1),
        );
        let d = gradient(layer, r, c);
        let v2 = img.at(r, c) * 2.0;
        let dxx = (img.at(r, c + 1) + img.at(r, c - 1) - v2) * second_deriv_scale;
        let dyy = (img.at(r + 1, c) + img.at(r - 1, c) - v2) * second_deriv_scale;
        let dss = (next.at(r, c) + prev.at(r, c) - v2) * second_deriv_scale;
        let dxy = (img.at(r + 1, c + 1) - img.at(r + 1, c - 1) - img.at(r - 1, c + 1)
            + img.at(r - 1, c - 1))
            * cross_deriv_scale;
        let dxs = (next.at(r, c + 1) - next.at(r, c - 1) - prev.at(r, c + 1) + prev.at(r, c - 1))
            * cross_deriv_scale;
        let dys = (next.at(r + 1, c) - next.at(r - 1, c) - prev.at(r + 1, c) + prev.at(r - 1, c))
            * cross_deriv_scale;
        let x = solve3([[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]], d);
        (xc, xr, xi) = (-x[0], -x[1], -x[2]);
        if xi.abs() < 0.5 && xr.abs() < 0.5 && xc.abs() < 0.5 {
            break;
        }
        let limit = (i32::MAX / 3) as f32;
        if !(xi.abs() <= limit && xr.abs() <= limit && xc.abs() <= limit) {
            return None;
        }
        let moved = |v: usize, dv: f32| v as i64 + i64::from(cv_round(dv));
        let (nc, nr, nl) = (moved(c, xc), moved(r, xr), moved(layer, xi));
        let (cols, rows) = (img.width as i64, img.height as i64);
        let border = IMG_BORDER as i64;
        if nl < 1
            || nl > layers as i64
            || nc < border
            || nc >= cols - border
            || nr < border
            || nr >= rows - border
        {
            return None;
        }
        (c, r, layer) = (nc as usize, nr as usize, nl as usize);
        step += 1;
    }
    if step >= MAX_INTERP_STEPS {
        return None;
    }
    let img = pyr.dog(octave, layer);
    let d = gradient(layer, r, c);
    let t = d[0] * xc + d[1] * xr + d[2] * xi;
    let contrast = img.at(r, c) * img_scale + t * 0.5;
    if contrast.abs() * (layers as f32) < config.contrast_threshold {
        return None;
    }
    let v2 = img.at(r, c) * 2.0;
    let dxx = (img.at(r, c + 1) + img.at(r, c - 1) - v2) * second_deriv_scale;
    let dyy = (img.at(r + 1, c) + img.at(r - 1, c) - v2) * second_deriv_scale;
    let dxy = (img.at(r + 1, c + 1) - img.at(r + 1, c - 1) - img.at(r - 1, c + 1)
        + img.at(r - 1, c - 1))
        * cross_deriv_scale;
    let tr = dxx + dyy;
    let det = dxx * dyy - dxy * dxy;
    let e = config.edge_threshold;
    if det <= 0.0 || tr * tr * e >= (e + 1.0) * (e + 1.0) * det {
        return None;
    }
    let scale = (1u32 << octave) as f32;
    let keypoint = SiftKeypoint {
        x: (c as f32 + xc) * scale,
        y: (r as f32 + xr) * scale,
        size: config.sigma * 2f32.powf((layer as f32 + xi) / layers as f32) * scale * 2.0,
        angle_deg: 0.0,
        response: contrast.abs(),
        octave: octave as i32 + ((layer as i32) << 8) + (cv_round((xi + 0.5) * 255.0) << 16),
    };
    Some((keypoint, layer, r, c))
}

/// `Matx33f::solve(b, DECOMP_LU)`: Cramer's rule, zeros when the determinant is zero.
pub(super) fn solve3(a: [[f32; 3]; 3], b: [f32; 3]) -> [f32; 3] {
    let det = |m: [[f32; 3]; 3]| -> f64 {
        f64::from(
            m[0][0] * (m[1][1] * m[2][2] - m[2][1] * m[1][2])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]),
        )
    };
    let d = det(a);
    if d == 0.0 {
        return [0.0; 3];
    }
    std::array::from_fn(|col| {
        let mut m = a;
        for (row, &bv) in m.iter_mut().zip(&b) {
            row[col] = bv;
        }
        (det(m) / d) as f32
    })
}

/// The smoothed orientation histogram around (`col`, `row`) and its maximum
/// (OpenCV's `calcOrientationHist`).
pub(super) fn orientation_histogram(
    img: &Plane,
    row: usize,
    col: usize,
    radius: i64,
    sigma: f32,
) -> ([f32; ORI_HIST_BINS], f32) {
    let n = ORI_HIST_BINS;
    let exp_scale = -1.0 / (2.0 * sigma * sigma);
    let mut temp = [0.0f32; ORI_HIST_BINS];
    for i in -radius..=radius {
        let y = row as i64 + i;
        if y <= 0 || y >= img.height as i64 - 1 {
            continue;
        }
        for j in -radius..=radius {
            let x = col as i64 + j;
            if x <= 0 || x >= img.width as i64 - 1 {
                continue;
            }
            let (y, x) = (y as usize, x as usize);
            let dx = img.at(y, x + 1) - img.at(y, x - 1);
            let dy = img.at(y - 1, x) - img.at(y + 1, x);
            let w = (((i * i + j * j) as f32) * exp_scale).exp();
            let ori = fast_atan2_deg(dy, dx);
            let mag = (dx * dx + dy * dy).sqrt();
            let mut bin = cv_round((n as f32 / 360.0) * ori);
            if bin >= n as i32 {
                bin -= n as i32;
            }
            if bin < 0 {
                bin += n as i32;
            }
            temp[bin as usize] += w * mag;
        }
    }
    let at = |i: isize| temp[i.rem_euclid(n as isize) as usize];
    let hist: [f32; ORI_HIST_BINS] = std::array::from_fn(|i| {
        let i = i as isize;
        (at(i - 2) + at(i + 2)) * (1.0 / 16.0)
            + (at(i - 1) + at(i + 1)) * (4.0 / 16.0)
            + at(i) * (6.0 / 16.0)
    });
    let max = hist.iter().copied().fold(hist[0], f32::max);
    (hist, max)
}

/// Scale-space extrema with their orientations (OpenCV's `findScaleSpaceExtrema`), in
/// doubled-image coordinates.
pub(super) fn find_extrema(pyr: &Pyramids, config: &SiftConfig) -> Vec<SiftKeypoint> {
    let layers = pyr.layers;
    let threshold = (0.5 * config.contrast_threshold / layers as f32 * 255.0).floor();
    let n = ORI_HIST_BINS;
    let mut out = Vec::new();
    for o in 0..pyr.octaves() {
        for i in 1..=layers {
            let (prev, img, next) = (pyr.dog(o, i - 1), pyr.dog(o, i), pyr.dog(o, i + 1));
            let (rows, cols) = (img.height, img.width);
            if rows <= 2 * IMG_BORDER || cols <= 2 * IMG_BORDER {
                continue;
            }
            for r in IMG_BORDER..rows - IMG_BORDER {
                for c in IMG_BORDER..cols - IMG_BORDER {
                    let val = img.at(r, c);
                    if val.abs() <= threshold {
                        continue;
                    }
                    let neighbours = || {
                        [prev, img, next].into_iter().flat_map(move |p| {
                            (r - 1..=r + 1)
                                .flat_map(move |y| (c - 1..=c + 1).map(move |x| (p, y, x)))
                        })
                    };
                    let is_max = val > 0.0 && neighbours().all(|(p, y, x)| val >= p.at(y, x));
                    let is_min =
                        !is_max && val < 0.0 && neighbours().all(|(p, y, x)| val <= p.at(y, x));
                    if !is_max && !is_min {
                        continue;
                    }
                    let Some((kp, layer, r1, c1)) = adjust_local_extremum(pyr, config, o, i, r, c)
                    else {
                        continue;
                    };
                    let scl_octv = kp.size * 0.5 / (1u32 << o) as f32;
                    let (hist, max) = orientation_histogram(
                        pyr.gauss(o, layer),
                        r1,
                        c1,
                        i64::from(cv_round(ORI_RADIUS * scl_octv)),
                        ORI_SIG_FCTR * scl_octv,
                    );
                    let mag_thr = max * ORI_PEAK_RATIO;
                    for j in 0..n {
                        let l = if j > 0 { j - 1 } else { n - 1 };
                        let r2 = if j < n - 1 { j + 1 } else { 0 };
                        if hist[j] > hist[l] && hist[j] > hist[r2] && hist[j] >= mag_thr {
                            let mut bin = j as f32
                                + 0.5 * (hist[l] - hist[r2]) / (hist[l] - 2.0 * hist[j] + hist[r2]);
                            if bin < 0.0 {
                                bin += n as f32;
                            } else if bin >= n as f32 {
                                bin -= n as f32;
                            }
                            let mut angle = 360.0 - (360.0 / n as f32) * bin;
                            if (angle - 360.0).abs() < f32::EPSILON {
                                angle = 0.0;
                            }
                            out.push(SiftKeypoint {
                                angle_deg: angle,
                                ..kp
                            });
                        }
                    }
                }
            }
        }
    }
    out
}
