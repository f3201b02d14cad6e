//! Checks of pose refinement: configuration checks, gradients against finite
//! differences, gradient accumulation.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rgbd::Pose;
use rgbd::synthetic::room_frame;
use tch::{Device, Kind};

use super::objective::{Accumulated, Batch, Objective, scalar};
use super::*;
use crate::encoding::HashGridSpec;
use crate::exposure::Exposure;
use crate::model::{Bounds, Field};
use crate::pose::PoseDeltas;
use crate::rays::KeyframePixels;
use crate::tensor::{from_host, gradients, to_host};

#[test]
fn a_configuration_that_cannot_be_right_is_refused_naming_its_field() {
    assert!(OptimizeConfig::default().validate().is_ok());
    type Break = fn(&mut OptimizeConfig);
    let cases: [(&str, Break); 6] = [
        ("sampling.far_m -1", |c| c.sampling.far_m = -1.0),
        ("sampling.far_m NaN", |c| c.sampling.far_m = f64::NAN),
        ("losses.rgb -1", |c| c.losses.rgb = -1.0),
        ("tracking_min_depth_agreement 1.5", |c| {
            c.tracking_min_depth_agreement = 1.5
        }),
        ("field.log2_table 0", |c| c.field.log2_table = 0),
        ("batch_size 1", |c| c.batch_size = 1),
    ];
    for (named, break_it) in cases {
        let mut c = OptimizeConfig::default();
        break_it(&mut c);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains(named), "{named}: {e}");
    }
}

/// A 32 x 24 camera.
fn tiny_camera() -> rgbd::Intrinsics {
    rgbd::Intrinsics {
        fx: 30.0,
        fy: 30.0,
        cx: 15.5,
        cy: 11.5,
        width: 32,
        height: 24,
    }
}

/// A frozen field with a coarse two-level grid of fixed values (fine levels make
/// finite differences cross cells) and decoders sized for it.
fn coarse_field(bounds: Bounds, config: &OptimizeConfig, device: Device) -> Field {
    let mut field = Field::new(bounds, &config.field, 5, device);
    field.grid.spec = HashGridSpec {
        levels: 2,
        features: 2,
        base_resolution: 6.0,
        per_level_scale: 1.5,
        log2_table: 12,
    };
    let (_, rows) = field.grid.spec.offsets();
    let values: Vec<f32> = (0..rows * 2)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    field.grid.table = from_host(&values, &[rows, 2], device);
    // The decoders expect 32 grid features: a 2-level grid gives 4, so rebuild them.
    field.decoders = crate::decoder::Decoders::new(4, 48, &config.field.decoder, 9, device);
    field.frozen()
}

/// d(loss)/d(pose parameters) of a whole rendering against central differences of the
/// loss, on a coarse grid (fine levels make finite differences cross cells), within
/// 10 % (f32 differences through trilinear cells and ReLU kinks).
#[test]
fn pose_gradients_match_finite_differences() {
    let device = Device::Cpu;
    let frame = room_frame(0, &tiny_camera(), 5.0);
    let pose = frame.world_from_camera.unwrap();
    let mut config = OptimizeConfig::default();
    config.sampling.jitter = false;
    config.sampling.far_m = 6.0;
    config.edge_px = 2;
    let bounds = Bounds {
        min_m: [-4.5, -3.5, -2.0],
        max_m: [4.5, 3.5, 2.0],
    };
    let field = coarse_field(bounds, &config, device);
    let objective = Objective {
        config: &config,
        device,
    };
    let pixels = KeyframePixels::new(&frame, config.edge_px);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = Batch::new(
        vec![pixels.sample(64, &mut rng)],
        &config.sampling,
        &mut rng,
    );
    let exposure = [0.1f32, -0.05];
    let loss_at = |q: [f32; 4], t: [f32; 3], e: [f32; 2]| -> (f64, Vec<f32>, Vec<f32>, Vec<f32>) {
        let deltas = PoseDeltas::from_rows(&[q], &[t], device);
        let ex = Exposure::new(&[[f64::from(e[0]), f64::from(e[1])]], device);
        let (r, tr) = deltas.compose(std::slice::from_ref(&pose));
        let loss = objective.ray_loss(&field, &batch, &r, &tr, Some(&ex.values));
        let value = scalar(&loss);
        let g = gradients(&loss, &[&deltas.rotation, &deltas.translation, &ex.values]);
        let host = |k: usize| to_host(g[k].as_ref().unwrap());
        (value, host(0), host(1), host(2))
    };
    let q0 = [1.0f32, 0.01, -0.02, 0.015];
    let t0 = [0.03f32, -0.02, 0.01];
    let (_, gq, gt, ge) = loss_at(q0, t0, exposure);
    let check = |name: &str, an: f64, fd: f64| {
        assert!(
            (fd - an).abs() < 0.1 * fd.abs().max(an.abs()).max(0.05),
            "{name}: analytic {an} vs numeric {fd}"
        );
    };
    let h = 2e-3f32;
    let mut checked = 0;
    for d in 0..3 {
        let (mut a, mut b) = (t0, t0);
        a[d] += h;
        b[d] -= h;
        let fd = (loss_at(q0, a, exposure).0 - loss_at(q0, b, exposure).0) / (2.0 * f64::from(h));
        check(&format!("translation {d}"), f64::from(gt[d]), fd);
        checked += 1;
    }
    // A quaternion step turns the camera by about 2 h rad: at 3 m that moves points
    // 6 mm per 1e-3, so a smaller step keeps the samples' masks unchanged.
    let h = 3e-4f32;
    for d in 1..4 {
        let (mut a, mut b) = (q0, q0);
        a[d] += h;
        b[d] -= h;
        let fd = (loss_at(a, t0, exposure).0 - loss_at(b, t0, exposure).0) / (2.0 * f64::from(h));
        check(&format!("quaternion {d}"), f64::from(gq[d]), fd);
        checked += 1;
    }
    // The exposure enters only the colour term, smoothly.
    let h = 1e-3f32;
    for d in 0..2 {
        let (mut a, mut b) = (exposure, exposure);
        a[d] += h;
        b[d] -= h;
        let fd = (loss_at(q0, t0, a).0 - loss_at(q0, t0, b).0) / (2.0 * f64::from(h));
        check(&format!("exposure {d}"), f64::from(ge[d]), fd);
        assert!(
            ge[d].abs() > 1e-3,
            "exposure gradient {d} is negligible: {}",
            ge[d]
        );
        checked += 1;
    }
    assert!(
        gq[1..].iter().chain(&gt).any(|g| g.abs() > 1e-2),
        "pose gradient negligible"
    );
    assert_eq!(checked, 8);
}

/// Gradients summed over iterations come back as one step's gradient, per parameter.
#[test]
fn accumulated_gradients_sum_per_parameter() {
    let device = Device::Cpu;
    let deltas = PoseDeltas::identity(1, device);
    let mut acc = Accumulated::default();
    for scale in [1.0f64, 2.0] {
        let (_, t) = deltas.compose(&[Pose::identity()]);
        let loss = t.sum(Kind::Float) * scale;
        let g = gradients(&loss, &[&deltas.translation]).remove(0);
        acc.add("translation", g);
    }
    let g = acc.take("translation").unwrap();
    assert_eq!(to_host(&g), vec![3.0, 3.0, 3.0]);
    assert!(acc.take("translation").is_none() && acc.take("rotation").is_none());
}
