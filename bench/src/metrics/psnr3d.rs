//! The modified 3D-PSNR lighting-change measure (METHOD-SOURCES.md §8).
//!
//! Both 128x128 frames are back-projected (valid depth only); the source is moved into
//! the reference frame with the ground truth; a source point is *overlapping* when its
//! nearest reference point is closer than `radius_m`; its error is the L2 distance of
//! the two RGB colours; the worst 30 % of overlapping points (by that error) are kept
//! and PSNR is computed over them. Conventions differ only in colour range and how the
//! channels enter the MSE (the ranking is the same in all of them).

use nalgebra::Point3;
use rgbd::geometry::knn::NearestNeighbors;
use rgbd::{Pose, RgbdFrame};
use serde::{Deserialize, Serialize};

/// Colour range and MSE form of the PSNR.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum PsnrConvention {
    /// Colours in [0, 1], MSE over points x channels.
    A,
    /// Colours in [-1, 1] (UR&R's normalisation), peak 1, MSE over points x channels.
    B,
    /// Colours in [0, 1], MSE over points of the per-point squared L2 error.
    C,
    /// Colours in [-1, 1], peak 1, MSE over points of the per-point squared L2 error
    /// (the recommended default).
    D,
}

impl PsnrConvention {
    /// MSE in this convention from the mean per-point squared L2 error in [0, 1] units.
    fn mse(self, mean_sq_l2_unit: f64) -> f64 {
        match self {
            PsnrConvention::A => mean_sq_l2_unit / 3.0,
            PsnrConvention::B => 4.0 * mean_sq_l2_unit / 3.0,
            PsnrConvention::C => mean_sq_l2_unit,
            PsnrConvention::D => 4.0 * mean_sq_l2_unit,
        }
    }
}

/// Parameters of the measure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PsnrParams {
    /// Overlap radius, metres (the overlap ratio's 3.75 cm).
    pub radius_m: f64,
    /// Fraction of overlapping points kept, worst first (0.3).
    pub worst_fraction: f64,
    /// The convention.
    pub convention: PsnrConvention,
}

impl Default for PsnrParams {
    fn default() -> Self {
        PsnrParams {
            radius_m: 0.0375,
            worst_fraction: 0.3,
            convention: PsnrConvention::D,
        }
    }
}

/// The 3D-PSNR of a pair in dB, or `None` when no source point overlaps (or the colours
/// agree exactly, where PSNR is infinite).
pub fn psnr3d_db(
    ref_frame: &RgbdFrame,
    src_frame: &RgbdFrame,
    gt_ref_from_src: &Pose,
    params: &PsnrParams,
) -> Option<f64> {
    let reference = ref_frame.point_cloud();
    let src = src_frame.point_cloud();
    let (ref_colors, src_colors) = (reference.colors.as_ref()?, src.colors.as_ref()?);
    let moved: Vec<Point3<f32>> = src
        .positions
        .iter()
        .map(|p| gt_ref_from_src.transform_point_f32(p))
        .collect();
    let tree = NearestNeighbors::new(&reference.positions);
    let r = params.radius_m as f32;
    let mut errors: Vec<f64> = tree
        .nearest_all(&moved)
        .into_iter()
        .zip(src_colors)
        .filter_map(|(nn, c)| {
            let nn = nn.filter(|n| n.distance < r)?;
            let d = ref_colors[nn.index];
            Some(
                (0..3)
                    .map(|k| {
                        let e = (f64::from(c[k]) - f64::from(d[k])) / 255.0;
                        e * e
                    })
                    .sum::<f64>(),
            )
        })
        .collect();
    if errors.is_empty() {
        return None;
    }
    let keep =
        ((params.worst_fraction * errors.len() as f64).ceil() as usize).clamp(1, errors.len());
    errors.sort_by(|a, b| b.total_cmp(a));
    let mean = errors[..keep].iter().sum::<f64>() / keep as f64;
    let mse = params.convention.mse(mean);
    (mse > 0.0).then(|| -10.0 * mse.log10())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::{ColorImage, DepthImage, Intrinsics};

    fn flat(color: [u8; 3]) -> RgbdFrame {
        let mut depth = DepthImage::zeros(16, 16);
        depth.data.fill(1.0);
        RgbdFrame {
            id: "0".into(),
            timestamp: None,
            color: ColorImage::from_pixel(16, 16, image::Rgb(color)),
            depth,
            intrinsics: Intrinsics::PRIMESENSE_640X480.resized(16, 16),
            world_from_camera: None,
        }
    }

    #[test]
    fn conventions_follow_the_closed_form() {
        // Every point differs by 51/255 = 0.2 in one channel: per-point squared L2 error
        // 0.04 in [0, 1] units.
        let a = flat([100, 100, 100]);
        let b = flat([151, 100, 100]);
        let gt = Pose::identity();
        let psnr = |c| {
            psnr3d_db(
                &a,
                &b,
                &gt,
                &PsnrParams {
                    convention: c,
                    ..Default::default()
                },
            )
            .unwrap()
        };
        let e = 0.04f64;
        assert!((psnr(PsnrConvention::C) - (-10.0 * e.log10())).abs() < 1e-9);
        assert!((psnr(PsnrConvention::A) - (-10.0 * (e / 3.0).log10())).abs() < 1e-9);
        assert!(
            (psnr(PsnrConvention::D) - (psnr(PsnrConvention::A) - 10.0 * 12f64.log10())).abs()
                < 1e-9
        );
        assert!((psnr(PsnrConvention::B) - (-10.0 * (4.0 * e / 3.0).log10())).abs() < 1e-9);
        // Identical colours: infinite PSNR, reported as none.
        assert_eq!(psnr3d_db(&a, &a, &gt, &PsnrParams::default()), None);
    }

    #[test]
    fn only_the_worst_thirty_percent_count() {
        let a = flat([100, 100, 100]);
        let mut b = flat([100, 100, 100]);
        // 40 of 256 pixels (< 30 %) carry an error of 0.2 in one channel.
        for i in 0..40u32 {
            b.color
                .put_pixel(i % 16, i / 16, image::Rgb([151, 100, 100]));
        }
        let p = psnr3d_db(
            &a,
            &b,
            &Pose::identity(),
            &PsnrParams {
                convention: PsnrConvention::C,
                ..Default::default()
            },
        )
        .unwrap();
        // Kept: ceil(0.3 * 256) = 77 points, 40 with error 0.04: mean 0.04 * 40 / 77.
        assert!((p - (-10.0 * (0.04 * 40.0 / 77.0f64).log10())).abs() < 1e-9);
    }
}
