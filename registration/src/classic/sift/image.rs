//! The grey image as OpenCV computes it, and the Gaussian blur and the 2x resampling of
//! its pyramids, with OpenCV's rounding and `BORDER_REFLECT_101`.

use image::RgbImage;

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
    pub(super) fn new(width: usize, height: usize) -> Plane {
        Plane {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    #[inline]
    pub(super) fn at(&self, row: usize, col: usize) -> f32 {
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
pub(super) fn cv_round(v: f32) -> i32 {
    v.round_ties_even() as i32
}

/// `borderInterpolate(.., BORDER_REFLECT_101)`.
#[inline]
pub(super) fn reflect101(mut i: isize, n: usize) -> usize {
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
pub(super) fn gaussian_kernel(sigma: f64) -> Vec<f32> {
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
pub(super) fn gaussian_blur(src: &Plane, sigma: f64) -> Plane {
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
pub(super) fn upsample2(src: &Plane) -> Plane {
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
pub(super) fn downsample2(src: &Plane) -> Plane {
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
