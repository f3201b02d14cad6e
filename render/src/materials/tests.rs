//! Checks of the materials' double-precision lobes: sampling against evaluation,
//! Fresnel against closed forms, the coating tables, the unit-circle helpers, and the
//! parameter checks and Mitsuba dictionaries of the list.

use std::f64::consts::PI;

use nalgebra::Vector3;

use super::conductor::ConductorLobe;
use super::diffuse::DiffuseLobe;
use super::frame::{unit_circle, unit_circle_f32};
use super::ggx::fresnel_dielectric;
use super::plastic::PlasticLobe;
use super::*;

#[test]
fn unit_circle_is_the_sine_and_cosine_of_the_turn() {
    for (v, s, c) in [
        (0.0, 0.0, 1.0),
        (0.25, 1.0, 0.0),
        (0.5, 0.0, -1.0),
        (0.75, -1.0, 0.0),
    ] {
        let (a, b) = unit_circle(v);
        assert!(
            (a - s).abs() < 1e-16 && (b - c).abs() < 1e-16,
            "{v}: {a} {b}"
        );
    }
    let mut worst = 0.0f64;
    for i in 0..=100_000 {
        let v = f64::from(i) / 100_000.0;
        let (s, c) = (std::f64::consts::TAU * v).sin_cos();
        let (a, b) = unit_circle(v);
        worst = worst.max((a - s).abs()).max((b - c).abs());
    }
    assert!(worst < 1e-15, "largest error {worst:e}");
}

#[test]
fn the_single_precision_unit_circle_is_within_4e_7() {
    let mut worst = 0.0f64;
    for i in 0..=100_000 {
        let v = i as f32 / 100_000.0;
        let (s, c) = (std::f64::consts::TAU * f64::from(v)).sin_cos();
        let (a, b) = unit_circle_f32(v);
        worst = worst
            .max((f64::from(a) - s).abs())
            .max((f64::from(b) - c).abs());
    }
    assert!(worst < 4e-7, "largest error {worst:e}");
    assert_eq!(unit_circle_f32(0.25), (1.0, 0.0));
    assert_eq!(unit_circle_f32(0.5), (0.0, -1.0));
}
use crate::sampler::PixelSampler;

/// The directional albedo two ways: importance sampling (E[f cos / pdf]) and
/// uniform hemisphere sampling (E[2 pi f cos]); they must agree, which checks that
/// sample, eval and pdf are consistent.
fn albedo_two_ways(lobe: &dyn Lobe, wo: &Vector3<f64>) -> (f64, f64) {
    let n = Vector3::z();
    let count = 400_000u32;
    let (mut is, mut uni) = (0.0, 0.0);
    for i in 0..count {
        let mut s = PixelSampler::new(5, i, 0, 0);
        let pick = s.next_1d();
        let (a, b) = s.next_2d();
        if let Some(x) = lobe.sample(&n, wo, [pick, a, b]) {
            is += x.weight[0];
            let (f, pdf) = lobe.eval(&n, wo, &x.wi);
            assert!(
                (pdf - x.pdf).abs() <= 1e-9 * pdf.max(1.0),
                "pdf {pdf} vs {}",
                x.pdf
            );
            assert!((f[0] * x.wi.z / pdf - x.weight[0]).abs() <= 1e-9 * x.weight[0].max(1.0));
        }
        let (c, d) = s.next_2d();
        let z = f64::from(c);
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = 2.0 * PI * f64::from(d);
        let wi = Vector3::new(r * phi.cos(), r * phi.sin(), z);
        uni += lobe.eval(&n, wo, &wi).0[0] * z * 2.0 * PI;
    }
    (is / f64::from(count), uni / f64::from(count))
}

#[test]
fn sampling_and_evaluation_agree() {
    let wo = Vector3::new(0.4, -0.2, 0.89).normalize();
    let coat = Coating::new(0.2, 1.5);
    let lobes: [&dyn Lobe; 4] = [
        &DiffuseLobe { color: [0.7; 3] },
        &ConductorLobe {
            color: [0.9; 3],
            alpha: 0.3,
        },
        &ConductorLobe {
            color: [1.0; 3],
            alpha: 0.7,
        },
        &PlasticLobe {
            color: [0.6; 3],
            coat: &coat,
            specular_weight: 1.0 / 1.6,
        },
    ];
    for lobe in lobes {
        let (is, uni) = albedo_two_ways(lobe, &wo);
        assert!(
            (is - uni).abs() < 0.01 * uni,
            "{lobe:?}: importance {is} vs uniform {uni}"
        );
        assert!(is <= 1.0 + 1e-3, "{lobe:?}: albedo {is} above 1");
    }
}

#[test]
fn fresnel_matches_closed_forms() {
    // Normal incidence: ((eta - 1) / (eta + 1))^2 = 0.04 for eta 1.5.
    assert!((fresnel_dielectric(1.0, 1.5) - 0.04).abs() < 1e-12);
    // Grazing incidence reflects everything; beyond the critical angle from inside too.
    assert!((fresnel_dielectric(1e-9, 1.5) - 1.0).abs() < 1e-6);
    assert_eq!(fresnel_dielectric(0.5, 1.0 / 1.5), 1.0);
    // Brewster's angle: p-polarised reflectance vanishes, so F = Rs^2 / 2.
    let theta_b = 1.5f64.atan();
    let (ci, ct) = (theta_b.cos(), (theta_b.sin() / 1.5).asin().cos());
    let rs = (ci - 1.5 * ct) / (ci + 1.5 * ct);
    assert!((fresnel_dielectric(ci, 1.5) - 0.5 * rs * rs).abs() < 1e-12);
}

#[test]
fn coating_tables_are_physical() {
    // A nearly smooth coating transmits 1 - F at each angle; with roughness, energy
    // is lost to masking only, so R + T <= 1 everywhere.
    let smooth = Coating::new(0.001, 1.5);
    for cos in [1.0, 0.7, 0.4] {
        let expected = 1.0 - fresnel_dielectric(cos, 1.5);
        assert!(
            (smooth.transmittance(cos) - expected).abs() < 2e-3,
            "cos {cos}"
        );
    }
    let rough = Coating::new(0.4, 1.5);
    for cos in [1.0, 0.5, 0.1] {
        assert!(rough.transmittance(cos) > 0.5 && rough.transmittance(cos) < 1.0);
    }
    // Internal diffuse reflectance of an n = 1.5 smooth interface is about 0.6
    // (1 - (1 - 0.0918) / n^2 = 0.596).
    assert!(
        (smooth.internal_reflectance() - 0.596).abs() < 0.02,
        "{}",
        smooth.internal_reflectance()
    );
}

#[test]
fn the_parameter_checks_name_the_problem() {
    let plastic = |alpha, ior| Bsdf::RoughPlastic(RoughPlastic { alpha, ior });
    assert_eq!(Bsdf::Diffuse.model().check(), Ok(()));
    assert_eq!(plastic(0.2, 1.5).model().check(), Ok(()));
    let message = |b: Bsdf| b.model().check().unwrap_err().to_string();
    assert_eq!(message(plastic(0.2, 5.0)), "has IOR 5 outside (1, 4)");
    // The IOR is checked before the roughness.
    assert_eq!(
        plastic(2.0, 1.0).model().check(),
        Err(ParameterError::Ior(1.0))
    );
    assert_eq!(
        message(Bsdf::RoughConductor(RoughConductor { alpha: 0.0 })),
        "has roughness 0 outside [1e-3, 1]"
    );
}

#[test]
fn each_material_exports_its_mitsuba_dictionary() {
    let color = serde_json::json!({ "rgb": [0.5, 0.5, 0.5] });
    let of = |b: Bsdf| b.model().mitsuba(color.clone());
    assert_eq!(
        of(Bsdf::Diffuse),
        serde_json::json!({ "type": "diffuse", "color": color })
    );
    assert_eq!(
        of(Bsdf::RoughConductor(RoughConductor { alpha: 0.25 })),
        serde_json::json!({ "type": "roughconductor", "color": color, "alpha": 0.25 })
    );
    assert_eq!(
        of(Bsdf::RoughPlastic(RoughPlastic {
            alpha: 0.25,
            ior: 1.5
        })),
        serde_json::json!({ "type": "roughplastic", "color": color, "alpha": 0.25, "ior": 1.5 })
    );
}

#[test]
fn a_plastic_shares_its_coating_and_gets_lanes() {
    let b = RoughPlastic {
        alpha: 0.3,
        ior: 1.5,
    };
    let (p, q) = (b.prepare(0.5), b.prepare(0.2));
    let (c, d) = (p.coating.expect("coating"), q.coating.expect("coating"));
    assert!(Arc::ptr_eq(&c, &d), "the coating is computed once");
    assert!((c.alpha() - 0.3f32 as f64).abs() < 1e-12 && c.eta() == 1.5);
    let (l, m) = (p.lanes.expect("lanes"), q.lanes.expect("lanes"));
    assert_eq!(l.specular_weight, (1.0f64 / 1.5) as f32);
    assert_eq!(m.specular_weight, (1.0f64 / 1.2) as f32);
    assert!(Diffuse.prepare(0.5).lanes.is_none());
    assert!(RoughConductor { alpha: 0.3 }.prepare(0.5).lanes.is_some());
}
