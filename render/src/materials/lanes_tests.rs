//! The glossy lanes against the double-precision BSDFs, in evaluation and sampling.

use super::*;
use crate::lanes::{lanes_mut, set};
use crate::materials::{Bsdf, Lobe, Prepared, RoughConductor, RoughPlastic};
use crate::trace;
use nalgebra::Vector3;

fn unit(v: [f64; 3]) -> Vector3<f64> {
    Vector3::from(v).normalize()
}

/// Random unit vectors from a fixed sequence.
fn directions(count: usize) -> Vec<Vector3<f64>> {
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    (0..count).map(|_| unit([next(), next(), next()])).collect()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-3)
}

/// Lanes of the four glossy materials, loaded with random normals, views on the
/// normal's side and light directions, and evaluated.
struct Fixture {
    bsdfs: [Bsdf; 4],
    prepared: Vec<Prepared>,
    table: Table,
    color: [f32; 3],
    count: usize,
    n: [Vec<f32>; 3],
    dir: [Vec<f32>; 3],
    lights: Vec<Vector3<f64>>,
    material_of: Vec<u32>,
    g: GlossyLanes,
}

impl Fixture {
    fn new() -> Fixture {
        let bsdfs = [
            Bsdf::RoughConductor(RoughConductor { alpha: 0.2 }),
            Bsdf::RoughPlastic(RoughPlastic {
                alpha: 0.15,
                ior: 1.5,
            }),
            Bsdf::RoughConductor(RoughConductor { alpha: 0.6 }),
            Bsdf::RoughPlastic(RoughPlastic {
                alpha: 0.4,
                ior: 1.45,
            }),
        ];
        let color_mean = 0.45;
        let prepared: Vec<Prepared> = bsdfs
            .iter()
            .map(|b| b.model().prepare(color_mean))
            .collect();
        let table = Table {
            coatings: prepared.iter().map(|p| p.coating.clone()).collect(),
            lanes: prepared.iter().map(|p| p.lanes).collect(),
        };
        let count = 4000;
        let (normals, views, lights) = (directions(count), directions(count), directions(count));
        let color = [0.8f32, 0.5, 0.2];
        let p = padded(count);
        let mut n = [vec![0.0; p], vec![0.0; p], vec![0.0; p]];
        let mut dir = [vec![0.0; p], vec![0.0; p], vec![0.0; p]];
        let colors = [vec![color[0]; p], vec![color[1]; p], vec![color[2]; p]];
        let material_of: Vec<u32> = (0..count as u32).map(|i| i % 4).collect();
        // View directions on the normal's side.
        let views: Vec<Vector3<f64>> = views
            .iter()
            .zip(&normals)
            .map(|(v, nn)| if v.dot(nn) < 0.0 { -v } else { *v })
            .collect();
        for i in 0..count {
            for k in 0..3 {
                n[k][i] = normals[i][k] as f32;
                dir[k][i] = -views[i][k] as f32;
            }
        }
        let lanes: Vec<u32> = (0..count as u32).collect();
        let mut g = GlossyLanes::default();
        g.load(&lanes, &n, &dir, &colors, &material_of, &table);
        for (i, l) in lights.iter().enumerate() {
            set(&mut lanes_mut(&mut g.wi), i, trace::single(*l));
        }
        g.eval(&table);
        Fixture {
            bsdfs,
            prepared,
            table,
            color,
            count,
            n,
            dir,
            lights,
            material_of,
            g,
        }
    }

    /// Lane `i`'s lobe, as the double-precision code builds it.
    fn lobe_of(&self, i: usize) -> Box<dyn Lobe + '_> {
        let m = self.material_of[i] as usize;
        self.bsdfs[m]
            .model()
            .lobe(self.color.map(f64::from), &self.prepared[m])
    }

    /// Lane `i`'s normal and view direction, from the lanes' single precision.
    fn normal_and_view(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let (n, dir) = (&self.n, &self.dir);
        (
            single([n[0][i], n[1][i], n[2][i]]),
            single([-dir[0][i], -dir[1][i], -dir[2][i]]),
        )
    }
}

/// The lanes' inputs are single precision: the reference gets the same numbers.
fn single(v: [f32; 3]) -> Vector3<f64> {
    unit(v.map(f64::from))
}

/// Evaluations on lanes agree with the double-precision BSDFs.
#[test]
fn the_lanes_evaluate_as_the_scalar_bsdfs() {
    let fx = Fixture::new();
    let (g, lights) = (&fx.g, &fx.lights);
    let count = fx.count;
    let (mut checked, mut worst) = (0, 0.0f64);
    for i in 0..count {
        let (nn, wo) = fx.normal_and_view(i);
        let wi = single(lights[i].map(|x| x as f32).into());
        // Away from grazing angles, where single precision loses the cosines.
        if nn.dot(&wo) < 0.05 || nn.dot(&wi).abs() < 0.05 {
            continue;
        }
        let (f, pdf) = fx.lobe_of(i).eval(&nn, &wo, &wi);
        for (lane, f) in g.f.iter().zip(f) {
            worst = worst.max((f64::from(lane[i]) - f).abs() / f.abs().max(1e-3));
        }
        assert!(
            close(f64::from(g.pdf[i]), pdf, 1e-3),
            "lane {i}: pdf {} vs {pdf}",
            g.pdf[i]
        );
        checked += 1;
    }
    assert!(checked > 1000, "{checked} evaluations checked");
    assert!(worst < 1e-3, "largest relative error of f {worst:e}");
}

/// Samples on lanes agree with the double-precision BSDFs' samples.
#[test]
fn the_lanes_sample_as_the_scalar_bsdfs() {
    let mut fx = Fixture::new();
    let (count, p) = (fx.count, padded(fx.count));
    let u: [Vec<f32>; 3] = std::array::from_fn(|d| {
        (0..p)
            .map(|i| ((i * 7 + d * 3) as f32 * 0.618_034 + 0.1 * d as f32).fract())
            .collect()
    });
    fx.g.sample([&u[0], &u[1], &u[2]], &fx.table);
    let g = &fx.g;
    let (mut sampled, mut elsewhere) = (0, 0);
    // Lane i indexes the numbers, the lanes' outputs and the fixture alike.
    #[allow(clippy::needless_range_loop)]
    for i in 0..count {
        let (nn, wo) = fx.normal_and_view(i);
        if nn.dot(&wo) < 0.05 {
            continue;
        }
        let reference = fx.lobe_of(i).sample(&nn, &wo, [u[0][i], u[1][i], u[2][i]]);
        let Some(r) = reference else {
            continue;
        };
        // Away from the lobe pick's threshold and from grazing samples.
        if r.wi.dot(&nn) < 0.05 || g.pdf[i] == 0.0 {
            continue;
        }
        let wi = Vector3::new(g.wi[0][i], g.wi[1][i], g.wi[2][i]).map(f64::from);
        if (wi - r.wi).norm() > 1e-3 {
            // The other lobe, for a pick within rounding of its threshold.
            elsewhere += 1;
            continue;
        }
        assert!(
            close(f64::from(g.pdf[i]), r.pdf, 2e-3),
            "lane {i}: pdf {} vs {}",
            g.pdf[i],
            r.pdf
        );
        for k in 0..3 {
            assert!(
                close(f64::from(g.f[k][i]), r.weight[k], 2e-3),
                "lane {i}: weight {} vs {}",
                g.f[k][i],
                r.weight[k]
            );
        }
        sampled += 1;
    }
    assert!(sampled > 1000, "{sampled} samples checked");
    assert!(
        elsewhere * 200 < sampled,
        "{elsewhere} samples went elsewhere"
    );
}
