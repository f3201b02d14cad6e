//! Analytic checks of the integrator.

use nalgebra::Vector3;
use rgbd::{Intrinsics, Pose};

use super::*;
use crate::accel::{Backend, TriangleMesh, build};
use crate::camera::look_at;
use crate::primitives::{subdivided_cube, uv_sphere};
use crate::scene::Material;

fn scaled(mesh: &TriangleMesh, s: f32, flip: bool) -> TriangleMesh {
    TriangleMesh {
        positions: mesh.positions.iter().map(|p| p.map(|c| c * s)).collect(),
        triangles: mesh
            .triangles
            .iter()
            .map(|t| if flip { [t[0], t[2], t[1]] } else { *t })
            .collect(),
    }
}

fn camera(w: u32, h: u32, world_from_camera: Pose) -> PinholeCamera {
    PinholeCamera {
        intrinsics: Intrinsics::PRIMESENSE_640X480.resized(w, h),
        world_from_camera,
    }
}

fn mean(xs: impl Iterator<Item = f32>) -> f64 {
    let v: Vec<f64> = xs.map(f64::from).collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn white_furnace_closed_room_converges_to_le_over_one_minus_albedo() {
    // Every wall emits 0.2 inwards and reflects half: L = 0.2 / (1 - 0.5) = 0.4, which
    // needs all bounces (Russian roulette keeps the estimate unbiased) and MIS weights
    // that sum to one.
    let mut scene = Scene::default();
    scene.add(
        &scaled(&subdivided_cube(3), 2.0, true),
        Material::diffuse([0.5; 3]),
        1,
        [0.2; 3],
    );
    let caster = build(Backend::Obvhs, &scene.mesh).unwrap();
    let settings = RenderSettings {
        spp: 64,
        max_depth: 200,
        rr_depth: 5,
        seed: 1,
    };
    let out = render(
        &scene,
        caster.as_ref(),
        &camera(16, 12, Pose::identity()),
        &settings,
    );
    for k in 0..3 {
        let m = mean(out.color.iter().map(|c| c[k]));
        assert!(
            (m - 0.4).abs() < 0.004,
            "channel {k}: mean {m}, expected 0.4"
        );
    }
    assert!(
        out.color
            .iter()
            .all(|c| (f64::from(c[0]) - 0.4).abs() < 0.08)
    );
}

#[test]
fn a_convex_diffuse_object_under_uniform_light_reflects_albedo_times_light() {
    let mut scene = Scene::default();
    scene.add(
        &uv_sphere(24, 48),
        Material::diffuse([0.3, 0.5, 0.7]),
        7,
        [0.0; 3],
    );
    scene.environment = [1.0; 3];
    let caster = build(Backend::Obvhs, &scene.mesh).unwrap();
    let cam = camera(
        32,
        24,
        look_at(Vector3::new(0.0, -4.0, 0.0), Vector3::zeros()),
    );
    let settings = RenderSettings {
        spp: 64,
        max_depth: 8,
        rr_depth: 5,
        seed: 2,
    };
    let out = render(&scene, caster.as_ref(), &cam, &settings);
    // Pixels whose 4 neighbours also see the sphere (silhouette pixels mix in the sky).
    let (w, h) = (32usize, 24usize);
    let hits: Vec<usize> = (0..out.instance.len())
        .filter(|&i| {
            let (u, v) = (i % w, i / w);
            u > 0
                && v > 0
                && u + 1 < w
                && v + 1 < h
                && [i, i - 1, i + 1, i - w, i + w]
                    .iter()
                    .all(|&j| out.instance[j] == 7)
        })
        .collect();
    assert!(hits.len() > 50);
    for (k, want) in [0.3, 0.5, 0.7].iter().enumerate() {
        let m = mean(hits.iter().map(|&i| out.color[i][k]));
        assert!((m - want).abs() < 0.01 * want, "channel {k}: {m} vs {want}");
    }
    for i in (0..out.instance.len()).filter(|&i| out.instance[i] == 0) {
        assert_eq!(out.depth[i], 0.0);
        // Background pixels may straddle the sphere's silhouette; far ones are exactly 1.
        if out.color[i] == [1.0; 3] {
            continue;
        }
        assert!(out.color[i].iter().all(|c| *c < 1.0 && *c > 0.25));
    }
}

/// Irradiance at the origin (normal +z) from a uniform polygon of radiance `l`
/// (Lambert's formula for polygonal sources).
fn polygon_irradiance(vertices: &[Vector3<f64>], l: f64) -> f64 {
    let n = Vector3::z();
    let mut sum = 0.0;
    for i in 0..vertices.len() {
        let (a, b) = (
            vertices[i].normalize(),
            vertices[(i + 1) % vertices.len()].normalize(),
        );
        let theta = a.dot(&b).clamp(-1.0, 1.0).acos();
        sum += theta * n.dot(&a.cross(&b).normalize());
    }
    0.5 * l * sum.abs()
}

#[test]
fn a_diffuse_plane_under_a_square_light_matches_the_closed_form() {
    let (side, height, le, albedo) = (1.0f32, 1.0f32, 5.0f32, 0.5f32);
    let mut scene = Scene::default();
    let s = side / 2.0;
    // Light facing down (normal -z): counter-clockwise seen from below.
    let light = TriangleMesh {
        positions: vec![
            [-s, -s, height],
            [-s, s, height],
            [s, s, height],
            [s, -s, height],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    let floor = TriangleMesh {
        positions: vec![
            [-20.0, -20.0, 0.0],
            [20.0, -20.0, 0.0],
            [20.0, 20.0, 0.0],
            [-20.0, 20.0, 0.0],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    scene.add(&light, Material::diffuse([0.0; 3]), 1, [le; 3]);
    scene.add(&floor, Material::diffuse([albedo; 3]), 2, [0.0; 3]);
    let caster = build(Backend::Obvhs, &scene.mesh).unwrap();
    // A narrow field of view (fx = 2000 px) so the centre pixels see a few millimetres
    // of floor around the origin, where the closed form is evaluated.
    let cam = PinholeCamera {
        intrinsics: Intrinsics {
            fx: 2000.0,
            fy: 2000.0,
            cx: 16.0,
            cy: 12.0,
            width: 33,
            height: 25,
        },
        world_from_camera: look_at(Vector3::new(2.0, 0.0, 0.6), Vector3::zeros()),
    };
    let settings = RenderSettings {
        spp: 256,
        max_depth: 2,
        rr_depth: 5,
        seed: 3,
    };
    let out = render(&scene, caster.as_ref(), &cam, &settings);
    let corners: Vec<Vector3<f64>> = [[-s, -s], [-s, s], [s, s], [s, -s]]
        .iter()
        .map(|c| Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(height)))
        .collect();
    let want =
        f64::from(albedo) / std::f64::consts::PI * polygon_irradiance(&corners, f64::from(le));
    // The centre pixel looks at the origin; average the 3x3 around it (the irradiance
    // varies by well under 1 % there).
    let (cu, cv) = (16usize, 12usize);
    let got = mean(
        (cv - 1..=cv + 1)
            .flat_map(|v| (cu - 1..=cu + 1).map(move |u| (u, v)))
            .map(|(u, v)| out.color[v * 33 + u][0]),
    );
    assert!(
        (got - want).abs() < 0.02 * want,
        "radiance {got} vs closed form {want}"
    );
}

#[test]
fn the_same_seed_gives_the_same_image_whatever_the_thread_count() {
    let mut scene = Scene::default();
    scene.add(
        &scaled(&subdivided_cube(2), 2.0, true),
        Material::diffuse([0.6, 0.4, 0.2]),
        1,
        [0.0; 3],
    );
    scene.add(
        &scaled(&uv_sphere(8, 16), 0.3, false),
        Material::diffuse([0.0; 3]),
        2,
        [4.0; 3],
    );
    // 40 pixels x 64 spp: each row is traced as two wavefronts (32 + 8 pixels).
    let cam = camera(
        40,
        18,
        look_at(Vector3::new(1.2, -1.0, 0.3), Vector3::zeros()),
    );
    let settings = RenderSettings {
        spp: 64,
        max_depth: 6,
        rr_depth: 3,
        seed: 9,
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut backends = vec![Backend::Obvhs];
    if cfg!(feature = "embree") {
        backends.push(Backend::Embree); // its fast batches are 16-wide packets
    }
    for backend in backends {
        let caster = build(backend, &scene.mesh).unwrap();
        let a = one.install(|| render(&scene, caster.as_ref(), &cam, &settings));
        let b = two.install(|| render(&scene, caster.as_ref(), &cam, &settings));
        assert!(a == b, "{backend}: the image depends on the thread count");
        let c = render(
            &scene,
            caster.as_ref(),
            &cam,
            &RenderSettings {
                seed: 10,
                ..settings
            },
        );
        assert!(a.color != c.color, "another seed must give another image");
        assert!(
            a.color.iter().any(|p| p[0] > 0.0),
            "the test scene must not be black"
        );
        assert!(a.color.iter().flatten().all(|x| x.is_finite() && *x >= 0.0));
    }
}

#[test]
fn bad_geometry_never_gives_a_nan_pixel() {
    // A room, then a mesh with a NaN vertex, zero-area triangles, normals that are NaN
    // or zero, UVs that are infinite, and a textured plastic and a cut-out on it.
    let mut scene = crate::fixtures::scenes::cornell();
    let tex = scene.add_texture(crate::fixtures::scenes::checker_texture(8, 2));
    let bad = crate::scene::ShadedMesh {
        mesh: TriangleMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [0.5, 0.0, 0.0],
                [0.5, 0.0, 0.5],
                [f32::NAN, 0.0, 0.0],
                [0.25, 0.0, 0.25],
            ],
            triangles: vec![[0, 1, 2], [0, 1, 3], [0, 0, 1], [4, 4, 4], [0, 2, 4]],
        },
        normals: vec![
            [f32::NAN; 3],
            [0.0; 3],
            [0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
        ],
        uvs: vec![
            [f32::INFINITY, 0.0],
            [0.5, f32::NAN],
            [1.0, 1.0],
            [0.0, 0.0],
            [1e30, -1e30],
        ],
    };
    let id = nalgebra::Matrix4::identity();
    scene.add_instance(
        &bad,
        &id,
        Material::plastic([0.8; 3], 0.3).with_color_map(tex),
        9,
    );
    scene.add_instance(
        &bad,
        &nalgebra::Matrix4::new_translation(&Vector3::new(-0.6, 0.0, 0.0)),
        Material::diffuse([0.8; 3]).with_alpha_map(tex),
        10,
    );
    assert_eq!(scene.skipped_triangles, 2);
    scene.validate().unwrap();
    let caster = build(Backend::Obvhs, &scene.mesh).unwrap();
    let cam = camera(
        32,
        24,
        look_at(Vector3::new(0.2, -1.5, 0.2), Vector3::new(0.0, 0.0, 0.2)),
    );
    let settings = RenderSettings {
        spp: 4,
        ..RenderSettings::default()
    };
    let out = render(&scene, caster.as_ref(), &cam, &settings);
    assert!(
        out.color
            .iter()
            .flatten()
            .all(|x| x.is_finite() && *x >= 0.0)
    );
    assert!(out.normal.iter().flatten().all(|x| x.is_finite()));
    assert!(
        out.instance.contains(&9),
        "the bad mesh's valid triangles are visible"
    );
}
