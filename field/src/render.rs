//! Volume rendering of the SDF field along rays (METHOD-SOURCES.md §5.2): sample depths
//! (uniform in [near, far] plus depth-guided samples around the measured depth, sorted
//! and jittered inside their mid-point intervals), SDF-to-weight conversion
//! `w = sigmoid(s / tr) sigmoid(-s / tr)` on the raw network output `s` (in truncation
//! units, as Co-SLAM trains it, and divided by `tr` once more exactly as Co-SLAM does),
//! the mask that keeps samples in front of the first sign change plus one truncation,
//! and renormalised colour and depth.
//!
//! Sample depths are constants of the graph (they are chosen, not learned); gradients
//! reach the field through the SDF values and the poses through the sample positions.

use rand::Rng;
use tch::Tensor;

use crate::tensor::{from_host, sum_dim, to_host};

/// Ray-sampling settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SamplingConfig {
    /// Uniform samples between `near` and `far`.
    pub uniform: usize,
    /// Samples evenly spaced in `[d - range, d + range]` around the measured depth `d`.
    pub surface: usize,
    /// Half-width of the depth-guided band, metres.
    pub range_m: f64,
    /// Nearest sample depth, metres.
    pub near_m: f64,
    /// Farthest sample depth, metres.
    pub far_m: f64,
    /// Jitter every sample inside its mid-point interval.
    pub jitter: bool,
}

impl Default for SamplingConfig {
    /// The F2M paper's 32 + 21 samples, +-0.25 m, over [0, 8] m (METHOD.md §4).
    fn default() -> Self {
        SamplingConfig {
            uniform: 32,
            surface: 21,
            range_m: 0.25,
            near_m: 0.0,
            far_m: 8.0,
            jitter: true,
        }
    }
}

impl SamplingConfig {
    /// Samples per ray.
    pub fn per_ray(&self) -> usize {
        self.uniform + self.surface
    }

    /// Sorted sample depths for rays with measured depths `depth_m` (0 = none: the
    /// guided samples then also spread over [near, far]), row-major `[rays, per_ray]`.
    pub fn sample_depths(&self, depth_m: &[f32], rng: &mut impl Rng) -> Vec<f32> {
        let s = self.per_ray();
        let mut out = Vec::with_capacity(depth_m.len() * s);
        let lerp = |a: f64, b: f64, k: usize, n: usize| {
            if n <= 1 {
                0.5 * (a + b)
            } else {
                a + (b - a) * k as f64 / (n - 1) as f64
            }
        };
        for &d in depth_m {
            let mut z: Vec<f64> = (0..self.uniform)
                .map(|k| lerp(self.near_m, self.far_m, k, self.uniform))
                .collect();
            let (lo, hi) = if d > 0.0 {
                (f64::from(d) - self.range_m, f64::from(d) + self.range_m)
            } else {
                (self.near_m, self.far_m)
            };
            z.extend((0..self.surface).map(|k| lerp(lo, hi, k, self.surface)));
            z.sort_by(f64::total_cmp);
            if self.jitter && z.len() > 1 {
                let mids: Vec<f64> = z.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
                let n = z.len();
                for (i, zi) in z.iter_mut().enumerate() {
                    let lower = if i == 0 { *zi } else { mids[i - 1] };
                    let upper = if i + 1 == n { *zi } else { mids[i] };
                    *zi = lower + (upper - lower) * rng.random::<f64>();
                }
            }
            out.extend(z.into_iter().map(|x| x as f32));
        }
        out
    }
}

/// Rendering weights `[rays, samples]` from raw SDF values `sdf` (truncation units) at
/// sorted depths `z` (host, row-major), Co-SLAM's rule: `sigmoid(s / tr) sigmoid(-s / tr)`,
/// zero beyond the first sign change plus `truncation_m`, renormalised by `sum + 1e-8`.
/// `tr` here is the truncation in SDF units, which for Co-SLAM's parametrisation (`s`
/// already divided by the truncation) is `truncation_m` itself.
pub fn sdf_weights(sdf: &Tensor, z: &[f32], truncation_m: f64) -> Tensor {
    let (rays, samples) = (sdf.size()[0] as usize, sdf.size()[1] as usize);
    let device = sdf.device();
    let host = to_host(sdf);
    let mut mask = vec![0.0f32; rays * samples];
    for r in 0..rays {
        let s = &host[r * samples..(r + 1) * samples];
        let zr = &z[r * samples..(r + 1) * samples];
        // First sign change (Co-SLAM: first product < 0; 0 when none). A sample exactly on
        // the surface (s = 0 after a non-zero s) also counts: Co-SLAM's strict test would
        // miss it and keep only the first sample, which happens whenever a depth-guided
        // sample sits exactly at the measured depth of an exact field.
        let first = (0..samples.saturating_sub(1))
            .find(|&i| s[i] * s[i + 1] < 0.0 || (s[i] != 0.0 && s[i + 1] == 0.0))
            .unwrap_or(0);
        let limit = zr[first] + truncation_m as f32;
        for k in 0..samples {
            if zr[k] < limit {
                mask[r * samples + k] = 1.0;
            }
        }
    }
    let mask = from_host(&mask, &[rays, samples], device);
    let scaled = sdf / truncation_m;
    let w = scaled.sigmoid() * (-&scaled).sigmoid() * mask;
    let total = w.sum_dim_intlist(Some([1i64].as_slice()), true, tch::Kind::Float) + 1e-8;
    w / total
}

/// Rendered colour `[rays, 3]` and depth `[rays, 1]` from weights `[rays, samples]`,
/// per-sample colours `[rays, samples, 3]` and the sample depths.
pub fn composite(weights: &Tensor, rgb: &Tensor, z: &[f32]) -> (Tensor, Tensor) {
    let (rays, samples) = (weights.size()[0], weights.size()[1]);
    let zt = from_host(z, &[rays as usize, samples as usize], weights.device());
    let depth = sum_dim(&(weights * zt), 1).reshape([rays, 1]);
    let color = sum_dim(&(rgb * weights.reshape([rays, samples, 1])), 1);
    (color, depth)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn samples_are_sorted_guided_and_jittered_within_their_intervals() {
        let cfg = SamplingConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let z = cfg.sample_depths(&[2.0, 0.0], &mut rng);
        assert_eq!(z.len(), 2 * 53);
        let (a, b) = z.split_at(53);
        assert!(a.windows(2).all(|w| w[0] <= w[1]) && b.windows(2).all(|w| w[0] <= w[1]));
        // 21 guided samples near 2 m (plus the uniform ones that fall there).
        assert!(a.iter().filter(|v| (**v - 2.0).abs() <= 0.26).count() >= 21);
        assert!(
            b.iter().filter(|v| (**v - 2.0).abs() <= 0.26).count() < 10,
            "no depth: no guided band"
        );
        assert!(a.iter().all(|v| (0.0..=8.0).contains(v)));
    }

    /// A plane at depth D along every ray: the SDF in truncation units is (D - z) / tr
    /// (positive in front), so the rendered depth must be D.
    fn ones(rays: usize, samples: usize) -> Tensor {
        Tensor::ones(
            [rays as i64, samples as i64, 3],
            (tch::Kind::Float, tch::Device::Cpu),
        )
    }

    #[test]
    fn an_analytic_plane_and_sphere_render_at_the_right_depth() {
        let device = tch::Device::Cpu;
        let cfg = SamplingConfig {
            jitter: false,
            ..SamplingConfig::default()
        };
        let tr = 0.1;
        for d in [0.8f32, 2.0, 3.7] {
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let z = cfg.sample_depths(&[d], &mut rng);
            let sdf: Vec<f32> = z
                .iter()
                .map(|zi| ((d - zi) / tr as f32).clamp(-1.0, 1.0))
                .collect();
            let s = from_host(&sdf, &[1, z.len()], device);
            let w = sdf_weights(&s, &z, tr);
            let (color, depth) = composite(&w, &ones(1, z.len()), &z);
            let depth = crate::tensor::scalar(&depth) as f32;
            assert!((depth - d).abs() < 0.01, "plane at {d}: rendered {depth}");
            let c = to_host(&color);
            assert!(
                c.iter().all(|v| (v - 1.0).abs() < 1e-4),
                "weights sum to one: {c:?}"
            );
        }
        // A unit sphere at distance 3 seen along its axis: surface at 2 m; the guided
        // samples come from the measured depth 2 m.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let z = cfg.sample_depths(&[2.0], &mut rng);
        let sdf: Vec<f32> = z
            .iter()
            .map(|zi| (((zi - 3.0).abs() - 1.0) / tr as f32).clamp(-1.0, 1.0))
            .collect();
        let s = from_host(&sdf, &[1, z.len()], device);
        let (_, depth) = composite(&sdf_weights(&s, &z, tr), &ones(1, z.len()), &z);
        let depth = crate::tensor::scalar(&depth) as f32;
        assert!((depth - 2.0).abs() < 0.01, "sphere: rendered {depth}");
    }

    #[test]
    fn rendered_depth_gradient_matches_finite_differences() {
        let device = tch::Device::Cpu;
        let z: Vec<f32> = (0..8).map(|k| 1.8 + 0.05 * k as f32).collect();
        // No sample sits on the surface, so small perturbations keep the sign-change mask.
        let base: Vec<f32> = z.iter().map(|zi| (2.02 - zi) / 0.1 * 0.7).collect();
        let depth_of = |v: &[f32]| -> f32 {
            let s = from_host(v, &[1, 8], device);
            let (_, d) = composite(&sdf_weights(&s, &z, 0.1), &ones(1, 8), &z);
            crate::tensor::scalar(&d) as f32
        };
        let s = from_host(&base, &[1, 8], device).set_requires_grad(true);
        let (_, d) = composite(&sdf_weights(&s, &z, 0.1), &ones(1, 8), &z);
        let g = to_host(
            &crate::tensor::gradients(&d.sum(tch::Kind::Float), &[&s])
                .remove(0)
                .unwrap(),
        );
        let h = 1e-3;
        let mut largest = 0.0f32;
        for k in 0..8 {
            let mut a = base.clone();
            let mut b = base.clone();
            a[k] += h;
            b[k] -= h;
            let fd = (depth_of(&a) - depth_of(&b)) / (2.0 * h);
            assert!(
                (fd - g[k]).abs() < 2e-3,
                "sample {k}: analytic {} vs numeric {fd}",
                g[k]
            );
            largest = largest.max(g[k].abs());
        }
        assert!(largest > 1e-2, "the depth gradient is negligible: {g:?}");
    }
}
