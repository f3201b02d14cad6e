//! The 4 x 4 x 8 descriptor: trilinear votes of gradient orientations, the clamp at
//! 0.2, and bytes scaled to 512.

use super::image::{Plane, cv_round, fast_atan2_deg};
use super::*;

/// OpenCV's `calcSIFTDescriptor` at `(x, y)` of `img` (octave coordinates), orientation
/// `ori_deg` (counter-clockwise, as OpenCV passes `360 - angle`) and scale `scl`.
pub(super) fn descriptor(
    img: &Plane,
    x: f32,
    y: f32,
    ori_deg: f32,
    scl: f32,
) -> [f32; SIFT_DESCRIPTOR_LEN] {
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
