//! The built-in library of ShapeNet-style objects: twelve parametric categories
//! (chair, table, sofa, bed, cabinet, shelf, lamp, monitor, mug, bottle, vase, crate,
//! plant), each drawn with its own proportions, part counts and materials from a seed,
//! so every draw is a different instance. Units are metres at a typical size; the
//! recipe rescales.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::scene::ShadedMesh;

use super::shapes::{append, cuboid, cylinder, ellipsoid, lathe, place, torus};
use super::{LoadError, Object, ObjectLibrary, Part};
use crate::objects::materials::random_material;

/// The categories, in draw order.
pub const CATEGORIES: [&str; 13] = [
    "chair", "table", "sofa", "bed", "cabinet", "shelf", "lamp", "monitor", "mug", "bottle",
    "vase", "crate", "plant",
];

/// The procedural library (optionally restricted to some categories).
#[derive(Debug)]
pub struct ProceduralLibrary {
    categories: Vec<&'static str>,
}

/// A category that is not one of [`CATEGORIES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown category {0:?} (known: {known})", known = CATEGORIES.join(", "))]
pub struct UnknownCategory(pub String);

impl ProceduralLibrary {
    /// Every category.
    pub fn new() -> Self {
        ProceduralLibrary {
            categories: CATEGORIES.to_vec(),
        }
    }

    /// Only `names` (each must be one of [`CATEGORIES`]).
    pub fn with_categories(names: &[String]) -> Result<Self, UnknownCategory> {
        let mut categories = Vec::new();
        for n in names {
            let c = CATEGORIES
                .iter()
                .find(|c| **c == n.as_str())
                .ok_or_else(|| UnknownCategory(n.clone()))?;
            categories.push(*c);
        }
        Ok(ProceduralLibrary { categories })
    }
}

impl Default for ProceduralLibrary {
    fn default() -> Self {
        Self::new()
    }
}

/// Parts in material slots: `slots[i]` gathers every mesh that shares material `i`.
struct Builder {
    slots: Vec<ShadedMesh>,
}

impl Builder {
    fn new(n: usize) -> Self {
        Builder {
            slots: vec![ShadedMesh::default(); n],
        }
    }
    fn add(&mut self, slot: usize, mesh: &ShadedMesh) {
        append(&mut self.slots[slot], mesh, &place([0.0; 3], [1.0; 3]));
    }
    fn add_at(&mut self, slot: usize, mesh: &ShadedMesh, centre: [f64; 3], scale: [f64; 3]) {
        append(&mut self.slots[slot], mesh, &place(centre, scale));
    }
}

fn legs(b: &mut Builder, slot: usize, w: f64, d: f64, h: f64, t: f64, round: bool) {
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let c = [sx * (w / 2.0 - t), sy * (d / 2.0 - t), 0.0];
        if round {
            b.add_at(slot, &cylinder(t / 2.0, h, 12), c, [1.0; 3]);
        } else {
            b.add(slot, &cuboid([t, t, h], [c[0], c[1], h / 2.0]));
        }
    }
}

fn build(category: &str, rng: &mut ChaCha8Rng) -> Builder {
    match category {
        "chair" => chair(rng),
        "table" => table(rng),
        "sofa" => sofa(rng),
        "bed" => bed(rng),
        "cabinet" => cabinet(rng),
        "shelf" => shelf(rng),
        "lamp" => lamp(rng),
        "monitor" => monitor(rng),
        "mug" => mug(rng),
        "bottle" => bottle(rng),
        "vase" => vase(rng),
        "crate" => crate_box(rng),
        _ => plant(rng),
    }
}

/// A chair.
fn chair(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, d, h, t) = (r(0.4, 0.6), r(0.4, 0.6), r(0.4, 0.5), r(0.03, 0.06));
    let round = r(0.0, 1.0) < 0.5;
    legs(&mut b, 0, w, d, h, t, round);
    b.add(1, &cuboid([w, d, r(0.04, 0.1)], [0.0, 0.0, h]));
    let back = r(0.35, 0.6);
    b.add(
        1,
        &cuboid([w, r(0.03, 0.08), back], [0.0, d / 2.0, h + back / 2.0]),
    );
    b
}

/// A table.
fn table(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, d, h) = (r(0.8, 1.8), r(0.6, 1.0), r(0.65, 0.8));
    let top = r(0.03, 0.06);
    if r(0.0, 1.0) < 0.3 {
        b.add_at(0, &cylinder(r(0.04, 0.08), h, 16), [0.0; 3], [1.0; 3]);
        b.add_at(0, &cylinder(w.min(d) * 0.3, 0.03, 24), [0.0; 3], [1.0; 3]);
        b.add_at(
            1,
            &cylinder(w.min(d) / 2.0, top, 40),
            [0.0, 0.0, h],
            [1.0; 3],
        );
    } else {
        legs(&mut b, 0, w, d, h, r(0.04, 0.08), r(0.0, 1.0) < 0.4);
        b.add(1, &cuboid([w, d, top], [0.0, 0.0, h + top / 2.0]));
    }
    b
}

/// A sofa.
fn sofa(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, d, h) = (r(1.4, 2.2), r(0.8, 1.0), r(0.35, 0.45));
    b.add(0, &cuboid([w, d, h], [0.0, 0.0, h / 2.0]));
    let back = r(0.35, 0.5);
    b.add(
        0,
        &cuboid([w, 0.2, back], [0.0, d / 2.0 - 0.1, h + back / 2.0]),
    );
    for s in [-1.0, 1.0] {
        b.add(
            0,
            &cuboid([0.2, d, h * 0.6], [s * (w / 2.0 - 0.1), 0.0, h * 1.3]),
        );
    }
    let cushions = rng.random_range(2..4u32);
    for i in 0..cushions {
        let cw = (w - 0.4) / f64::from(cushions);
        let x = -w / 2.0 + 0.2 + cw * (f64::from(i) + 0.5);
        b.add(
            1,
            &ellipsoid([cw / 2.0, d * 0.35, 0.08], [x, -0.05, h + 0.05]),
        );
    }
    b
}

/// A bed.
fn bed(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(3);
    let (w, l) = (r(0.9, 1.8), r(1.9, 2.1));
    let h = r(0.25, 0.35);
    b.add(0, &cuboid([w, l, h], [0.0, 0.0, h / 2.0]));
    b.add(1, &cuboid([w * 0.98, l * 0.98, 0.2], [0.0, 0.0, h + 0.1]));
    b.add(0, &cuboid([w, 0.06, r(0.6, 1.0)], [0.0, l / 2.0, 0.4]));
    b.add(
        2,
        &ellipsoid([w * 0.3, 0.2, 0.07], [0.0, l / 2.0 - 0.3, h + 0.25]),
    );
    b
}

/// A cabinet.
fn cabinet(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, d, h) = (r(0.4, 1.2), r(0.35, 0.6), r(0.5, 1.8));
    b.add(0, &cuboid([w, d, h], [0.0, 0.0, h / 2.0]));
    let doors = rng.random_range(1..4u32);
    for i in 0..doors {
        let z = h * (f64::from(i) + 0.5) / f64::from(doors);
        b.add(1, &cuboid([0.12, 0.03, 0.03], [0.0, -d / 2.0 - 0.015, z]));
    }
    b
}

/// A shelf.
fn shelf(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, d, h) = (r(0.6, 1.2), r(0.25, 0.4), r(0.8, 2.0));
    let t = 0.03;
    for s in [-1.0, 1.0] {
        b.add(
            0,
            &cuboid([t, d, h], [s * (w / 2.0 - t / 2.0), 0.0, h / 2.0]),
        );
    }
    let boards = rng.random_range(3..6u32);
    for i in 0..boards {
        let z = h * f64::from(i) / f64::from(boards - 1);
        b.add(
            0,
            &cuboid([w, d, t], [0.0, 0.0, z.clamp(t / 2.0, h - t / 2.0)]),
        );
    }
    // Books on the boards.
    for i in 0..boards - 1 {
        let z = h * f64::from(i) / f64::from(boards - 1) + t / 2.0;
        let mut x = -w / 2.0 + t;
        while x < w / 2.0 - 0.1 {
            let (bw, bh) = (rng.random_range(0.02..0.06), rng.random_range(0.15..0.28));
            if rng.random::<f64>() < 0.8 {
                b.add(
                    1,
                    &cuboid([bw, d * 0.8, bh], [x + bw / 2.0, 0.0, z + bh / 2.0]),
                );
            }
            x += bw + 0.005;
        }
    }
    b
}

/// A lamp.
fn lamp(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let h = r(0.4, 1.6);
    b.add_at(0, &cylinder(r(0.08, 0.15), 0.03, 24), [0.0; 3], [1.0; 3]);
    b.add_at(0, &cylinder(0.012, h, 10), [0.0; 3], [1.0; 3]);
    let (r0, r1, sh) = (r(0.1, 0.25), r(0.05, 0.15), r(0.15, 0.3));
    let shade = lathe(&[(r0, 0.0), (r1, sh)], 32);
    b.add_at(1, &shade, [0.0, 0.0, h - sh * 0.5], [1.0; 3]);
    b
}

/// A monitor.
fn monitor(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (w, hs) = (r(0.45, 0.8), r(0.3, 0.5));
    b.add(0, &cuboid([r(0.15, 0.25), 0.18, 0.02], [0.0, 0.0, 0.01]));
    b.add(0, &cuboid([0.05, 0.03, 0.15], [0.0, 0.03, 0.09]));
    b.add(0, &cuboid([w, 0.04, hs], [0.0, 0.0, 0.17 + hs / 2.0]));
    b.add(
        1,
        &cuboid([w * 0.95, 0.005, hs * 0.92], [0.0, -0.022, 0.17 + hs / 2.0]),
    );
    b
}

/// A mug.
fn mug(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(1);
    let (rad, h) = (r(0.035, 0.05), r(0.08, 0.12));
    b.add_at(0, &cylinder(rad, h, 32), [0.0; 3], [1.0; 3]);
    let handle = torus(h * 0.3, 0.008, 24, 8);
    // The handle stands vertically on the side.
    let m = nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(rad, 0.0, h / 2.0))
        * nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Vector3::x_axis(),
            std::f64::consts::FRAC_PI_2,
        )
        .to_homogeneous();
    append(&mut b.slots[0], &handle, &m);
    b
}

/// A bottle.
fn bottle(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(2);
    let (rad, h) = (r(0.03, 0.05), r(0.2, 0.32));
    let neck = r(0.01, 0.018);
    let body = lathe(
        &[
            (0.001, 0.0),
            (rad, 0.002),
            (rad, h * 0.6),
            (neck, h * 0.8),
            (neck, h * 0.95),
            (0.001, h * 0.95),
        ],
        32,
    );
    b.add(0, &body);
    b.add_at(
        1,
        &cylinder(neck * 1.1, h * 0.06, 16),
        [0.0, 0.0, h * 0.94],
        [1.0; 3],
    );
    b
}

/// A vase.
fn vase(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(1);
    let h = r(0.25, 0.6);
    let (a, c, d) = (r(0.05, 0.12), r(0.08, 0.2), r(0.03, 0.1));
    let profile: Vec<(f64, f64)> = std::iter::once((0.001, 0.0))
        .chain((0..=12).map(|i| {
            let t = f64::from(i) / 12.0;
            let radius =
                a + (c - a) * (std::f64::consts::PI * t).sin() * (1.0 - t) + (d - a) * t * t;
            (radius.max(0.01), h * t)
        }))
        .collect();
    b.add(0, &lathe(&profile, 40));
    b
}

/// A crate.
fn crate_box(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    let mut b = Builder::new(1);
    let s = [r(0.3, 0.7), r(0.3, 0.7), r(0.25, 0.6)];
    b.add(0, &cuboid(s, [0.0, 0.0, s[2] / 2.0]));
    // Slats.
    for z in [0.2, 0.5, 0.8] {
        b.add(
            0,
            &cuboid([s[0] + 0.02, s[1] + 0.02, 0.04], [0.0, 0.0, s[2] * z]),
        );
    }
    b
}

/// A plant: a pot and a few leaves (every category not named above).
fn plant(rng: &mut ChaCha8Rng) -> Builder {
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    // Plant: a pot and a few leaves.
    let mut b = Builder::new(2);
    let (pr, ph) = (r(0.08, 0.18), r(0.12, 0.3));
    b.add(
        0,
        &lathe(&[(0.001, 0.0), (pr * 0.75, 0.0), (pr, ph), (0.001, ph)], 32),
    );
    let leaves = rng.random_range(4..9u32);
    for i in 0..leaves {
        let phi =
            std::f64::consts::TAU * f64::from(i) / f64::from(leaves) + rng.random_range(0.0..0.5);
        let len = rng.random_range(0.15..0.4);
        let tilt = rng.random_range(0.3..1.0);
        let leaf = ellipsoid([len / 2.0, 0.04, 0.006], [0.0; 3]);
        let m = nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(0.0, 0.0, ph))
            * nalgebra::Rotation3::from_euler_angles(0.0, -tilt, phi).to_homogeneous()
            * nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(len / 2.0, 0.0, 0.0));
        append(&mut b.slots[1], &leaf, &m);
    }
    b
}

/// One object of `category` from `seed`.
pub fn make(category: &str, seed: u64) -> Object {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let b = build(category, &mut rng);
    let mut textures = Vec::new();
    let parts = b
        .slots
        .into_iter()
        .filter(|m| !m.mesh.triangles.is_empty())
        .enumerate()
        .map(|(i, mesh)| {
            let mut material =
                random_material(&mut rng, &mut textures, &format!("{category}#{seed}/{i}"));
            if category == "plant" && i == 1 {
                material = render::scene::Material::diffuse([
                    rng.random_range(0.02..0.1),
                    rng.random_range(0.15..0.4),
                    rng.random_range(0.02..0.12),
                ]);
            }
            Part { mesh, material }
        })
        .collect();
    Object {
        category: category.into(),
        source: format!("procedural:{category}#{seed:016x}"),
        parts,
        textures,
    }
}

impl ObjectLibrary for ProceduralLibrary {
    fn describe(&self) -> String {
        format!(
            "procedural ({} categories: {})",
            self.categories.len(),
            self.categories.join(", ")
        )
    }

    fn object(&self, seed: u64, scene: u32, index: u32) -> Result<Object, LoadError> {
        let h = render::sampler::hash64(&[seed, 0x70726f63, u64::from(scene), u64::from(index)]);
        let category = self.categories[(h % self.categories.len() as u64) as usize];
        let mut o = make(category, h);
        o.normalize()
            .map_err(|m| LoadError::new(std::path::Path::new("procedural"), m.to_string()))?;
        Ok(o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_category_builds_valid_distinct_instances() {
        for c in CATEGORIES {
            let a = make(c, 1);
            let b = make(c, 2);
            assert!(a.triangles() > 10, "{c}: {} triangles", a.triangles());
            assert!(
                a.parts
                    .iter()
                    .all(|p| p.mesh.normals.len() == p.mesh.mesh.positions.len())
            );
            assert!(a.parts.iter().all(|p| p.mesh.mesh.validate().is_ok()));
            let (lo, hi) = a.bounds().unwrap();
            assert!(
                (0..3).all(|k| hi[k] > lo[k] || c == "mug"),
                "{c}: flat bounds"
            );
            let pa: Vec<_> = a
                .parts
                .iter()
                .map(|p| p.mesh.mesh.positions.clone())
                .collect();
            let pb: Vec<_> = b
                .parts
                .iter()
                .map(|p| p.mesh.mesh.positions.clone())
                .collect();
            assert_ne!(pa, pb, "{c}: seeds 1 and 2 give the same instance");
        }
        let lib = ProceduralLibrary::new();
        let o = lib.object(7, 0, 3).unwrap();
        let (lo, hi) = o.bounds().unwrap();
        let longest = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
        assert!(
            (longest - 1.0).abs() < 1e-5,
            "normalised to a unit longest side"
        );
        let e = ProceduralLibrary::with_categories(&["teapot".into()]).unwrap_err();
        assert_eq!(e, UnknownCategory("teapot".into()));
        assert!(e.to_string().contains("known: "), "{e}");
    }
}
