//! Co-SLAM's losses (METHOD-SOURCES.md §5.3), exactly: colour and depth MSE over rays,
//! SDF and free-space terms over all samples with the balancing factors, and the
//! smoothness term on hash-grid features.
//!
//! Masks and normalisers follow the source: a ray is valid when `0 < D < depth_trunc`;
//! the colour MSE is a mean over all rays x 3 with invalid rays multiplied by
//! `rgb_missing` (and every ray by its colour weight, [`crate::rays::ColorMask`]); the depth MSE is a mean over valid rays; the SDF term (samples with
//! `|z - D| <= tr` on rays with `D > 0`) compares `z + s tr` with `D`, the free-space
//! term (samples with `z < D - tr`) compares `s` with 1, both as means over **all**
//! samples, weighted by `sdf_w = 1 - N_sdf / N` and `fs_w = 1 - N_fs / N` with
//! `N = N_sdf + N_fs`.

use tch::{Device, Kind, Tensor};

use crate::tensor::from_host;

/// Loss weights and masks' settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossConfig {
    /// Colour weight (5.0).
    pub rgb: f64,
    /// Depth weight (0.1).
    pub depth: f64,
    /// SDF weight (1000).
    pub sdf: f64,
    /// Free-space weight (10).
    pub free_space: f64,
    /// Smoothness weight (0.001).
    pub smoothness: f64,
    /// Truncation, metres (0.1).
    pub truncation_m: f64,
    /// Colour mask value on rays without valid depth (0.0).
    pub rgb_missing: f64,
    /// Depths at or beyond this are invalid, metres.
    pub depth_trunc_m: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            rgb: 5.0,
            depth: 0.1,
            sdf: 1000.0,
            free_space: 10.0,
            smoothness: 0.001,
            truncation_m: 0.1,
            rgb_missing: 0.0,
            depth_trunc_m: 100.0,
        }
    }
}

/// The terms of one evaluation (unweighted, except `total`).
pub struct LossTerms {
    /// Colour MSE.
    pub rgb: Tensor,
    /// Depth MSE.
    pub depth: Tensor,
    /// Balanced SDF MSE (times `sdf_w`).
    pub sdf: Tensor,
    /// Balanced free-space MSE (times `fs_w`).
    pub free_space: Tensor,
    /// The weighted sum of the four.
    pub total: Tensor,
}

/// The ray and sample losses. Shapes: `rgb_pred`, `rgb_gt` `[rays, 3]`;
/// `color_weight` (host) per ray, multiplying its colour mask; `depth_pred` `[rays, 1]`;
/// `depth_gt` (host) per ray; `sdf` `[rays, samples]` raw (truncation units); `z` (host)
/// `[rays, samples]` row-major.
#[allow(clippy::too_many_arguments)]
pub fn ray_losses(
    rgb_pred: &Tensor,
    rgb_gt: &Tensor,
    color_weight: &[f32],
    depth_pred: &Tensor,
    depth_gt: &[f32],
    sdf: &Tensor,
    z: &[f32],
    config: &LossConfig,
    device: Device,
) -> LossTerms {
    let (rays, samples) = (sdf.size()[0] as usize, sdf.size()[1] as usize);
    let valid: Vec<bool> = depth_gt
        .iter()
        .map(|&d| d > 0.0 && f64::from(d) < config.depth_trunc_m)
        .collect();
    let rgb_mask: Vec<f32> = valid
        .iter()
        .zip(color_weight)
        .map(|(&v, &w)| w * if v { 1.0 } else { config.rgb_missing as f32 })
        .collect();
    let rgb_mask = from_host(&rgb_mask, &[rays, 1], device);
    let diff = (rgb_pred - rgb_gt) * rgb_mask;
    let rgb = (&diff * &diff).mean(Kind::Float);
    let n_valid = valid.iter().filter(|v| **v).count().max(1);
    let depth_mask: Vec<f32> = valid.iter().map(|&v| if v { 1.0 } else { 0.0 }).collect();
    let depth_mask = from_host(&depth_mask, &[rays, 1], device);
    let dgt = from_host(depth_gt, &[rays, 1], device);
    let dd = (depth_pred - dgt) * depth_mask;
    let depth = (&dd * &dd).sum(Kind::Float) / n_valid as f64;
    // Sample masks.
    let tr = config.truncation_m as f32;
    let mut m_sdf = vec![0.0f32; rays * samples];
    let mut m_fs = vec![0.0f32; rays * samples];
    let mut target = vec![0.0f32; rays * samples];
    for (r, &d) in depth_gt.iter().enumerate().take(rays) {
        for k in 0..samples {
            let i = r * samples + k;
            let zi = z[i];
            target[i] = d;
            if d > 0.0 && (zi - d).abs() <= tr {
                m_sdf[i] = 1.0;
            } else if d > 0.0 && zi < d - tr {
                m_fs[i] = 1.0;
            }
        }
    }
    let (n_sdf, n_fs) = (
        m_sdf.iter().filter(|m| **m > 0.0).count() as f64,
        m_fs.iter().filter(|m| **m > 0.0).count() as f64,
    );
    let n = (n_sdf + n_fs).max(1.0);
    let (sdf_w, fs_w) = (1.0 - n_sdf / n, 1.0 - n_fs / n);
    let t = |v: &[f32]| from_host(v, &[rays, samples], device);
    let (m_sdf, m_fs) = (t(&m_sdf), t(&m_fs));
    let zt = t(z);
    let target = t(&target);
    let e = (zt + sdf * config.truncation_m - target) * m_sdf;
    let sdf_term = (&e * &e).mean(Kind::Float) * sdf_w;
    let f = (sdf - 1.0) * m_fs;
    let fs_term = (&f * &f).mean(Kind::Float) * fs_w;
    let total = &rgb * config.rgb
        + &depth * config.depth
        + &sdf_term * config.sdf
        + &fs_term * config.free_space;
    LossTerms {
        rgb,
        depth,
        sdf: sdf_term,
        free_space: fs_term,
        total,
    }
}

/// Co-SLAM's smoothness term on a block of hash-grid features `[s, s, s, f]`: the sum
/// over the three axes of squared forward differences, divided by `normaliser` (Co-SLAM
/// divides by `smooth_pts^3` = 64^3 for a 63^3 block).
pub fn smoothness(features: &Tensor, normaliser: f64) -> Tensor {
    let size = features.size();
    let diff = |dim: usize| {
        let n = size[dim];
        let d = features.narrow(dim as i64, 1, n - 1) - features.narrow(dim as i64, 0, n - 1);
        (&d * &d).sum(Kind::Float)
    };
    (diff(0) + diff(1) + diff(2)) / normaliser
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: Tensor) -> f64 {
        crate::tensor::scalar(&t)
    }

    /// Two rays, three samples each. Ray 0 has depth 2 m, ray 1 none.
    /// Samples of ray 0 at 1.5 (free space), 1.95 and 2.05 (in the band); ray 1 at 1, 2, 3
    /// (no mask). SDF outputs 0.5, 0.4, -1.0 on ray 0.
    /// - rgb: ray 0 error (0.1, 0.2, -0.2); ray 1 masked by rgb_missing = 0:
    ///   (0.01 + 0.04 + 0.04) / 6 = 0.015.
    /// - depth: ray 0 predicted 1.9: 0.01 / 1 valid ray = 0.01.
    /// - sdf: N_sdf = 2, N_fs = 1, sdf_w = 1/3, fs_w = 2/3;
    ///   errors z + s tr - D: 1.95 + 0.04 - 2 = -0.01; 2.05 - 0.1 - 2 = -0.05 ->
    ///   (1e-4 + 25e-4) / 6 * 1/3.
    /// - free space: (0.5 - 1)^2 / 6 * 2/3.
    #[test]
    fn ray_losses_match_a_hand_computed_case() {
        let device = Device::Cpu;
        let t2 = |v: Vec<f32>, s: [usize; 2]| from_host(&v, &s, device);
        let terms = ray_losses(
            &t2(vec![0.6, 0.7, 0.3, 0.5, 0.5, 0.5], [2, 3]),
            &t2(vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0], [2, 3]),
            &[1.0, 1.0],
            &t2(vec![1.9, 5.0], [2, 1]),
            &[2.0, 0.0],
            &t2(vec![0.5, 0.4, -1.0, 0.3, 0.3, 0.3], [2, 3]),
            &[1.5, 1.95, 2.05, 1.0, 2.0, 3.0],
            &LossConfig::default(),
            device,
        );
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6 * b.abs().max(1e-3);
        assert!(
            close(scalar(terms.rgb.shallow_clone()), 0.015),
            "{}",
            scalar(terms.rgb.shallow_clone())
        );
        assert!(close(scalar(terms.depth.shallow_clone()), 0.01));
        assert!(
            close(scalar(terms.sdf.shallow_clone()), 26e-4 / 18.0),
            "{}",
            scalar(terms.sdf.shallow_clone())
        );
        assert!(close(
            scalar(terms.free_space.shallow_clone()),
            0.25 / 6.0 * 2.0 / 3.0
        ));
        let expected = 5.0 * 0.015 + 0.1 * 0.01 + 1000.0 * 26e-4 / 18.0 + 10.0 * 0.25 / 9.0;
        assert!(close(scalar(terms.total), expected));
    }

    /// A colour weight of 0 removes a ray's colour error (the mean still counts it).
    #[test]
    fn colour_weights_mask_rays() {
        let device = Device::Cpu;
        let t2 = |v: Vec<f32>, s: [usize; 2]| from_host(&v, &s, device);
        let rgb = |w: &[f32]| {
            let terms = ray_losses(
                &t2(vec![0.6, 0.7, 0.3, 0.9, 0.9, 0.9], [2, 3]),
                &t2(vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0], [2, 3]),
                w,
                &t2(vec![2.0, 1.0], [2, 1]),
                &[2.0, 1.0],
                &t2(vec![0.0; 6], [2, 3]),
                &[1.5, 2.0, 2.5, 0.5, 1.0, 1.5],
                &LossConfig::default(),
                device,
            );
            scalar(terms.rgb)
        };
        let both = rgb(&[1.0, 1.0]);
        assert!((both - (0.09 + 3.0 * 0.81) / 6.0).abs() < 1e-6, "{both}");
        let first = rgb(&[1.0, 0.0]);
        assert!((first - 0.09 / 6.0).abs() < 1e-6, "{first}");
    }

    #[test]
    fn smoothness_is_the_sum_of_squared_forward_differences() {
        let device = Device::Cpu;
        // Features f(x, y, z) = x + 2 y + 3 z on a 3^3 block, one channel: differences
        // 1, 2, 3 along x, y, z, each over 2 x 3 x 3 = 18 pairs: 18 (1 + 4 + 9) = 252.
        let v: Vec<f32> = (0..27)
            .map(|i| ((i / 9) + 2 * ((i / 3) % 3) + 3 * (i % 3)) as f32)
            .collect();
        let f = from_host(&v, &[3, 3, 3, 1], device);
        assert!((scalar(smoothness(&f, 2.0)) - 126.0).abs() < 1e-4);
    }
}
