//! Random materials and small procedural textures for Sim-RGBD objects and rooms:
//! textured diffuse (wood grain, tiles, fabric, marble-like noise), plain diffuse,
//! glossy plastic and metal.

use rand::Rng;
use render::materials::{Bsdf, RoughPlastic};
use render::scene::Material;
use render::texture::Texture;

/// Texture size of the procedural textures, texels.
const SIZE: u32 = 64;

/// A colour with each channel uniform in [lo, hi] (linear).
pub fn random_color(rng: &mut impl Rng, lo: f32, hi: f32) -> [f32; 3] {
    [0; 3].map(|_| rng.random_range(lo..=hi))
}

/// Value noise on a `cells x cells` lattice, bilinear, tiling, in [0, 1].
struct ValueNoise {
    lattice: Vec<f32>,
    cells: u32,
}

fn value_noise(rng: &mut impl Rng, cells: u32) -> ValueNoise {
    ValueNoise {
        lattice: (0..cells * cells).map(|_| rng.random()).collect(),
        cells,
    }
}

impl ValueNoise {
    fn at(&self, x: f32, y: f32) -> f32 {
        let (lattice, cells) = (&self.lattice, self.cells);
        let (fx, fy) = (x * cells as f32, y * cells as f32);
        let (i, j) = (fx.floor() as i64, fy.floor() as i64);
        let (tx, ty) = (fx - fx.floor(), fy - fy.floor());
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let c = cells as i64;
        let at = |a: i64, b: i64| lattice[(b.rem_euclid(c) * c + a.rem_euclid(c)) as usize];
        let top = at(i, j) * (1.0 - sx) + at(i + 1, j) * sx;
        let bottom = at(i, j + 1) * (1.0 - sx) + at(i + 1, j + 1) * sx;
        top * (1.0 - sy) + bottom * sy
    }
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|k| a[k] * (1.0 - t) + b[k] * t)
}

/// A procedural texture: one of wood, tiles, fabric, marble, with its linear colours
/// mapped from [0, 1] onto `brightness` and stored as 8-bit sRGB (as an image file
/// would hold it).
pub fn random_texture(rng: &mut impl Rng, label: &str, brightness: [f32; 2]) -> Texture {
    let [lo, hi] = brightness;
    let kind = rng.random_range(0..4u32);
    let a = random_color(rng, 0.05, 0.8);
    let b = mix3(a, random_color(rng, 0.05, 0.9), rng.random_range(0.3..0.8));
    let noise = value_noise(rng, 8);
    let fine = value_noise(rng, 32);
    let stripes = rng.random_range(4.0f32..16.0);
    let tiles = rng.random_range(2..6u32);
    let mut texels = Vec::with_capacity((SIZE * SIZE) as usize);
    for y in 0..SIZE {
        for x in 0..SIZE {
            let (u, v) = (
                (x as f32 + 0.5) / SIZE as f32,
                (y as f32 + 0.5) / SIZE as f32,
            );
            let t = match kind {
                0 => {
                    // Wood: warped stripes.
                    let w = (u * stripes + 2.0 * noise.at(u, v)) * std::f32::consts::TAU;
                    0.5 + 0.5 * w.sin() * (0.7 + 0.3 * fine.at(u, v))
                }
                1 => {
                    // Tiles with grout lines.
                    let (tu, tv) = ((u * tiles as f32).fract(), (v * tiles as f32).fract());
                    let grout = tu < 0.06 || tv < 0.06;
                    if grout { 1.0 } else { 0.15 * fine.at(u, v) }
                }
                2 => fine.at(u, v) * 0.6 + 0.4 * noise.at(u, v),
                _ => {
                    let m = (u * 6.0 + 4.0 * noise.at(u, v)) * std::f32::consts::TAU;
                    (0.5 + 0.5 * m.sin()).powf(3.0)
                }
            };
            let c = mix3(a, b, t.clamp(0.0, 1.0)).map(|c| lo + (hi - lo) * c);
            texels.push([c[0], c[1], c[2], 1.0]);
        }
    }
    Texture::srgb8_from_linear(SIZE, SIZE, &texels, &format!("procedural:{label}"))
}

/// A random object material: 40 % textured diffuse, 20 % plain diffuse, 25 % rough
/// plastic (glossy), 15 % rough metal. A texture, if any, is pushed onto `textures`
/// and referenced by index.
pub fn random_material(rng: &mut impl Rng, textures: &mut Vec<Texture>, label: &str) -> Material {
    let r: f32 = rng.random();
    if r < 0.4 {
        textures.push(random_texture(rng, label, [0.0, 1.0]));
        let base = Material::diffuse([1.0; 3]).with_color_map((textures.len() - 1) as u32);
        if rng.random::<f32>() < 0.3 {
            // Some textured surfaces are varnished.
            Material {
                bsdf: Bsdf::RoughPlastic(RoughPlastic {
                    alpha: rng.random_range(0.1..0.5),
                    ior: 1.5,
                }),
                ..base
            }
        } else {
            base
        }
    } else if r < 0.6 {
        Material::diffuse(random_color(rng, 0.05, 0.85))
    } else if r < 0.85 {
        Material::plastic(random_color(rng, 0.05, 0.85), rng.random_range(0.05..0.5))
    } else {
        const METALS: [[f32; 3]; 5] = [
            [0.91, 0.92, 0.92], // aluminium-like
            [0.95, 0.64, 0.54], // copper-like
            [1.0, 0.78, 0.34],  // gold-like
            [0.56, 0.57, 0.58], // iron-like
            [0.97, 0.96, 0.91], // silver-like
        ];
        Material::conductor(
            METALS[rng.random_range(0..METALS.len())],
            rng.random_range(0.05..0.45),
        )
    }
}
