//! Small analytic-friendly scenes for tests and cross-checks.

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::accel::TriangleMesh;
use crate::clutter::{subdivided_cube, uv_sphere};
use crate::scene::{EnvironmentMap, Material, Scene, ShadedMesh};
use crate::texture::Texture;

fn transform(mesh: &TriangleMesh, scale: [f32; 3], offset: [f32; 3], flip: bool) -> TriangleMesh {
    TriangleMesh {
        positions: mesh
            .positions
            .iter()
            .map(|p| [0, 1, 2].map(|k| p[k] * scale[k] + offset[k]))
            .collect(),
        triangles: mesh
            .triangles
            .iter()
            .map(|t| if flip { [t[0], t[2], t[1]] } else { *t })
            .collect(),
    }
}

/// A Cornell-box-like room (4 x 4 x 3 m, walls facing inwards: grey, red and green),
/// a 1 x 1 m ceiling light facing down, a grey box and a blue sphere.
pub fn cornell() -> Scene {
    let mut s = Scene::default();
    let room = transform(&subdivided_cube(4), [2.0, 2.0, 1.5], [0.0, 0.0, 0.0], true);
    // Split the room by wall so the side walls get their colours.
    let (mut grey, mut red, mut green) = (
        TriangleMesh::default(),
        TriangleMesh::default(),
        TriangleMesh::default(),
    );
    for i in 0..room.triangles.len() {
        let [a, b, c] = room.corners(i);
        let cx = (a[0] + b[0] + c[0]) / 3.0;
        let target = if cx < -1.99 {
            &mut red
        } else if cx > 1.99 {
            &mut green
        } else {
            &mut grey
        };
        let base = target.positions.len() as u32;
        target.positions.extend([a, b, c]);
        target.triangles.push([base, base + 1, base + 2]);
    }
    s.add(&grey, Material::diffuse([0.7, 0.7, 0.7]), 1, [0.0; 3]);
    s.add(&red, Material::diffuse([0.6, 0.1, 0.1]), 2, [0.0; 3]);
    s.add(&green, Material::diffuse([0.1, 0.6, 0.1]), 3, [0.0; 3]);
    let light = TriangleMesh {
        positions: vec![
            [-0.5, -0.5, 1.45],
            [-0.5, 0.5, 1.45],
            [0.5, 0.5, 1.45],
            [0.5, -0.5, 1.45],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    s.add(&light, Material::diffuse([0.0; 3]), 4, [8.0, 7.5, 7.0]);
    s.add(
        &transform(
            &subdivided_cube(2),
            [0.4, 0.4, 0.6],
            [-0.6, 0.5, -0.9],
            false,
        ),
        Material::diffuse([0.5, 0.5, 0.45]),
        5,
        [0.0; 3],
    );
    s.add(
        &transform(&uv_sphere(16, 32), [0.45; 3], [0.7, -0.3, -1.05], false),
        Material::diffuse([0.2, 0.3, 0.7]),
        6,
        [0.0; 3],
    );
    s
}

/// [`cornell`] with glossy objects: the box a GGX conductor of roughness 0.5, the
/// sphere one of roughness 0.15 (a gold-like tint).
pub fn cornell_glossy() -> Scene {
    let mut s = cornell();
    s.materials[4] = Material::conductor([0.8, 0.8, 0.8], 0.5);
    s.materials[5] = Material::conductor([0.95, 0.75, 0.35], 0.15);
    s
}

/// A camera position in the Cornell room looking at its centre.
pub fn cornell_eye() -> Vector3<f64> {
    Vector3::new(0.0, -1.9, 0.2)
}

/// A checkerboard texture of `n x n` squares over `size x size` texels with a colour
/// ramp across it (vertically asymmetric, so a flipped `v` shows), sRGB-encoded.
pub fn checker_texture(size: u32, n: u32) -> Texture {
    let mut rgba = Vec::with_capacity((size * size * 4) as usize);
    for y in 0..size {
        for x in 0..size {
            let on = ((x * n / size) + (y * n / size)).is_multiple_of(2);
            let ramp = (255 * y / size.max(1)) as u8;
            let c = if on {
                [230, ramp, 40]
            } else {
                [30, 60, 255 - ramp]
            };
            rgba.extend_from_slice(&[c[0], c[1], c[2], 255]);
        }
    }
    Texture::from_srgb8(size, size, &rgba, "checker").expect("sizes match")
}

/// A unit UV sphere with smooth vertex normals and spherical UVs.
pub fn smooth_sphere(rings: u32, segments: u32) -> ShadedMesh {
    let mesh = uv_sphere(rings, segments);
    let normals = mesh.positions.clone();
    let uvs = mesh
        .positions
        .iter()
        .map(|p| {
            let u = f64::from(p[1]).atan2(f64::from(p[0])) / (2.0 * std::f64::consts::PI);
            let v = f64::from(p[2]).clamp(-1.0, 1.0).acos() / std::f64::consts::PI;
            [(u + 0.5) as f32, v as f32]
        })
        .collect();
    ShadedMesh { mesh, normals, uvs }
}

/// [`cornell`] with the renderer's other features: the box a rough plastic (alpha
/// 0.2), the sphere a smooth-shaded textured rough plastic (alpha 0.35) added as an
/// instance with its own transform, a textured painting on the back wall, and a small
/// sphere light next to the ceiling light.
pub fn cornell_textured() -> Scene {
    let mut s = cornell();
    s.materials[4] = Material::plastic([0.7, 0.2, 0.15], 0.2);
    // Replace the sphere (material 5) by a smooth instance.
    let sphere_material = 5u32;
    let keep: Vec<usize> = (0..s.mesh.triangles.len())
        .filter(|&t| s.material_of[t] != sphere_material)
        .collect();
    s.mesh.triangles = keep.iter().map(|&t| s.mesh.triangles[t]).collect();
    s.material_of = keep.iter().map(|&t| s.material_of[t]).collect();
    s.instance_of = keep.iter().map(|&t| s.instance_of[t]).collect();
    s.emission_of = keep.iter().map(|&t| s.emission_of[t]).collect();
    let tex = s.add_texture(checker_texture(64, 8));
    let world_from_sphere = Matrix4::new_translation(&Vector3::new(0.7, -0.3, -1.05))
        * Matrix4::from_diagonal(&nalgebra::Vector4::new(0.45, 0.45, 0.45, 1.0));
    s.add_instance(
        &smooth_sphere(24, 48),
        &world_from_sphere,
        Material::plastic([1.0; 3], 0.35).with_color_map(tex),
        6,
    );
    let painting = ShadedMesh {
        mesh: TriangleMesh {
            positions: vec![
                [-1.0, 1.99, -0.2],
                [0.4, 1.99, -0.2],
                [0.4, 1.99, 0.9],
                [-1.0, 1.99, 0.9],
            ],
            triangles: vec![[0, 2, 1], [0, 3, 2]],
        },
        normals: vec![],
        // Top-left of the image at the top-left corner seen from the room.
        uvs: vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
    };
    let tex2 = s.add_texture(checker_texture(32, 4));
    s.add_instance(
        &painting,
        &Matrix4::identity(),
        Material::diffuse([0.9; 3]).with_color_map(tex2),
        7,
    );
    s.add_sphere_light([-1.2, -0.8, 1.1], 0.12, [6.0, 5.0, 3.0], 8);
    s
}

/// An open scene under an image environment (a sky-like gradient with a bright
/// patch, lat-long): a floor and two spheres, no area lights.
pub fn open_sky() -> Scene {
    let mut s = Scene::default();
    let (w, h) = (64u32, 32u32);
    let mut texels = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let up = 1.0 - y as f32 / h as f32;
            let sun = if (20..26).contains(&x) && (6..10).contains(&y) {
                8.0
            } else {
                0.0
            };
            texels.push([
                0.3 + 0.5 * up + sun,
                0.4 + 0.4 * up + sun,
                0.6 + 0.4 * up + sun * 0.8,
                1.0,
            ]);
        }
    }
    let env = s.add_texture(Texture::linear(w, h, texels, "sky"));
    // The environment's y is up; the world's z is up: rotate world z to env y.
    s.environment = [1.0; 3];
    s.environment_map = Some(EnvironmentMap {
        texture: env,
        env_from_world: Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
    });
    let floor = TriangleMesh {
        positions: vec![
            [-3.0, -3.0, -1.0],
            [3.0, -3.0, -1.0],
            [3.0, 3.0, -1.0],
            [-3.0, 3.0, -1.0],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    s.add(&floor, Material::diffuse([0.5, 0.5, 0.5]), 1, [0.0; 3]);
    let place = |x: f64, r: f64| {
        Matrix4::new_translation(&Vector3::new(x, 0.3, -1.0 + r))
            * Matrix4::from_diagonal(&nalgebra::Vector4::new(r, r, r, 1.0))
    };
    s.add_instance(
        &smooth_sphere(24, 48),
        &place(-0.6, 0.5),
        Material::diffuse([0.7, 0.3, 0.2]),
        2,
    );
    s.add_instance(
        &smooth_sphere(24, 48),
        &place(0.7, 0.4),
        Material::conductor([0.9, 0.9, 0.9], 0.2),
        3,
    );
    s
}
