//! Checks of the SIFT pipeline.

use ::image::RgbImage;

use super::image::gaussian_kernel;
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
