//! SIFT (Lowe 2004) as OpenCV 4 computes it (`cv::SIFT::create()` with its defaults), so
//! that the paper's classic SIFT row can be reproduced without linking OpenCV: the
//! same grey conversion, doubled base image (first octave -1, assumed blur 0.5), Gaussian
//! pyramid of `layers + 3` images per octave, DoG extrema with the contrast and edge tests
//! after at most 5 sub-pixel steps, a 36-bin orientation histogram (peaks at 80 % of the
//! highest, one keypoint per peak) and the 4x4x8 descriptor with trilinear votes, a
//! clamp at 0.2 and bytes scaled to 512.
//!
//! Conventions are OpenCV's, since this module is compared with it
//! (`registration/reference/sift_reference.py`): pixel centres at integer coordinates,
//! images as `f32` grey levels in 0-255, `BORDER_REFLECT_101` at image borders, angles in
//! degrees measured as OpenCV's `KeyPoint::angle` (clockwise in the image, y down), sizes
//! as `KeyPoint::size` (a diameter) and the octave packed as `KeyPoint::octave`.
//! Keypoints come sorted and de-duplicated as `KeyPointsFilter::removeDuplicatedSorted`
//! leaves them.
//!
//! The one approximation OpenCV makes on purpose, `cv::fastAtan2` (about 0.3 deg error),
//! is reproduced, since the orientation bins round its output.

use image::RgbImage;

/// Descriptor length: 4 x 4 cells x 8 orientations.
pub const SIFT_DESCRIPTOR_LEN: usize = 128;

const INIT_SIGMA: f32 = 0.5;
const IMG_BORDER: usize = 5;
const MAX_INTERP_STEPS: usize = 5;
const ORI_HIST_BINS: usize = 36;
const ORI_SIG_FCTR: f32 = 1.5;
const ORI_RADIUS: f32 = 3.0 * ORI_SIG_FCTR;
const ORI_PEAK_RATIO: f32 = 0.8;
const DESCR_WIDTH: usize = 4;
const DESCR_HIST_BINS: usize = 8;
const DESCR_SCL_FCTR: f32 = 3.0;
const DESCR_MAG_THR: f32 = 0.2;
const INT_DESCR_FCTR: f32 = 512.0;

/// SIFT's settings, OpenCV's defaults.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiftConfig {
    /// Keep the strongest this many keypoints (0: all), as OpenCV's `nfeatures`.
    pub max_features: usize,
    /// Scales per octave (3).
    pub octave_layers: usize,
    /// DoG contrast threshold (0.04), divided by `octave_layers` as in OpenCV.
    pub contrast_threshold: f32,
    /// Principal-curvature ratio bound (10).
    pub edge_threshold: f32,
    /// Blur of the first scale of each octave (1.6).
    pub sigma: f32,
}

impl Default for SiftConfig {
    fn default() -> Self {
        SiftConfig {
            max_features: 0,
            octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
        }
    }
}

/// One keypoint, in OpenCV's `cv::KeyPoint` conventions.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SiftKeypoint {
    /// Column, pixels (pixel centres at integers).
    pub x: f32,
    /// Row, pixels.
    pub y: f32,
    /// Diameter of the meaningful neighbourhood, pixels.
    pub size: f32,
    /// Orientation, degrees in [0, 360).
    pub angle_deg: f32,
    /// |DoG| at the interpolated extremum.
    pub response: f32,
    /// Octave + (layer << 8) + (sub-layer offset << 16), octave -1 for the doubled image.
    pub octave: i32,
}

/// A grey image of `f32` levels, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width` values.
    pub data: Vec<f32>,
}

impl Plane {
    fn new(width: usize, height: usize) -> Plane {
        Plane {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    #[inline]
    fn at(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.width + col]
    }
}

/// OpenCV's `cvtColor(COLOR_RGB2GRAY)` on 8-bit images: fixed-point weights 0.299, 0.587,
/// 0.114 with 14 fractional bits, rounded.
pub fn opencv_grey(rgb: &RgbImage) -> Plane {
    let (w, h) = rgb.dimensions();
    Plane {
        width: w as usize,
        height: h as usize,
        data: rgb
            .pixels()
            .map(|p| {
                let [r, g, b] = p.0.map(u32::from);
                ((r * 4899 + g * 9617 + b * 1868 + (1 << 13)) >> 14) as f32
            })
            .collect(),
    }
}

/// OpenCV's `cv::fastAtan2`: degrees in [0, 360), a polynomial good to about 0.3 deg.
pub fn fast_atan2_deg(y: f32, x: f32) -> f32 {
    // OpenCV's coefficients, as float literals times (float)(180 / pi).
    const DEG: f32 = (180.0 / std::f64::consts::PI) as f32;
    const P1: f32 = (0.999_787_841_279_480_7_f64 as f32) * DEG;
    const P3: f32 = -(0.325_808_397_464_097_5_f64 as f32) * DEG;
    const P5: f32 = (0.155_578_651_846_328_1_f64 as f32) * DEG;
    const P7: f32 = -(0.044_326_555_547_921_28_f64 as f32) * DEG;
    let (ax, ay) = (x.abs(), y.abs());
    let poly = |c: f32| {
        let c2 = c * c;
        (((P7 * c2 + P5) * c2 + P3) * c2 + P1) * c
    };
    let eps = f64::EPSILON as f32;
    let mut a = if ax >= ay {
        poly(ay / (ax + eps))
    } else {
        90.0 - poly(ax / (ay + eps))
    };
    if x < 0.0 {
        a = 180.0 - a;
    }
    if y < 0.0 {
        a = 360.0 - a;
    }
    a
}

/// `cvRound`: to nearest, ties to even (the FPU's default mode).
#[inline]
fn cv_round(v: f32) -> i32 {
    v.round_ties_even() as i32
}

/// `borderInterpolate(.., BORDER_REFLECT_101)`.
#[inline]
fn reflect101(mut i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * n - 2 - i };
    }
    i as usize
}

/// `getGaussianKernel(ksize, sigma, CV_32F)` with OpenCV's size for float images.
fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let ksize = ((sigma * 8.0 + 1.0).round_ties_even() as usize) | 1;
    let scale = -0.5 / (sigma * sigma);
    let half = (ksize as f64 - 1.0) * 0.5;
    let raw: Vec<f32> = (0..ksize)
        .map(|i| {
            let x = i as f64 - half;
            (scale * x * x).exp() as f32
        })
        .collect();
    let sum: f64 = raw.iter().map(|&v| f64::from(v)).sum();
    raw.iter().map(|&v| (f64::from(v) / sum) as f32).collect()
}

/// Separable Gaussian blur with `BORDER_REFLECT_101`, as `GaussianBlur(src, dst, Size(),
/// sigma, sigma)`.
fn gaussian_blur(src: &Plane, sigma: f64) -> Plane {
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as isize;
    let (w, h) = (src.width, src.height);
    let mut tmp = Plane::new(w, h);
    // Column offsets with their reflections, computed once.
    let cols: Vec<Vec<usize>> = (0..w as isize)
        .map(|x| (-r..=r).map(|d| reflect101(x + d, w)).collect())
        .collect();
    for y in 0..h {
        let row = &src.data[y * w..(y + 1) * w];
        for (x, taps) in cols.iter().enumerate() {
            tmp.data[y * w + x] = taps.iter().zip(&k).map(|(&c, &kv)| row[c] * kv).sum();
        }
    }
    let mut out = Plane::new(w, h);
    let mut acc = vec![0.0f32; w];
    for y in 0..h as isize {
        acc.fill(0.0);
        for (d, &kv) in (-r..=r).zip(&k) {
            let sy = reflect101(y + d, h);
            let row = &tmp.data[sy * w..(sy + 1) * w];
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v * kv;
            }
        }
        out.data[y as usize * w..(y as usize + 1) * w].copy_from_slice(&acc);
    }
    out
}

/// `resize(.., Size(2w, 2h), INTER_LINEAR)`.
fn upsample2(src: &Plane) -> Plane {
    let (w, h) = (src.width, src.height);
    let taps = |dst: usize, n: usize| -> (usize, usize, f32) {
        let f = (dst as f32 + 0.5) * 0.5 - 0.5;
        let mut s = f.floor() as isize;
        let mut frac = f - s as f32;
        if s < 0 {
            s = 0;
            frac = 0.0;
        }
        let s = s as usize;
        if s >= n - 1 {
            return (n - 1, n - 1, 0.0);
        }
        (s, s + 1, frac)
    };
    let mut out = Plane::new(2 * w, 2 * h);
    for y in 0..2 * h {
        let (y0, y1, fy) = taps(y, h);
        for x in 0..2 * w {
            let (x0, x1, fx) = taps(x, w);
            let top = src.at(y0, x0) * (1.0 - fx) + src.at(y0, x1) * fx;
            let bottom = src.at(y1, x0) * (1.0 - fx) + src.at(y1, x1) * fx;
            out.data[y * 2 * w + x] = top * (1.0 - fy) + bottom * fy;
        }
    }
    out
}

/// `resize(.., Size(w / 2, h / 2), INTER_NEAREST)`.
fn downsample2(src: &Plane) -> Plane {
    let (w, h) = (src.width / 2, src.height / 2);
    let index = |dst: usize, from: usize, to: usize| -> usize {
        let inv = 1.0 / (to as f64 / from as f64);
        ((dst as f64 * inv).floor() as usize).min(from - 1)
    };
    let mut out = Plane::new(w, h);
    for y in 0..h {
        let sy = index(y, src.height, h);
        for x in 0..w {
            out.data[y * w + x] = src.at(sy, index(x, src.width, w));
        }
    }
    out
}

/// The Gaussian and difference-of-Gaussian pyramids.
struct Pyramids {
    layers: usize,
    gauss: Vec<Plane>,
    dog: Vec<Plane>,
}

impl Pyramids {
    fn build(grey: &Plane, config: &SiftConfig) -> Pyramids {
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

    fn octaves(&self) -> usize {
        self.gauss.len() / (self.layers + 3)
    }

    fn dog(&self, octave: usize, layer: usize) -> &Plane {
        &self.dog[octave * (self.layers + 2) + layer]
    }

    fn gauss(&self, octave: usize, layer: usize) -> &Plane {
        &self.gauss[octave * (self.layers + 3) + layer]
    }
}

/// Sub-pixel, sub-scale refinement and the contrast and edge tests
/// (OpenCV's `adjustLocalExtrema`). Returns the keypoint in doubled-image octave
/// coordinates with the refined integer position and layer.
fn adjust_local_extremum(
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
fn solve3(a: [[f32; 3]; 3], b: [f32; 3]) -> [f32; 3] {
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
fn orientation_histogram(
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
fn find_extrema(pyr: &Pyramids, config: &SiftConfig) -> Vec<SiftKeypoint> {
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

/// OpenCV's `calcSIFTDescriptor` at `(x, y)` of `img` (octave coordinates), orientation
/// `ori_deg` (counter-clockwise, as OpenCV passes `360 - angle`) and scale `scl`.
fn descriptor(img: &Plane, x: f32, y: f32, ori_deg: f32, scl: f32) -> [f32; SIFT_DESCRIPTOR_LEN] {
    let (d, n) = (DESCR_WIDTH, DESCR_HIST_BINS);
    let (px, py) = (i64::from(cv_round(x)), i64::from(cv_round(y)));
    let rad = ori_deg * (std::f64::consts::PI / 180.0) as f32;
    let bins_per_deg = n as f32 / 360.0;
    let exp_scale = -1.0 / (d as f32 * d as f32 * 0.5);
    let hist_width = DESCR_SCL_FCTR * scl;
    let radius = i64::from(cv_round(
        hist_width * std::f32::consts::SQRT_2 * (d as f32 + 1.0) * 0.5,
    ))
    .min(((img.width as f64).hypot(img.height as f64)) as i64);
    let (cos_t, sin_t) = (rad.cos() / hist_width, rad.sin() / hist_width);
    let (rows, cols) = (img.height as i64, img.width as i64);
    let mut hist = vec![0.0f32; (d + 2) * (d + 2) * (n + 2)];
    let half = (d / 2) as f32 - 0.5;
    for i in -radius..=radius {
        for j in -radius..=radius {
            let c_rot = j as f32 * cos_t - i as f32 * sin_t;
            let r_rot = j as f32 * sin_t + i as f32 * cos_t;
            let rbin = r_rot + half;
            let cbin = c_rot + half;
            let (r, c) = (py + i, px + j);
            if !(rbin > -1.0
                && rbin < d as f32
                && cbin > -1.0
                && cbin < d as f32
                && r > 0
                && r < rows - 1
                && c > 0
                && c < cols - 1)
            {
                continue;
            }
            let (r, c) = (r as usize, c as usize);
            let dx = img.at(r, c + 1) - img.at(r, c - 1);
            let dy = img.at(r - 1, c) - img.at(r + 1, c);
            let w = ((c_rot * c_rot + r_rot * r_rot) * exp_scale).exp();
            let ori = fast_atan2_deg(dy, dx);
            let mag = (dx * dx + dy * dy).sqrt() * w;
            let obin = (ori - ori_deg) * bins_per_deg;
            let (r0, c0, o0) = (rbin.floor(), cbin.floor(), obin.floor());
            let (fr, fc, fo) = (rbin - r0, cbin - c0, obin - o0);
            let mut o0 = o0 as i64;
            if o0 < 0 {
                o0 += n as i64;
            }
            if o0 >= n as i64 {
                o0 -= n as i64;
            }
            let v_r1 = mag * fr;
            let v_r0 = mag - v_r1;
            let v_rc11 = v_r1 * fc;
            let v_rc10 = v_r1 - v_rc11;
            let v_rc01 = v_r0 * fc;
            let v_rc00 = v_r0 - v_rc01;
            let v_rco111 = v_rc11 * fo;
            let v_rco110 = v_rc11 - v_rco111;
            let v_rco101 = v_rc10 * fo;
            let v_rco100 = v_rc10 - v_rco101;
            let v_rco011 = v_rc01 * fo;
            let v_rco010 = v_rc01 - v_rco011;
            let v_rco001 = v_rc00 * fo;
            let v_rco000 = v_rc00 - v_rco001;
            let idx =
                (((r0 as i64 + 1) * (d as i64 + 2) + c0 as i64 + 1) * (n as i64 + 2) + o0) as usize;
            let (row, cell) = ((d + 2) * (n + 2), n + 2);
            hist[idx] += v_rco000;
            hist[idx + 1] += v_rco001;
            hist[idx + cell] += v_rco010;
            hist[idx + cell + 1] += v_rco011;
            hist[idx + row] += v_rco100;
            hist[idx + row + 1] += v_rco101;
            hist[idx + row + cell] += v_rco110;
            hist[idx + row + cell + 1] += v_rco111;
        }
    }
    let mut dst = [0.0f32; SIFT_DESCRIPTOR_LEN];
    for i in 0..d {
        for j in 0..d {
            let idx = ((i + 1) * (d + 2) + (j + 1)) * (n + 2);
            hist[idx] += hist[idx + n];
            hist[idx + 1] += hist[idx + n + 1];
            dst[(i * d + j) * n..(i * d + j + 1) * n].copy_from_slice(&hist[idx..idx + n]);
        }
    }
    let norm = dst.iter().map(|v| v * v).sum::<f32>().sqrt();
    let thr = norm * DESCR_MAG_THR;
    let mut nrm2 = 0.0f32;
    for v in dst.iter_mut() {
        *v = v.min(thr);
        nrm2 += *v * *v;
    }
    let scale = INT_DESCR_FCTR / nrm2.sqrt().max(f32::EPSILON);
    // `saturate_cast<uchar>`: rounded to nearest (ties to even) and clamped to 0..255.
    dst.map(|v| (v * scale).round_ties_even().clamp(0.0, 255.0))
}

/// OpenCV's `KeyPoint12_LessThan` order, then `removeDuplicatedSorted`.
fn sort_and_dedup(kps: &mut Vec<SiftKeypoint>) {
    use std::cmp::Ordering;
    let key = |a: &SiftKeypoint, b: &SiftKeypoint| -> Ordering {
        a.x.total_cmp(&b.x)
            .then(a.y.total_cmp(&b.y))
            .then(b.size.total_cmp(&a.size))
            .then(a.angle_deg.total_cmp(&b.angle_deg))
            .then(b.response.total_cmp(&a.response))
            .then(b.octave.cmp(&a.octave))
    };
    kps.sort_by(key);
    kps.dedup_by(|b, a| a.x == b.x && a.y == b.y && a.size == b.size && a.angle_deg == b.angle_deg);
}

/// Keypoints and their 128-value descriptors (integers 0-255 stored as `f32`, as
/// OpenCV's `CV_32F` SIFT descriptors) of a grey image.
pub fn detect_and_describe(
    grey: &Plane,
    config: &SiftConfig,
) -> (Vec<SiftKeypoint>, Vec<[f32; SIFT_DESCRIPTOR_LEN]>) {
    if grey.width < 2 || grey.height < 2 {
        return (Vec::new(), Vec::new());
    }
    let pyr = Pyramids::build(grey, config);
    let mut kps = find_extrema(&pyr, config);
    sort_and_dedup(&mut kps);
    if config.max_features > 0 && kps.len() > config.max_features {
        // `retainBest`: the strongest, keeping every keypoint tied with the last one kept.
        let mut responses: Vec<f32> = kps.iter().map(|k| k.response).collect();
        responses.sort_by(|a, b| b.total_cmp(a));
        let cut = responses[config.max_features - 1];
        kps.retain(|k| k.response >= cut);
    }
    let descriptors = kps
        .iter()
        .map(|kp| {
            let octave = (kp.octave & 255) as usize;
            let layer = ((kp.octave >> 8) & 255) as usize;
            let scale = 1.0 / (1u32 << octave) as f32;
            let mut angle = 360.0 - kp.angle_deg;
            if (angle - 360.0).abs() < f32::EPSILON {
                angle = 0.0;
            }
            descriptor(
                pyr.gauss(octave, layer),
                kp.x * scale,
                kp.y * scale,
                angle,
                kp.size * scale * 0.5,
            )
        })
        .collect();
    // Back from the doubled image (first octave -1) to input pixels.
    for kp in kps.iter_mut() {
        kp.octave = (kp.octave & !255) | ((kp.octave - 1) & 255);
        kp.x *= 0.5;
        kp.y *= 0.5;
        kp.size *= 0.5;
    }
    (kps, descriptors)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture: Gaussian blobs of both signs on grey.
    fn texture(size: usize, seed: u64) -> Plane {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let blobs: Vec<(f32, f32, f32, f32)> = (0..size * size / 60)
            .map(|_| {
                (
                    rng.random_range(0.0..size as f32),
                    rng.random_range(0.0..size as f32),
                    rng.random_range(1.5..5.0),
                    rng.random_range(-90.0..90.0),
                )
            })
            .collect();
        let mut p = Plane::new(size, size);
        for y in 0..size {
            for x in 0..size {
                let v: f32 = blobs
                    .iter()
                    .map(|&(bx, by, s, a)| {
                        let d2 = (x as f32 - bx).powi(2) + (y as f32 - by).powi(2);
                        a * (-d2 / (2.0 * s * s)).exp()
                    })
                    .sum();
                p.data[y * size + x] = (128.0 + v).clamp(0.0, 255.0).round();
            }
        }
        p
    }

    /// The image turned 90 degrees clockwise: (x, y) -> (size - 1 - y, x).
    fn rotated(p: &Plane) -> Plane {
        let n = p.width;
        let mut out = Plane::new(n, n);
        for y in 0..n {
            for x in 0..n {
                out.data[x * n + (n - 1 - y)] = p.at(y, x);
            }
        }
        out
    }

    #[test]
    fn fast_atan2_is_within_its_stated_error_of_atan2() {
        let mut worst = 0.0f64;
        for i in 0..3600 {
            let t = f64::from(i) * 0.1f64.to_radians();
            let (y, x) = (3.0 * t.sin(), 3.0 * t.cos());
            let exact = y.atan2(x).to_degrees().rem_euclid(360.0);
            let fast = f64::from(fast_atan2_deg(y as f32, x as f32));
            let diff = ((fast - exact + 180.0).rem_euclid(360.0) - 180.0).abs();
            worst = worst.max(diff);
            assert!((0.0..360.0).contains(&fast), "{fast}");
        }
        assert!(worst < 0.02 && worst > 1e-4, "worst error {worst} deg");
    }

    #[test]
    fn gaussian_kernels_have_opencvs_size_and_sum_to_one() {
        for (sigma, size) in [(1.0, 9), (1.2489996, 11), (1.6, 15), (2.0159, 17)] {
            let k = gaussian_kernel(sigma);
            assert_eq!(k.len(), size, "sigma {sigma}");
            let sum: f32 = k.iter().sum();
            assert!((sum - 1.0).abs() < 1e-6);
            assert!(k.windows(2).take(size / 2).all(|w| w[0] < w[1]));
        }
    }

    #[test]
    fn a_blob_is_found_at_its_centre_with_a_size_that_grows_with_it() {
        let blob = |s: f32| {
            let n = 64;
            let mut p = Plane::new(n, n);
            for y in 0..n {
                for x in 0..n {
                    let d2 = (x as f32 - 30.3).powi(2) + (y as f32 - 33.6).powi(2);
                    p.data[y * n + x] = 40.0 + 180.0 * (-d2 / (2.0 * s * s)).exp();
                }
            }
            p
        };
        let mut sizes = Vec::new();
        for s in [2.0, 4.0] {
            let (kps, _) = detect_and_describe(&blob(s), &SiftConfig::default());
            let best = kps
                .iter()
                .max_by(|a, b| a.response.total_cmp(&b.response))
                .expect("a blob has a keypoint");
            assert!(
                (best.x - 30.3).abs() < 0.3 && (best.y - 33.6).abs() < 0.3,
                "{best:?} for sigma {s}"
            );
            sizes.push(best.size);
        }
        // The scale-normalised DoG peaks at a scale proportional to the blob's.
        let ratio = sizes[1] / sizes[0];
        assert!((1.7..2.3).contains(&ratio), "sizes {sizes:?}");
    }

    #[test]
    fn keypoints_turn_with_the_image_and_keep_their_descriptors() {
        let img = texture(95, 5);
        let (a, da) = detect_and_describe(&img, &SiftConfig::default());
        let (b, db) = detect_and_describe(&rotated(&img), &SiftConfig::default());
        assert!(a.len() >= 20, "{} keypoints", a.len());
        let n = img.width as f32;
        // In the doubled octave the pyramid commutes exactly with the turn. OpenCV maps
        // doubled pixel x' to x'/2, not (x' + 0.5)/2 - 0.5 (its known quarter-pixel
        // offset), so the turn (x, y) -> (n - 1 - y, x) shows here as n - 1/2 - y.
        let first: Vec<usize> = (0..a.len()).filter(|&i| a[i].octave & 255 == 255).collect();
        assert!(first.len() >= 10, "{} in the first octave", first.len());
        let mut paired = 0;
        for &i in &first {
            let (x, y) = (n - 0.5 - a[i].y, a[i].x);
            let want = (a[i].angle_deg + 90.0).rem_euclid(360.0);
            let hit = b.iter().enumerate().find(|(_, k)| {
                let da = ((k.angle_deg - want + 180.0).rem_euclid(360.0) - 180.0).abs();
                (k.x - x).abs() < 0.01 && (k.y - y).abs() < 0.01 && da < 0.5
            });
            if let Some((j, _)) = hit {
                let dist: f32 = da[i]
                    .iter()
                    .zip(&db[j])
                    .map(|(p, q)| (p - q) * (p - q))
                    .sum::<f32>()
                    .sqrt();
                assert!(dist < 0.05 * 512.0, "descriptor moved by {dist}");
                paired += 1;
            }
        }
        assert!(
            paired * 10 >= first.len() * 9,
            "{paired} of {} first-octave keypoints turned with the image",
            first.len()
        );
    }

    #[test]
    fn descriptors_are_bytes_of_norm_512_clamped_at_a_fifth() {
        let (kps, ds) = detect_and_describe(&texture(48, 9), &SiftConfig::default());
        assert_eq!(kps.len(), ds.len());
        assert!(!ds.is_empty());
        for d in &ds {
            assert!(
                d.iter()
                    .all(|&v| v == v.round() && (0.0..=255.0).contains(&v))
            );
            let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 512.0).abs() < 12.0, "norm {norm}");
        }
        // The clamp shows: some descriptor has its largest value in several bins.
        assert!(ds.iter().any(|d| {
            let max = d.iter().copied().fold(0.0, f32::max);
            d.iter().filter(|&&v| v == max).count() >= 3
        }));
    }

    #[test]
    fn tiny_and_flat_images_give_no_keypoints_and_no_panic() {
        for (w, h) in [(0, 0), (1, 1), (2, 3), (7, 5), (16, 16)] {
            let p = Plane {
                width: w,
                height: h,
                data: vec![77.0; w * h],
            };
            let (k, d) = detect_and_describe(&p, &SiftConfig::default());
            assert!(k.is_empty() && d.is_empty(), "{w}x{h}");
        }
    }

    #[test]
    fn grey_conversion_is_opencvs_fixed_point() {
        let rgb = RgbImage::from_raw(3, 1, vec![255, 0, 0, 0, 255, 0, 10, 20, 250]).unwrap();
        // cv2.cvtColor(..., COLOR_RGB2GRAY): 76, 150, 43.
        assert_eq!(opencv_grey(&rgb).data, vec![76.0, 150.0, 43.0]);
    }
}
