//! Camera poses of Sim-RGBD (METHOD.md §6). Pairs: the source camera by pitch
//! U[15, 75] deg, yaw U[0, 360) deg and distance U[0.7, 1.5] m from the origin along that
//! direction, looking at the origin; the reference camera is the source moved by a
//! relative pose with a uniformly random axis, angle ~ N(20 deg, 15 deg) and a
//! translation of length |N(0.4 m, 0.2 m)| in a uniformly random direction. Sequences:
//! smooth handheld-like trajectories inside the inner box (see [`sequence`]).

use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::Rng;
use render::camera::look_at;
use rgbd::Pose;

use crate::recipe::gauss;

/// Pair-sampling parameters (the paper's values by default).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairConfig {
    /// Pitch range, degrees.
    pub pitch_deg: [f64; 2],
    /// Distance from the origin, metres.
    pub distance_m: [f64; 2],
    /// Mean and standard deviation of the relative rotation angle, degrees.
    pub angle_deg: [f64; 2],
    /// Mean and standard deviation of the relative translation length, metres.
    pub translation_m: [f64; 2],
}

impl Default for PairConfig {
    fn default() -> Self {
        PairConfig {
            pitch_deg: [15.0, 75.0],
            distance_m: [0.7, 1.5],
            angle_deg: [20.0, 15.0],
            translation_m: [0.4, 0.2],
        }
    }
}

fn unit_vector(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gauss(rng), gauss(rng), gauss(rng));
        if v.norm() > 1e-9 {
            return v.normalize();
        }
    }
}

/// `(world_from_src, src_from_ref)`: a source pose and the relative pose of the
/// reference camera.
pub fn sample_pair(config: &PairConfig, rng: &mut impl Rng) -> (Pose, Pose) {
    let pitch = rng
        .random_range(config.pitch_deg[0]..config.pitch_deg[1])
        .to_radians();
    let yaw = rng.random_range(0f64..360.0).to_radians();
    let dist = rng.random_range(config.distance_m[0]..config.distance_m[1]);
    let eye = Vector3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        pitch.sin(),
    ) * dist;
    let world_from_src = look_at(eye, Vector3::zeros());
    let axis = Unit::new_normalize(unit_vector(rng));
    let angle = (config.angle_deg[0] + config.angle_deg[1] * gauss(rng)).to_radians();
    let length = (config.translation_m[0] + config.translation_m[1] * gauss(rng)).abs();
    let t = unit_vector(rng) * length;
    let src_from_ref = Pose::from_parts(UnitQuaternion::from_axis_angle(&axis, angle), t);
    (world_from_src, src_from_ref)
}

/// Sequence parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceConfig {
    /// Frames per sequence.
    pub frames: u32,
    /// Camera speed, metres per second.
    pub speed_m_per_s: f64,
    /// Frame rate, frames per second.
    pub fps: f64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            frames: 200,
            speed_m_per_s: 0.3,
            fps: 30.0,
        }
    }
}

/// A smooth trajectory: the camera moves along a sum of random sinusoids (three per
/// axis, periods of 4-20 s, amplitudes keeping it within about 1.2 m of the origin and
/// 0.4 m of mid-height) at constant speed (arc-length resampled), looking at a target
/// that circles the room at 3.5 m with slow vertical and angular wobble, with a small
/// roll; handheld-like jitter of 2 mm and 0.2 deg per frame is added.
pub fn sequence(config: &SequenceConfig, rng: &mut impl Rng) -> Vec<Pose> {
    let mut wave = |amp: f64| {
        let terms: Vec<(f64, f64, f64)> = (0..3)
            .map(|_| {
                let period = rng.random_range(4.0..20.0);
                (
                    amp / 3.0,
                    std::f64::consts::TAU / period,
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        move |t: f64| {
            terms
                .iter()
                .map(|(a, w, p)| a * (w * t + p).sin())
                .sum::<f64>()
        }
    };
    let (px, py, pz) = (wave(1.2), wave(1.2), wave(0.4));
    let (tz, tphi, roll) = (wave(1.0), wave(1.5), wave(0.1));
    let phi0 = rng.random_range(0.0..std::f64::consts::TAU);
    let omega = rng.random_range(0.05..0.2) * if rng.random::<bool>() { 1.0 } else { -1.0 };
    let position = |t: f64| Vector3::new(px(t), py(t), pz(t));
    // Arc-length resampling on a fine grid.
    let step = config.speed_m_per_s / config.fps;
    let dt = 1e-3;
    let mut t = 0.0;
    let mut times = vec![0.0];
    let mut travelled = 0.0;
    let mut prev = position(0.0);
    while times.len() < config.frames as usize {
        t += dt;
        let p = position(t);
        travelled += (p - prev).norm();
        prev = p;
        if travelled >= step {
            times.push(t);
            travelled -= step;
        }
    }
    times
        .into_iter()
        .map(|t| {
            let eye = position(t);
            let phi = phi0 + omega * t + tphi(t);
            let target = Vector3::new(3.5 * phi.cos(), 3.5 * phi.sin(), tz(t));
            let base = look_at(eye, target);
            let jitter = UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(unit_vector(rng)),
                (0.2f64).to_radians() * gauss(rng),
            );
            let r = base.rotation()
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll(t))
                * jitter;
            let p = eye + Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * 0.002;
            Pose::from_parts(r, p)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn pair_statistics_follow_the_paper() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = PairConfig::default();
        let n = 20_000;
        let (mut angle, mut trans, mut dist_ok) = (Vec::new(), Vec::new(), 0);
        for _ in 0..n {
            let (w, rel) = sample_pair(&cfg, &mut rng);
            let d = w.translation().norm();
            if (0.7..1.5).contains(&d) {
                dist_ok += 1;
            }
            // The camera looks at the origin: its z axis points at it.
            let z = w.rotation_matrix().column(2).into_owned();
            assert!((z + w.translation().normalize()).norm() < 1e-9);
            let pitch = (w.translation().z / d).asin().to_degrees();
            assert!((15.0..75.0).contains(&pitch));
            angle.push(rel.rotation().angle().to_degrees());
            trans.push(rel.translation().norm());
        }
        assert_eq!(dist_ok, n);
        // E|N(mu, s)| = s sqrt(2 / pi) exp(-mu^2 / 2 s^2) + mu (1 - 2 Phi(-mu / s)): 21.27 deg and 0.4034 m.
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!((mean(&angle) - 21.27).abs() < 0.3, "{}", mean(&angle));
        assert!((mean(&trans) - 0.403).abs() < 0.01, "{}", mean(&trans));
    }

    #[test]
    fn sequences_are_smooth_with_the_requested_speed() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let cfg = SequenceConfig::default();
        let poses = sequence(&cfg, &mut rng);
        assert_eq!(poses.len(), cfg.frames as usize);
        let step = cfg.speed_m_per_s / cfg.fps;
        for w in poses.windows(2) {
            let rel = rgbd::pair::relative_pose(&w[0], &w[1]);
            let d = rel.translation().norm();
            assert!(d < step + 0.01, "step {d} m");
            assert!(rel.rotation().angle().to_degrees() < 3.0);
        }
        assert!(poses.iter().all(|p| p.translation().norm() < 1.6));
    }
}
