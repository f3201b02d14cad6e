//! Ray-casting throughput on a Sim-RGBD-like scene (~970k triangles: the clutter scene
//! of `render::fixtures::clutter`, 400 objects), primary / diffuse-bounce / shadow rays from 4
//! paper-style cameras at 640x480, for every backend next to raw Embree calls on the
//! same rays. Prints Mrays/s (best of 5 rounds, rayon over chunks of 1024 rays); all
//! rows alternate inside each round, so machine noise hits them alike and their ratios
//! are meaningful. Rows per backend: watertight single queries; `Traversal::Fast`
//! batches of [`Ray`]s, plain and coherent (for Embree packets of the CPU's vector
//! width over a non-robust scene); fast [`RayLanes`] (structure-of-arrays rays, the
//! path tracer's queries). The references: raw single `embree3` calls on a robust
//! scene (for the single queries) and raw 8- and 16-wide packets filled from the same
//! structure-of-arrays rays on a non-robust scene (for the batches and lanes, against
//! the raw packets of the backend's width).
//!
//!     cargo bench -p render --bench raycast

use std::ops::Range;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use render::accel::{Backend, Ray, RayCaster, RayLanes, Traversal, TriangleMesh, build};
use render::fixtures::clutter::{cameras, clutter_scene};

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-20);
    [a[0] / n, a[1] / n, a[2] / n]
}

/// Bounce and shadow rays from the primary hits.
fn secondary(mesh: &TriangleMesh, primary: &[Ray], caster: &dyn RayCaster) -> (Vec<Ray>, Vec<Ray>) {
    let light = [0.0f32, 0.0, 2.3];
    let hits: Vec<_> = primary.par_iter().map(|r| caster.intersect(r)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut bounce, mut shadow) = (Vec::new(), Vec::new());
    for (r, h) in primary.iter().zip(hits) {
        let Some(h) = h else { continue };
        let [a, b, c] = mesh.corners(h.primitive as usize);
        let mut n = normalize(cross(
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
            [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        ));
        if n[0] * r.direction[0] + n[1] * r.direction[1] + n[2] * r.direction[2] > 0.0 {
            n = [-n[0], -n[1], -n[2]];
        }
        let p = [0, 1, 2].map(|k| r.origin[k] + h.t * r.direction[k] + 1e-4 * n[k]);
        // Cosine-weighted direction about n.
        let (u1, u2): (f32, f32) = (rng.random(), rng.random());
        let (rad, phi) = (u1.sqrt(), std::f32::consts::TAU * u2);
        let t = normalize(if n[0].abs() > 0.9 {
            cross(n, [0.0, 1.0, 0.0])
        } else {
            cross(n, [1.0, 0.0, 0.0])
        });
        let bt = cross(n, t);
        let z = (1.0 - u1).max(0.0).sqrt();
        let d = [0, 1, 2].map(|k| rad * phi.cos() * t[k] + rad * phi.sin() * bt[k] + z * n[k]);
        bounce.push(Ray::new(p, d));
        let to_light = [light[0] - p[0], light[1] - p[1], light[2] - p[2]];
        shadow.push(Ray {
            tmax: 0.9999,
            ..Ray::new(p, to_light)
        });
    }
    (bounce, shadow)
}

/// A batch query: a chunk of the ray set (by index) in, number of hits out.
type Query<'a> = dyn Fn(Range<usize>) -> usize + Sync + 'a;

/// Rays per chunk, the unit of rayon's work.
const CHUNK: usize = 1024;

/// One timed pass over `n` rays: Mrays/s and the number of hits.
fn mrays_per_s(n: usize, f: &Query) -> (f64, usize) {
    let t0 = Instant::now();
    let count = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| f(c * CHUNK..n.min((c + 1) * CHUNK)))
        .sum();
    (n as f64 / t0.elapsed().as_secs_f64() / 1e6, count)
}

const ROUNDS: usize = 5;

/// Best Mrays/s of each query over `ROUNDS` rounds, the queries alternating in each.
fn best_of(n: usize, queries: &[&Query]) -> Vec<f64> {
    let mut best = vec![0.0f64; queries.len()];
    for _ in 0..ROUNDS {
        for (b, q) in best.iter_mut().zip(queries) {
            *b = b.max(mrays_per_s(n, *q).0);
        }
    }
    best
}

/// A ray set in structure-of-arrays form (the path tracer's layout), converted before
/// timing so that the lane rows measure the queries alone.
struct SoaRays {
    origin: [Vec<f32>; 3],
    direction: [Vec<f32>; 3],
    tmin: f32,
    tmax: f32,
}

impl SoaRays {
    /// The rays of `rays`, which must share one interval.
    fn new(rays: &[Ray]) -> Self {
        let (tmin, tmax) = (rays[0].tmin, rays[0].tmax);
        assert!(
            rays.iter().all(|r| r.tmin == tmin && r.tmax == tmax),
            "a lane set shares one interval"
        );
        SoaRays {
            origin: std::array::from_fn(|k| rays.iter().map(|r| r.origin[k]).collect()),
            direction: std::array::from_fn(|k| rays.iter().map(|r| r.direction[k]).collect()),
            tmin,
            tmax,
        }
    }

    fn lanes(&self, range: Range<usize>) -> RayLanes<'_> {
        RayLanes {
            origin: std::array::from_fn(|k| &self.origin[k][range.clone()]),
            direction: std::array::from_fn(|k| &self.direction[k][range.clone()]),
            tmin: self.tmin,
            tmax: self.tmax,
        }
    }
}

fn main() {
    let t0 = Instant::now();
    let mesh = clutter_scene(400, 1);
    let intrinsics = rgbd::Intrinsics::PRIMESENSE_640X480;
    let cams = cameras(4, intrinsics, 2);
    let primary: Vec<Ray> = cams
        .iter()
        .flat_map(|c| {
            (0..intrinsics.height)
                .flat_map(move |v| (0..intrinsics.width).map(move |u| c.pixel_ray(u, v)))
        })
        .collect();
    println!(
        "scene: {} triangles, {} vertices (built in {:.2} s); {} primary rays",
        mesh.triangles.len(),
        mesh.positions.len(),
        t0.elapsed().as_secs_f64(),
        primary.len()
    );
    let casters = build_casters(&mesh, &primary);
    let (bounce, shadow) = secondary(&mesh, &primary, casters[0].as_ref());
    println!("{} bounce and shadow rays", bounce.len());
    println!("| backend | primary Mrays/s | bounce Mrays/s | shadow Mrays/s |");
    println!("|---|---:|---:|---:|");
    #[cfg(feature = "embree")]
    let raw = RawEmbree::new(&mesh);
    let mut rows: Vec<(String, [f64; 3])> = Vec::new();
    for label in ["", " fast batches", " fast coherent batches", " fast lanes"] {
        rows.extend(
            casters
                .iter()
                .map(|c| (format!("{}{label}", c.name()), [0.0; 3])),
        );
    }
    #[cfg(feature = "embree")]
    rows.extend(
        [
            "raw embree3 calls",
            "raw embree3 packets, 8 lanes",
            "raw embree3 packets, 16 lanes",
        ]
        .map(|name| (name.to_string(), [0.0; 3])),
    );
    for (k, rays) in [&primary, &bounce, &shadow].into_iter().enumerate() {
        let soa = SoaRays::new(rays);
        let soa = &soa;
        let shadows = k == 2;
        #[cfg(feature = "embree")]
        let fns = queries(&casters, rays, soa, shadows, &raw);
        #[cfg(not(feature = "embree"))]
        let fns = queries(&casters, rays, soa, shadows);
        let refs: Vec<&Query> = fns.iter().map(|f| f.as_ref()).collect();
        for (row, v) in rows.iter_mut().zip(best_of(rays.len(), &refs)) {
            row.1[k] = v;
        }
    }
    for (name, v) in &rows {
        println!("| {name} | {:.2} | {:.2} | {:.2} |", v[0], v[1], v[2]);
    }
    #[cfg(feature = "embree")]
    print_ratios(&rows);
}

/// Every backend built on `mesh` (Embree first when there), each with its build time
/// and first fast batch printed.
fn build_casters(mesh: &TriangleMesh, primary: &[Ray]) -> Vec<Box<dyn RayCaster>> {
    let mut backends = vec![Backend::Obvhs];
    if cfg!(feature = "embree") {
        backends.insert(0, Backend::Embree);
    }
    let mut casters = Vec::new();
    for b in backends {
        let t = Instant::now();
        let c = build(b, mesh).expect("build");
        let built = t.elapsed().as_secs_f64();
        let t = Instant::now();
        c.intersect_batch(&primary[..1], &mut [None], Traversal::Fast);
        let why = match b {
            Backend::Embree => " (Embree builds its fast scene then)",
            _ => "",
        };
        println!(
            "{b}: build {built:.2} s, first fast batch {:.2} s{why}",
            t.elapsed().as_secs_f64()
        );
        casters.push(c);
    }
    casters
}

/// One query per row of the table, in its order, over `rays` (occlusion when
/// `shadows`): each backend's single queries, fast batches, fast coherent batches and
/// fast lanes, then the raw Embree references.
fn queries<'a>(
    casters: &'a [Box<dyn RayCaster>],
    rays: &'a [Ray],
    soa: &'a SoaRays,
    shadows: bool,
    #[cfg(feature = "embree")] raw: &'a RawEmbree,
) -> Vec<Box<Query<'a>>> {
    let mut fns: Vec<Box<Query>> = Vec::new();
    for c in casters {
        let c: &dyn RayCaster = c.as_ref();
        fns.push(Box::new(move |range: Range<usize>| {
            let rs = &rays[range];
            if shadows {
                rs.iter().filter(|r| c.occluded(r)).count()
            } else {
                rs.iter().filter(|r| c.intersect(r).is_some()).count()
            }
        }));
    }
    for traversal in [Traversal::Fast, Traversal::FastCoherent] {
        for c in casters {
            let c: &dyn RayCaster = c.as_ref();
            fns.push(Box::new(move |range: Range<usize>| {
                let rs = &rays[range];
                if shadows {
                    let mut o = vec![false; rs.len()];
                    c.occluded_batch(rs, &mut o, traversal);
                    o.iter().filter(|x| **x).count()
                } else {
                    let mut h = vec![None; rs.len()];
                    c.intersect_batch(rs, &mut h, traversal);
                    h.iter().filter(|x| x.is_some()).count()
                }
            }));
        }
    }
    for c in casters {
        let c: &dyn RayCaster = c.as_ref();
        fns.push(Box::new(move |range: Range<usize>| {
            let lanes = soa.lanes(range);
            if shadows {
                let mut o = vec![false; lanes.len()];
                c.occluded_lanes(lanes, &mut o, Traversal::Fast);
                o.iter().filter(|x| **x).count()
            } else {
                let mut h = vec![None; lanes.len()];
                c.intersect_lanes(lanes, &mut h, Traversal::Fast);
                h.iter().filter(|x| x.is_some()).count()
            }
        }));
    }
    #[cfg(feature = "embree")]
    {
        fns.push(Box::new(move |range: Range<usize>| {
            raw.calls(&rays[range], shadows)
        }));
        fns.push(Box::new(move |range: Range<usize>| {
            raw.packets8(soa.lanes(range), shadows)
        }));
        fns.push(Box::new(move |range: Range<usize>| {
            raw.packets16(soa.lanes(range), shadows)
        }));
    }
    fns
}

/// Embree's rows against their references.
#[cfg(feature = "embree")]
fn print_ratios(rows: &[(String, [f64; 3])]) {
    let row = |name: &str| rows.iter().find(|r| r.0 == name).expect("a row").1;
    let width = render::accel::embree::PacketWidth::from_environment().lanes();
    println!("embree's fast batches and lanes use packets of {width} lanes");
    let packets = format!("raw embree3 packets, {width} lanes");
    for (ours, reference) in [
        ("embree", "raw embree3 calls"),
        ("embree fast batches", packets.as_str()),
        ("embree fast lanes", packets.as_str()),
        ("embree fast coherent batches", "embree fast batches"),
        (
            "raw embree3 packets, 8 lanes",
            "raw embree3 packets, 16 lanes",
        ),
    ] {
        let (a, b) = (row(ours), row(reference));
        println!(
            "{ours} / {reference}: primary {:.2}, bounce {:.2}, shadow {:.2}",
            a[0] / b[0],
            a[1] / b[1],
            a[2] / b[2]
        );
    }
}

/// The same rays through embree3's API directly (no trait, no conversion): single
/// calls on a robust scene of medium build quality (the backend's single queries), and
/// 8- and 16-wide packets filled from structure-of-arrays rays on a non-robust scene of
/// high quality (its fast batches and lanes).
#[cfg(feature = "embree")]
struct RawEmbree {
    robust: embree3::Scene<'static>,
    fast: embree3::Scene<'static>,
}

/// A packet's lane mask, 64-byte aligned as `rtcIntersect16` requires.
#[cfg(feature = "embree")]
#[repr(C, align(64))]
struct PacketMask<const N: usize>(embree3::ValidMaskN<N>);

/// `fn $name(&self, rays, shadows) -> usize`: the rays in `$n`-wide packets of
/// Embree's types `$ray` / `$hit` / `$rayhit` through the scene's `$intersect` /
/// `$occluded`; the number of hits (or of occluded rays).
#[cfg(feature = "embree")]
macro_rules! raw_packets {
    ($name:ident, $n:literal, $ray:ident, $hit:ident, $rayhit:ident, $intersect:ident, $occluded:ident) => {
        fn $name(&self, rays: RayLanes<'_>, shadows: bool) -> usize {
            use embree3::{ValidMask, ValidMaskN, $hit, $ray, $rayhit};
            let mut ctx = embree3::IntersectContext::incoherent();
            let mut count = 0;
            for start in (0..rays.len()).step_by($n) {
                let m = (rays.len() - start).min($n);
                let mut p = $ray::empty();
                let lane = |c: &[f32]| -> [f32; $n] {
                    std::array::from_fn(|i| if i < m { c[start + i] } else { 0.0 })
                };
                [p.org_x, p.org_y, p.org_z] = rays.origin.map(lane);
                [p.dir_x, p.dir_y, p.dir_z] = rays.direction.map(lane);
                p.tnear = [rays.tmin; $n];
                p.tfar = [rays.tmax; $n];
                let mask = PacketMask(ValidMaskN::new(std::array::from_fn(|i| {
                    if i < m {
                        ValidMask::Valid
                    } else {
                        ValidMask::Invalid
                    }
                })));
                count += if shadows {
                    self.fast.$occluded(&mut ctx, &mut p, &mask.0);
                    p.tfar[..m]
                        .iter()
                        .filter(|t| **t == f32::NEG_INFINITY)
                        .count()
                } else {
                    let mut rh = $rayhit {
                        ray: p,
                        hit: $hit::new(),
                    };
                    self.fast.$intersect(&mut ctx, &mut rh, &mask.0);
                    rh.hit.geomID[..m]
                        .iter()
                        .filter(|g| **g != u32::MAX)
                        .count()
                };
            }
            count
        }
    };
}

#[cfg(feature = "embree")]
impl RawEmbree {
    fn new(mesh: &TriangleMesh) -> Self {
        use embree3::{BufferUsage, BuildQuality, Device, Format, GeometryKind, SceneFlags};
        let device = Device::new().unwrap();
        let mut g = device.create_geometry(GeometryKind::TRIANGLE).unwrap();
        g.set_new_buffer::<[f32; 3]>(
            BufferUsage::VERTEX,
            0,
            Format::FLOAT3,
            12,
            mesh.positions.len(),
        )
        .unwrap()
        .copy_from_slice(&mesh.positions);
        g.set_new_buffer::<[u32; 3]>(
            BufferUsage::INDEX,
            0,
            Format::UINT3,
            12,
            mesh.triangles.len(),
        )
        .unwrap()
        .copy_from_slice(&mesh.triangles);
        let g = g.commit();
        let scene = |flags, quality| {
            let mut scene = device.create_scene().unwrap();
            scene.attach_geometry(&g);
            scene.set_flags(flags);
            scene.set_build_quality(quality);
            scene.commit();
            scene
        };
        RawEmbree {
            robust: scene(SceneFlags::ROBUST, BuildQuality::MEDIUM),
            fast: scene(SceneFlags::NONE, BuildQuality::HIGH),
        }
    }

    /// Single calls: the number of hits (or of occluded rays).
    fn calls(&self, rs: &[Ray], shadows: bool) -> usize {
        let mut ctx = embree3::IntersectContext::incoherent();
        rs.iter()
            .filter(|r| {
                let mut ray = embree3::Ray::segment(r.origin, r.direction, r.tmin, r.tmax);
                if shadows {
                    self.robust.occluded(&mut ctx, &mut ray)
                } else {
                    let mut rh = embree3::RayHit::from(ray);
                    self.robust.intersect(&mut ctx, &mut rh);
                    rh.hit.is_valid()
                }
            })
            .count()
    }

    raw_packets!(packets8, 8, Ray8, Hit8, RayHit8, intersect8, occluded8);
    raw_packets!(
        packets16,
        16,
        Ray16,
        Hit16,
        RayHit16,
        intersect16,
        occluded16
    );
}
