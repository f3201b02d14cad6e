//! Every backend against brute force on random scenes (obvhs's own testing idea).
//!
//! Tolerances, stated once: hit/miss may disagree on at most 0.1 % of rays (rays that
//! graze an edge or a vertex within f32 rounding); where both hit, `|Δt| <= 1e-4 max(1,
//! t)`; the primitive must match unless the brute-force distances of the two primitives
//! are within that tolerance (a tie); barycentrics match to 1e-3; `occluded` agrees
//! with `intersect` exactly, ray by ray, on each backend. Single queries and both
//! batch traversals ([`Traversal`]) are held to these tolerances, and queries on
//! [`RayLanes`] give the batches' answers exactly.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Backend, Hit, Layered, Ray, RayCaster, RayLanes, Traversal, TriangleMesh, build};

fn random_scene(seed: u64, n: usize) -> TriangleMesh {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mesh = TriangleMesh::default();
    let p = |rng: &mut ChaCha8Rng, c: [f32; 3], s: f32| {
        [
            c[0] + rng.random_range(-s..s),
            c[1] + rng.random_range(-s..s),
            c[2] + rng.random_range(-s..s),
        ]
    };
    for i in 0..n {
        let c = [
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
        ];
        let a = p(&mut rng, c, 0.5);
        let b = p(&mut rng, c, 0.5);
        // Every 50th triangle has a repeated vertex, every 50th+1 three collinear points
        // on exactly representable coordinates: zero area in f32 and f64 alike.
        let (a, b, d) = match i % 50 {
            0 => (a, b, a),
            1 => {
                let q = |x: f32| (x * 8.0).round() / 8.0;
                let a = [q(a[0]), q(a[1]), q(a[2])];
                (a, [a[0] + 1.0, a[1], a[2]], [a[0] + 0.5, a[1], a[2]])
            }
            _ => (a, b, p(&mut rng, c, 0.5)),
        };
        let base = mesh.positions.len() as u32;
        mesh.positions.extend([a, b, d]);
        mesh.triangles.push([base, base + 1, base + 2]);
    }
    // A two-triangle floor with a shared diagonal, for edge rays.
    let base = mesh.positions.len() as u32;
    mesh.positions.extend([
        [-6.0, -6.0, -6.0],
        [6.0, -6.0, -6.0],
        [6.0, 6.0, -6.0],
        [-6.0, 6.0, -6.0],
    ]);
    mesh.triangles
        .extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
    mesh
}

fn random_rays(seed: u64, mesh: &TriangleMesh, n: usize) -> Vec<Ray> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let o = [
                rng.random_range(-8.0..8.0),
                rng.random_range(-8.0..8.0),
                rng.random_range(-8.0..8.0),
            ];
            let target = if i % 3 == 0 {
                // Aimed at a random point of a random triangle: most of these hit.
                let k = rng.random_range(0..mesh.triangles.len());
                let [a, b, c] = mesh.corners(k);
                let (u, v): (f32, f32) = (rng.random(), rng.random());
                let (u, v) = if u + v > 1.0 {
                    (1.0 - u, 1.0 - v)
                } else {
                    (u, v)
                };
                [0, 1, 2].map(|j| a[j] + u * (b[j] - a[j]) + v * (c[j] - a[j]))
            } else if i % 3 == 1 {
                // Down at the floor's diagonal.
                let s = rng.random_range(-5.9..5.9);
                [s, s, -6.0]
            } else {
                [
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-8.0..8.0),
                ]
            };
            let d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
            let mut r = Ray::new(o, d);
            if i % 7 == 0 {
                r.tmax = rng.random_range(0.2..1.2); // segments, ending before or after hits
            }
            r
        })
        .collect()
}

/// Checks `backend`'s single queries (`mode` None) or its batches under `mode`.
fn check(backend: Backend, seed: u64, mode: Option<Traversal>) {
    let mesh = random_scene(seed, 3000);
    let caster = build(backend, &mesh).unwrap();
    check_caster(caster.as_ref(), &backend.to_string(), &mesh, seed, mode);
}

/// Checks `caster` (built over `mesh`, named `backend` in messages) against brute
/// force.
fn check_caster(
    caster: &dyn RayCaster,
    backend: &str,
    mesh: &TriangleMesh,
    seed: u64,
    mode: Option<Traversal>,
) {
    // Not a multiple of 8 or 16: the last packet of a fast batch is partial.
    let rays = random_rays(seed ^ 0x5eed, mesh, 6007);
    let reference = build(Backend::BruteForce, mesh).unwrap();
    let (mut got, mut occluded) = (vec![None; rays.len()], vec![false; rays.len()]);
    match mode {
        None => {
            for (i, r) in rays.iter().enumerate() {
                (got[i], occluded[i]) = (caster.intersect(r), caster.occluded(r));
            }
        }
        Some(t) => {
            caster.intersect_batch(&rays, &mut got, t);
            caster.occluded_batch(&rays, &mut occluded, t);
        }
    }
    let backend = format!(
        "{backend} ({})",
        mode.map_or("single".into(), |t| format!("{t:?}"))
    );
    let tol = |t: f32| 1e-4 * t.abs().max(1.0);
    let (mut disagree, mut hits) = (0usize, 0usize);
    for ((ray, got), occluded) in rays.iter().zip(got).zip(occluded) {
        let want = reference.intersect(ray);
        assert_eq!(
            occluded,
            got.is_some(),
            "{backend}: occluded disagrees with intersect on {ray:?}"
        );
        match (want, got) {
            (Some(w), Some(g)) => {
                hits += 1;
                assert!(
                    (w.t - g.t).abs() <= tol(w.t),
                    "{backend}: t {} vs brute force {} on {ray:?}",
                    g.t,
                    w.t
                );
                if w.primitive != g.primitive {
                    let t_other = intersect_with_slack(ray, &mesh.corners(g.primitive as usize))
                        .unwrap_or(f64::INFINITY) as f32;
                    assert!(
                        (t_other - w.t).abs() <= tol(w.t),
                        "{backend}: primitive {} vs {} on {ray:?}",
                        g.primitive,
                        w.primitive
                    );
                } else {
                    check_barycentrics(&w, &g, &mesh.corners(w.primitive as usize), &backend);
                }
            }
            (None, None) => {}
            _ => disagree += 1,
        }
    }
    eprintln!(
        "{backend} seed {seed}: {hits} hits agree, hit/miss differs on {disagree} of {} rays",
        rays.len()
    );
    assert!(
        hits > rays.len() / 4,
        "{backend}: only {hits} hits; the test would not test much"
    );
    assert!(
        disagree * 1000 <= rays.len(),
        "{backend}: hit/miss differs on {disagree} of {} rays",
        rays.len()
    );
}

/// `t` of a ray and a triangle grown by 1e-5 in barycentric terms: a ray through a
/// shared edge "hits" both neighbours, which is a tie, not a wrong primitive.
fn intersect_with_slack(ray: &Ray, tri: &[[f32; 3]; 3]) -> Option<f64> {
    let p = |a: [f32; 3]| nalgebra::Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
    let (o, d) = (p(ray.origin), p(ray.direction));
    let (e1, e2) = (p(tri[1]) - p(tri[0]), p(tri[2]) - p(tri[0]));
    let pv = d.cross(&e2);
    let inv = 1.0 / e1.dot(&pv);
    let tv = o - p(tri[0]);
    let u = tv.dot(&pv) * inv;
    let qv = tv.cross(&e1);
    let v = d.dot(&qv) * inv;
    let eps = 1e-5;
    (u >= -eps && v >= -eps && u + v <= 1.0 + eps).then(|| e2.dot(&qv) * inv)
}

/// The hit points the two barycentric pairs describe agree to 1 mm (on scenes of
/// metres; grazing hits magnify Embree's single-precision `t` error into u, v).
fn check_barycentrics(w: &Hit, g: &Hit, tri: &[[f32; 3]; 3], backend: &str) {
    let point = |h: &Hit| {
        let (u, v) = (f64::from(h.u), f64::from(h.v));
        [0, 1, 2].map(|k| {
            let c = |i: usize| f64::from(tri[i][k]);
            (1.0 - u - v) * c(0) + u * c(1) + v * c(2)
        })
    };
    let (a, b) = (point(w), point(g));
    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(
        d <= 1e-3,
        "{backend}: barycentrics {g:?} vs {w:?} put the hit {d} m apart"
    );
}

const MODES: [Option<Traversal>; 4] = [
    None,
    Some(Traversal::Watertight),
    Some(Traversal::Fast),
    Some(Traversal::FastCoherent),
];

#[test]
fn obvhs_matches_brute_force() {
    for seed in 0..3 {
        for mode in MODES {
            check(Backend::Obvhs, seed, mode);
        }
    }
}

#[cfg(feature = "embree")]
#[test]
fn embree_matches_brute_force() {
    for seed in 0..3 {
        for mode in MODES {
            check(Backend::Embree, seed, mode);
        }
    }
}

/// Both packet widths, whichever this CPU would pick: fast batches against brute force,
/// and lane queries against batches.
#[cfg(feature = "embree")]
#[test]
fn embree_packets_of_both_widths_match_brute_force() {
    use super::embree::{EmbreeCaster, PacketWidth};
    for width in [PacketWidth::Eight, PacketWidth::Sixteen] {
        for seed in 3..5 {
            let mesh = random_scene(seed, 3000);
            let caster = EmbreeCaster::with_packet_width(&mesh, width).unwrap();
            assert_eq!(caster.packet_width(), width);
            let name = format!("embree, {} lanes", width.lanes());
            for mode in [Traversal::Fast, Traversal::FastCoherent] {
                check_caster(&caster, &name, &mesh, seed, Some(mode));
            }
        }
        let mesh = random_scene(12, 800);
        let caster = EmbreeCaster::with_packet_width(&mesh, width).unwrap();
        check_lanes(&caster, &random_rays(13, &mesh, 1001));
    }
}

/// The backends besides brute force that this build has.
fn accelerated_backends() -> Vec<Backend> {
    let mut backends = vec![Backend::Obvhs];
    if cfg!(feature = "embree") {
        backends.push(Backend::Embree);
    }
    backends
}

#[test]
fn watertight_batches_equal_single_queries() {
    let mesh = random_scene(9, 500);
    let rays = random_rays(10, &mesh, 500);
    for b in accelerated_backends() {
        let c = build(b, &mesh).unwrap();
        let mut hits = vec![None; rays.len()];
        let mut occ = vec![false; rays.len()];
        c.intersect_batch(&rays, &mut hits, Traversal::Watertight);
        c.occluded_batch(&rays, &mut occ, Traversal::Watertight);
        for (i, r) in rays.iter().enumerate() {
            assert_eq!(hits[i], c.intersect(r));
            assert_eq!(occ[i], c.occluded(r));
        }
    }
}

/// Rays in lanes, owned.
struct OwnedLanes {
    origin: [Vec<f32>; 3],
    direction: [Vec<f32>; 3],
    interval: (f32, f32),
}

impl OwnedLanes {
    /// The rays' origins and directions over the one interval `[tmin, tmax]`, and the
    /// same rays as [`Ray`]s.
    fn new(rays: &[Ray], (tmin, tmax): (f32, f32)) -> (Self, Vec<Ray>) {
        let column = |f: &dyn Fn(&Ray) -> f32| rays.iter().map(f).collect::<Vec<_>>();
        let lanes = OwnedLanes {
            origin: [0, 1, 2].map(|k| column(&|r| r.origin[k])),
            direction: [0, 1, 2].map(|k| column(&|r| r.direction[k])),
            interval: (tmin, tmax),
        };
        let rays = rays.iter().map(|r| Ray { tmin, tmax, ..*r }).collect();
        (lanes, rays)
    }

    fn view(&self) -> RayLanes<'_> {
        RayLanes {
            origin: [&self.origin[0], &self.origin[1], &self.origin[2]],
            direction: [&self.direction[0], &self.direction[1], &self.direction[2]],
            tmin: self.interval.0,
            tmax: self.interval.1,
        }
    }
}

/// `caster`'s lane queries give exactly its batch answers, in every mode, for whole
/// rays and for segments.
fn check_lanes(caster: &dyn RayCaster, rays: &[Ray]) {
    for interval in [(0.0, f32::INFINITY), (0.05, 0.7)] {
        let (lanes, rays) = OwnedLanes::new(rays, interval);
        assert_eq!(lanes.view().len(), rays.len());
        for mode in MODES.into_iter().flatten() {
            let n = rays.len();
            let (mut want, mut got) = (vec![None; n], vec![None; n]);
            caster.intersect_batch(&rays, &mut want, mode);
            caster.intersect_lanes(lanes.view(), &mut got, mode);
            assert_eq!(want, got, "{} {mode:?} {interval:?}", caster.name());
            assert!(got.iter().filter(|h| h.is_some()).count() > n / 10);
            let (mut want, mut got) = (vec![false; n], vec![true; n]);
            caster.occluded_batch(&rays, &mut want, mode);
            caster.occluded_lanes(lanes.view(), &mut got, mode);
            assert_eq!(want, got, "{} {mode:?} {interval:?}", caster.name());
        }
    }
}

#[test]
fn lane_queries_give_the_batches_answers() {
    let mesh = random_scene(12, 800);
    // Not a multiple of 16: the last packet is partial.
    let rays = random_rays(13, &mesh, 1001);
    for b in accelerated_backends() {
        let base = build(b, &mesh).unwrap();
        check_lanes(base.as_ref(), &rays);
        // Layered over the same backend, with a small overlay among the scene.
        let overlay = random_scene(14, 20);
        let layered = Layered {
            base: base.as_ref(),
            overlay: build(b, &overlay).unwrap(),
            overlay_offset: mesh.triangles.len() as u32,
        };
        check_lanes(&layered, &rays);
    }
}

#[test]
fn malformed_meshes_are_errors() {
    let mut m = random_scene(1, 4);
    m.triangles.push([0, 1, 999]);
    assert!(build(Backend::Obvhs, &m).is_err());
    let mut m = random_scene(1, 4);
    m.positions[0][1] = f32::NAN;
    let msg = build(Backend::Obvhs, &m)
        .err()
        .expect("a NaN vertex is an error")
        .to_string();
    assert!(msg.contains("vertex 0"), "{msg}");
    // An empty scene is valid and hits nothing.
    let c = build(Backend::Obvhs, &TriangleMesh::default()).unwrap();
    assert!(c.intersect(&Ray::new([0.0; 3], [0.0, 0.0, 1.0])).is_none());
}
