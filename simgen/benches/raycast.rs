//! Ray-casting throughput on a Sim-RGBD-like scene (~970k triangles: the clutter scene
//! of `simgen::clutter`, 400 objects), primary / diffuse-bounce / shadow rays from 4
//! paper-style cameras at 640x480, for every backend next to raw Embree calls on the
//! same rays. Prints Mrays/s (best of 5 rounds, rayon over chunks of 1024 rays); the
//! Embree backend and the raw calls alternate inside each round, so machine noise hits
//! both alike and their ratio is meaningful. "fast batches" rows are the backends'
//! `Traversal::Fast` batch queries (what the path tracer uses; for Embree 16-wide
//! packets over a non-robust scene), next to their watertight single queries.
//!
//!     cargo bench -p simgen --bench raycast

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use simgen::accel::{Backend, Ray, RayCaster, Traversal, TriangleMesh, build};
use simgen::clutter::{cameras, clutter_scene};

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

/// A batch query: rays in, number of hits out.
type Query<'a> = dyn Fn(&[Ray]) -> usize + Sync + 'a;

/// One timed pass: Mrays/s and the number of hits.
fn mrays_per_s(rays: &[Ray], f: &Query) -> (f64, usize) {
    let t0 = Instant::now();
    let count = rays.par_chunks(1024).map(f).sum();
    (rays.len() as f64 / t0.elapsed().as_secs_f64() / 1e6, count)
}

const ROUNDS: usize = 5;

/// Best Mrays/s of each query over `ROUNDS` rounds, the queries alternating in each.
fn best_of(rays: &[Ray], queries: &[&Query]) -> Vec<f64> {
    let mut best = vec![0.0f64; queries.len()];
    for _ in 0..ROUNDS {
        for (b, q) in best.iter_mut().zip(queries) {
            *b = b.max(mrays_per_s(rays, *q).0);
        }
    }
    best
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
    let mut backends = vec![Backend::Obvhs];
    if cfg!(feature = "embree") {
        backends.insert(0, Backend::Embree);
    }
    let mut casters = Vec::new();
    for b in backends {
        let t = Instant::now();
        let c = build(b, &mesh).expect("build");
        let built = t.elapsed().as_secs_f64();
        let t = Instant::now();
        c.intersect_batch(&primary[..1], &mut [None], Traversal::Fast);
        println!(
            "{b}: build {built:.2} s, first fast batch {:.2} s (Embree builds its fast scene then)",
            t.elapsed().as_secs_f64()
        );
        casters.push(c);
    }
    let (bounce, shadow) = secondary(&mesh, &primary, casters[0].as_ref());
    println!("{} bounce and shadow rays", bounce.len());
    println!("| backend | primary Mrays/s | bounce Mrays/s | shadow Mrays/s |");
    println!("|---|---:|---:|---:|");
    #[cfg(feature = "embree")]
    let raw = RawEmbree::new(&mesh);
    let mut rows: Vec<(String, [f64; 3])> = casters
        .iter()
        .map(|c| (c.name().to_string(), [0.0; 3]))
        .collect();
    for label in ["fast batches", "fast coherent batches"] {
        rows.extend(
            casters
                .iter()
                .map(|c| (format!("{} {label}", c.name()), [0.0; 3])),
        );
    }
    #[cfg(feature = "embree")]
    rows.push(("raw embree3 calls".into(), [0.0; 3]));
    for (k, rays) in [&primary, &bounce, &shadow].into_iter().enumerate() {
        let mut fns: Vec<Box<Query>> = Vec::new();
        for c in &casters {
            let c: &dyn RayCaster = c.as_ref();
            if k == 2 {
                fns.push(Box::new(move |rs: &[Ray]| {
                    rs.iter().filter(|r| c.occluded(r)).count()
                }));
            } else {
                fns.push(Box::new(move |rs: &[Ray]| {
                    rs.iter().filter(|r| c.intersect(r).is_some()).count()
                }));
            }
        }
        for traversal in [Traversal::Fast, Traversal::FastCoherent] {
            for c in &casters {
                let c: &dyn RayCaster = c.as_ref();
                if k == 2 {
                    fns.push(Box::new(move |rs: &[Ray]| {
                        let mut o = vec![false; rs.len()];
                        c.occluded_batch(rs, &mut o, traversal);
                        o.iter().filter(|x| **x).count()
                    }));
                } else {
                    fns.push(Box::new(move |rs: &[Ray]| {
                        let mut h = vec![None; rs.len()];
                        c.intersect_batch(rs, &mut h, traversal);
                        h.iter().filter(|x| x.is_some()).count()
                    }));
                }
            }
        }
        #[cfg(feature = "embree")]
        fns.push(if k == 2 {
            Box::new(|rs: &[Ray]| raw.occluded(rs))
        } else {
            Box::new(|rs: &[Ray]| raw.intersect(rs))
        });
        let refs: Vec<&Query> = fns.iter().map(|f| f.as_ref()).collect();
        for (row, v) in rows.iter_mut().zip(best_of(rays, &refs)) {
            row.1[k] = v;
        }
    }
    for (name, v) in &rows {
        println!("| {name} | {:.2} | {:.2} | {:.2} |", v[0], v[1], v[2]);
    }
    #[cfg(feature = "embree")]
    {
        let (ours, raw) = (rows[0].1, rows[rows.len() - 1].1);
        println!(
            "embree backend / raw embree3: primary {:.2}, bounce {:.2}, shadow {:.2}",
            ours[0] / raw[0],
            ours[1] / raw[1],
            ours[2] / raw[2]
        );
        let fast = rows[casters.len()].1;
        println!(
            "embree fast batches / raw embree3: primary {:.2}, bounce {:.2}, shadow {:.2}",
            fast[0] / raw[0],
            fast[1] / raw[1],
            fast[2] / raw[2]
        );
        let coherent = rows[2 * casters.len()].1;
        println!(
            "embree fast coherent batches / fast batches: primary {:.2}, bounce {:.2}, shadow {:.2}",
            coherent[0] / fast[0],
            coherent[1] / fast[1],
            coherent[2] / fast[2]
        );
    }
}

/// The same rays through embree3's API directly (no trait, no conversion).
#[cfg(feature = "embree")]
struct RawEmbree {
    scene: embree3::Scene<'static>,
}

#[cfg(feature = "embree")]
impl RawEmbree {
    fn new(mesh: &TriangleMesh) -> Self {
        use embree3::{BufferUsage, BuildQuality, Device, Format, GeometryKind, SceneFlags};
        let device = Device::new().unwrap();
        let mut scene = device.create_scene().unwrap();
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
        scene.attach_geometry(&g);
        scene.set_flags(SceneFlags::ROBUST);
        scene.set_build_quality(BuildQuality::MEDIUM);
        scene.commit();
        RawEmbree { scene }
    }

    fn intersect(&self, rs: &[Ray]) -> usize {
        let mut ctx = embree3::IntersectContext::incoherent();
        rs.iter()
            .filter(|r| {
                let mut rh = embree3::RayHit::from(embree3::Ray::segment(
                    r.origin,
                    r.direction,
                    r.tmin,
                    r.tmax,
                ));
                self.scene.intersect(&mut ctx, &mut rh);
                rh.hit.is_valid()
            })
            .count()
    }

    fn occluded(&self, rs: &[Ray]) -> usize {
        let mut ctx = embree3::IntersectContext::incoherent();
        rs.iter()
            .filter(|r| {
                let mut ray = embree3::Ray::segment(r.origin, r.direction, r.tmin, r.tmax);
                self.scene.occluded(&mut ctx, &mut ray)
            })
            .count()
    }
}
