//! The Sim-RGBD scene recipe (METHOD.md §6): a closed room (the outer 10 x 10 x 5 m
//! box: floor, walls and ceiling of random materials, a few windows onto a dim
//! environment), N objects at positions uniform between the outer and the inner
//! (6 x 6 x 3 m) box, each randomly rotated (uniform over SO(3)) and scaled (longest
//! side uniform in a range), no collision checks, and 1-4 ceiling area lights with
//! random intensity and colour. World z is up; the origin is the boxes' centre.

use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::accel::TriangleMesh;
use render::materials::{Bsdf, RoughPlastic};
use render::sampler::hash64;
use render::scene::{Material, Scene};

use crate::objects::materials::{random_color, random_texture};
use crate::objects::{LoadError, ObjectLibrary};

/// Recipe parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecipeConfig {
    /// Objects per scene (paper: 400).
    pub objects: u32,
    /// Range of an object's longest side, metres.
    pub object_size_m: [f64; 2],
    /// Half-extents of the outer box (the room), metres.
    pub outer_half_m: [f64; 3],
    /// Half-extents of the inner box (no object centres), metres.
    pub inner_half_m: [f64; 3],
    /// Skip objects that fail to load (else the scene fails).
    pub skip_bad_objects: bool,
}

impl Default for RecipeConfig {
    fn default() -> Self {
        RecipeConfig {
            objects: 400,
            object_size_m: [0.3, 1.2],
            outer_half_m: [5.0, 5.0, 2.5],
            inner_half_m: [3.0, 3.0, 1.5],
            skip_bad_objects: true,
        }
    }
}

/// A rectangular ceiling light facing down.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CeilingLight {
    /// Centre, metres.
    pub centre_m: [f64; 3],
    /// Size along x and y, metres.
    pub size_m: [f64; 2],
    /// Emitted radiance (linear RGB).
    pub radiance: [f32; 3],
}

/// A placed object, for the scene record.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlacedObject {
    /// Instance id in the instance images.
    pub instance: u32,
    /// Category.
    pub category: String,
    /// Source file or procedural id.
    pub source: String,
    /// Centre, metres.
    pub position_m: [f64; 3],
    /// Rotation as a unit quaternion `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
    /// Longest side, metres.
    pub size_m: f64,
}

/// A built scene: geometry without lights, the lights, and what was placed.
pub struct SceneSetup {
    /// Room and objects (lights are added per frame, see [`with_lights`]).
    pub scene: Scene,
    /// The scene's base lighting.
    pub lights: Vec<CeilingLight>,
    /// The objects.
    pub objects: Vec<PlacedObject>,
    /// Objects that failed to load and were skipped (`path: reason`).
    pub skipped: Vec<String>,
}

/// Instance ids: 1 floor, 2 walls, 3 ceiling, 4 lights, objects from 10.
pub const FIRST_OBJECT_INSTANCE: u32 = 10;

fn room_material(
    rng: &mut ChaCha8Rng,
    scene: &mut Scene,
    label: &str,
    lo: f32,
    hi: f32,
) -> Material {
    if rng.random::<f32>() < 0.5 {
        // Room textures stay in the requested brightness range.
        let id = scene.add_texture(random_texture(rng, label, [lo, hi]));
        let m = Material::diffuse([1.0; 3]).with_color_map(id);
        if rng.random::<f32>() < 0.3 {
            Material {
                bsdf: Bsdf::RoughPlastic(RoughPlastic {
                    alpha: rng.random_range(0.15..0.5),
                    ior: 1.5,
                }),
                ..m
            }
        } else {
            m
        }
    } else {
        Material::diffuse(random_color(rng, lo, hi))
    }
}

/// One axis-aligned face of the room as a grid of 1 m cells facing `inward`, with
/// `holes` cells left out (windows); UVs in metres / 2.
fn grid_face(
    origin: [f64; 3],
    du: [f64; 3],
    dv: [f64; 3],
    nu: u32,
    nv: u32,
    holes: &[(u32, u32)],
) -> render::scene::ShadedMesh {
    let mut m = render::scene::ShadedMesh::default();
    for i in 0..nu {
        for j in 0..nv {
            if holes.contains(&(i, j)) {
                continue;
            }
            let base = m.mesh.positions.len() as u32;
            for (a, b) in [(0, 0), (1, 0), (1, 1), (0, 1)] {
                let (u, v) = (f64::from(i + a), f64::from(j + b));
                let p: [f64; 3] = std::array::from_fn(|k| origin[k] + du[k] * u + dv[k] * v);
                m.mesh.positions.push(p.map(|x| x as f32));
                m.uvs.push([(u / 2.0) as f32, (v / 2.0) as f32]);
            }
            m.mesh.triangles.push([base, base + 1, base + 2]);
            m.mesh.triangles.push([base, base + 2, base + 3]);
        }
    }
    m
}

/// Builds scene `index` of a dataset with `seed`.
pub fn build_scene(
    config: &RecipeConfig,
    library: &dyn ObjectLibrary,
    seed: u64,
    index: u32,
) -> Result<SceneSetup, LoadError> {
    let mut rng = ChaCha8Rng::seed_from_u64(hash64(&[seed, 0x726f6f6d, u64::from(index)]));
    let mut scene = Scene::default();
    build_room(config, &mut rng, &mut scene);
    let (objects, skipped) = place_objects(config, library, seed, index, &mut scene)?;
    let lights = ceiling_lights(config, &mut rng);
    Ok(SceneSetup {
        scene,
        lights,
        objects,
        skipped,
    })
}

/// The room: floor, ceiling and four walls facing inwards (0-2 windows in all), and
/// the dim environment seen through the windows.
fn build_room(config: &RecipeConfig, rng: &mut ChaCha8Rng, scene: &mut Scene) {
    let [hx, hy, hz] = config.outer_half_m;
    let (nx, ny, nz) = (
        (2.0 * hx).round() as u32,
        (2.0 * hy).round() as u32,
        (2.0 * hz).round() as u32,
    );
    let id = Matrix4::identity();
    // Floor (z = -hz, facing up), ceiling (facing down).
    let floor = room_material(rng, scene, "floor", 0.1, 0.7);
    let f = grid_face(
        [-hx, -hy, -hz],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        nx,
        ny,
        &[],
    );
    scene.add_instance(&f, &id, floor, 1);
    let ceiling = Material::diffuse(random_color(rng, 0.6, 0.9));
    let c = grid_face(
        [-hx, -hy, hz],
        [0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0],
        ny,
        nx,
        &[],
    );
    scene.add_instance(&c, &id, ceiling, 3);
    // Walls, each facing inwards, with 0-2 windows (2 x 1 m) in all.
    let wall = room_material(rng, scene, "wall", 0.3, 0.85);
    let windows = rng.random_range(0..3u32);
    let window_walls: Vec<u32> = (0..windows).map(|_| rng.random_range(0..4u32)).collect();
    // (origin, up, along, cells along) of each wall.
    type Wall = ([f64; 3], [f64; 3], [f64; 3], u32);
    let faces: [Wall; 4] = [
        ([-hx, -hy, -hz], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], nx), // y = -hy, facing +y
        ([hx, hy, -hz], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], nx),  // y = +hy
        ([-hx, hy, -hz], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], ny), // x = -hx
        ([hx, -hy, -hz], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], ny),  // x = +hx
    ];
    for (w, (o, du, dv, n)) in faces.iter().enumerate() {
        let mut holes = Vec::new();
        for _ in window_walls.iter().filter(|&&k| k == w as u32) {
            let (i, j) = (
                rng.random_range(1..nz.saturating_sub(2).max(2)),
                rng.random_range(1..n.saturating_sub(2).max(2)),
            );
            holes.extend([(i, j), (i, j + 1)]);
        }
        let g = grid_face(*o, *du, *dv, nz, *n, &holes);
        scene.add_instance(&g, &id, wall, 2);
    }
    let tint = random_color(rng, 0.8, 1.0);
    let dim = rng.random_range(0.02f32..0.1);
    scene.environment = tint.map(|t| t * dim);
}

/// Draws `config.objects` objects from `library` (a draw that fails to load is skipped,
/// and recorded once per message, when the recipe allows it) and places each at a
/// uniform position between the boxes, rotated and scaled. Returns the placed objects
/// and the skipped messages.
fn place_objects(
    config: &RecipeConfig,
    library: &dyn ObjectLibrary,
    seed: u64,
    index: u32,
    scene: &mut Scene,
) -> Result<(Vec<PlacedObject>, Vec<String>), LoadError> {
    let mut objects = Vec::new();
    let mut skipped = Vec::new();
    let mut draw = 0u32;
    while objects.len() < config.objects as usize {
        if draw >= 2 * config.objects + 10 {
            return Err(LoadError::new(
                std::path::Path::new(&library.describe()),
                format!(
                    "scene {index}: more than half of the object draws failed ({} distinct files skipped)",
                    skipped.len()
                ),
            ));
        }
        let mut orng = ChaCha8Rng::seed_from_u64(hash64(&[
            seed,
            0x706c6163,
            u64::from(index),
            u64::from(draw),
        ]));
        let obj = match library.object(seed, index, draw) {
            Ok(o) => o,
            Err(e) if config.skip_bad_objects => {
                let e = e.to_string();
                if !skipped.contains(&e) {
                    log::warn!("skipping object: {e}");
                    skipped.push(e);
                }
                draw += 1;
                continue;
            }
            Err(e) => return Err(e),
        };
        draw += 1;
        let position = loop {
            let p: [f64; 3] = std::array::from_fn(|k| {
                orng.random_range(-config.outer_half_m[k]..config.outer_half_m[k])
            });
            if (0..3).any(|k| p[k].abs() > config.inner_half_m[k]) {
                break p;
            }
        };
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            gauss(&mut orng),
            gauss(&mut orng),
            gauss(&mut orng),
            gauss(&mut orng),
        ));
        let size = orng.random_range(config.object_size_m[0]..=config.object_size_m[1]);
        let instance = FIRST_OBJECT_INSTANCE + objects.len() as u32;
        let m = Matrix4::new_translation(&Vector3::from(position))
            * q.to_homogeneous()
            * Matrix4::new_scaling(size);
        let base = scene.textures.len() as u32;
        scene.textures.extend(obj.textures.iter().cloned());
        for part in &obj.parts {
            let mut material = part.material;
            material.color_map = material.color_map.map(|t| t + base);
            material.alpha_map = material.alpha_map.map(|t| t + base);
            scene.add_instance(&part.mesh, &m, material, instance);
        }
        objects.push(PlacedObject {
            instance,
            category: obj.category.clone(),
            source: obj.source.clone(),
            position_m: position,
            rotation_wxyz: [q.w, q.i, q.j, q.k],
            size_m: size,
        });
    }
    Ok((objects, skipped))
}

/// The scene's 1-4 ceiling lights, their total power shared among them.
fn ceiling_lights(config: &RecipeConfig, rng: &mut ChaCha8Rng) -> Vec<CeilingLight> {
    let [hx, hy, hz] = config.outer_half_m;
    let count = rng.random_range(1..5u32);
    let mut lights = Vec::new();
    for _ in 0..count {
        let size = [rng.random_range(0.5..1.5), rng.random_range(0.5..1.5)];
        let centre = [
            rng.random_range(-(hx - 1.0)..(hx - 1.0)),
            rng.random_range(-(hy - 1.0)..(hy - 1.0)),
            hz - 0.01,
        ];
        let warm = rng.random::<f32>();
        let color = [1.0, 0.85 + 0.1 * warm, 0.7 + 0.3 * warm];
        let intensity = rng.random_range(25.0f32..75.0) / count as f32;
        lights.push(CeilingLight {
            centre_m: centre,
            size_m: size,
            radiance: color.map(|c| c * intensity),
        });
    }
    lights
}

/// A standard normal number (Box-Muller).
pub fn gauss(rng: &mut impl Rng) -> f64 {
    let u: f64 = rng.random_range(f64::EPSILON..1.0);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// The lights as emissive triangles (facing down), for appending after the base scene.
pub fn light_mesh(lights: &[CeilingLight]) -> (TriangleMesh, Vec<[f32; 3]>) {
    let mut m = TriangleMesh::default();
    let mut emission = Vec::new();
    for l in lights {
        let [cx, cy, cz] = l.centre_m;
        let [sx, sy] = l.size_m.map(|s| s / 2.0);
        let base = m.positions.len() as u32;
        for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            m.positions
                .push([(cx + a * sx) as f32, (cy + b * sy) as f32, cz as f32]);
        }
        // Clockwise seen from above: the normal points down.
        m.triangles.push([base, base + 2, base + 1]);
        m.triangles.push([base, base + 3, base + 2]);
        emission.extend([l.radiance; 2]);
    }
    (m, emission)
}

/// `base` with `lights` appended as its last triangles (material: black diffuse).
pub fn with_lights(base: &Scene, lights: &[CeilingLight]) -> Scene {
    let mut s = base.clone();
    let (mesh, emission) = light_mesh(lights);
    for (t, e) in mesh.triangles.iter().zip(&emission) {
        let one = TriangleMesh {
            positions: t.map(|k| mesh.positions[k as usize]).to_vec(),
            triangles: vec![[0, 1, 2]],
        };
        s.add(&one, Material::diffuse([0.0; 3]), 4, *e);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::procedural::ProceduralLibrary;

    #[test]
    fn recipe_places_objects_in_the_shell_and_is_deterministic() {
        let cfg = RecipeConfig {
            objects: 40,
            ..RecipeConfig::default()
        };
        let lib = ProceduralLibrary::new();
        let a = build_scene(&cfg, &lib, 3, 1).unwrap();
        let b = build_scene(&cfg, &lib, 3, 1).unwrap();
        assert_eq!(a.objects, b.objects);
        assert_eq!(a.scene.mesh, b.scene.mesh);
        assert_eq!(a.objects.len(), 40);
        for o in &a.objects {
            let p = o.position_m;
            assert!((0..3).all(|k| p[k].abs() <= cfg.outer_half_m[k]));
            assert!(
                (0..3).any(|k| p[k].abs() > cfg.inner_half_m[k]),
                "{p:?} inside the inner box"
            );
        }
        let c = build_scene(&cfg, &lib, 3, 2).unwrap();
        assert_ne!(a.objects, c.objects);
        assert!(!a.lights.is_empty() && a.lights.len() <= 4);
        let lit = with_lights(&a.scene, &a.lights);
        lit.validate().unwrap();
        assert_eq!(
            lit.mesh.triangles.len(),
            a.scene.mesh.triangles.len() + 2 * a.lights.len()
        );
        // Light normals point down.
        let last = lit.mesh.triangles.len() - 1;
        let [p, q, r] = lit
            .mesh
            .corners(last)
            .map(|v| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])));
        assert!((q - p).cross(&(r - p)).z < 0.0);
    }
}
