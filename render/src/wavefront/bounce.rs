//! The bounce at the end of a round: BSDF sampling (cosine-weighted on Lambertian
//! lanes, the glossy lanes' own passes), the throughput update with Russian roulette,
//! and the next ray off the surface.

use std::f32::consts::FRAC_1_PI;

use super::{Wavefront, offset_scale};
use crate::context::Context;
use crate::lanes::{W, dot, frame, lanes_mut, load, load3, padded, resize3, set, store, store3};
use crate::materials::unit_circle_f32;

impl Wavefront {
    /// BSDF sampling: cosine-weighted directions on Lambertian lanes, the scalar code
    /// on glossy lanes.
    #[inline(always)]
    pub(super) fn sample_bsdf(&mut self, ctx: &Context) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        let [pick, u1, u2] = &self.numbers.bsdf;
        for v in [&mut self.wi, &mut self.weight] {
            resize3(v, padded(n));
        }
        self.pdf.resize(padded(n), 0.0);
        for b in 0..blocks {
            let (nn, color) = (load3(&self.normal, b), load3(&s.color, b));
            let (a, azimuth) = (load(u1, b), load(u2, b));
            let (mut wi, mut pdf) = ([[0.0; W]; 3], [0.0; W]);
            for j in 0..W {
                let nj = [nn[0][j], nn[1][j], nn[2][j]];
                let (t, bt) = frame(nj);
                let (r, (sin, cos)) = (a[j].sqrt(), unit_circle_f32(azimuth[j]));
                let l = [r * cos, r * sin, (1.0 - a[j]).max(0.0).sqrt()];
                pdf[j] = l[2] * FRAC_1_PI;
                for k in 0..3 {
                    wi[k][j] = t[k] * l[0] + bt[k] * l[1] + nj[k] * l[2];
                }
            }
            store3(&mut self.wi, b, wi);
            store3(&mut self.weight, b, color);
            store(&mut self.pdf, b, pdf);
        }
        self.sampled.clear();
        self.sampled.extend(self.pdf[..n].iter().map(|p| *p > 0.0));
        let g = &mut self.glossy;
        if g.len() > 0 {
            let u = &mut self.glossy_numbers;
            for (u, from) in u.iter_mut().zip([pick, u1, u2]) {
                u.clear();
                u.extend(g.lane.iter().map(|&i| from[i as usize]));
                u.resize(padded(g.len()), 0.0);
            }
            g.sample([&u[0], &u[1], &u[2]], &ctx.materials);
            let (mut wi, mut weight) = (lanes_mut(&mut self.wi), lanes_mut(&mut self.weight));
            for (gi, &i) in g.lane.iter().enumerate() {
                let i = i as usize;
                set(&mut wi, i, [g.wi[0][gi], g.wi[1][gi], g.wi[2][gi]]);
                set(&mut weight, i, [g.f[0][gi], g.f[1][gi], g.f[2][gi]]);
                self.pdf[i] = g.pdf[gi];
                self.sampled[i] = g.pdf[gi] > 0.0;
            }
        }
    }

    /// The throughput times the BSDF weight, Russian roulette (when `roulette`), and
    /// the next ray off the surface.
    #[inline(always)]
    pub(super) fn advance(&mut self, roulette: bool) {
        let n = self.slot.len();
        let blocks = n.div_ceil(W);
        let s = &self.surface;
        self.survives.resize(padded(n), 0.0);
        resize3(&mut self.origin_scratch, padded(n));
        for b in 0..blocks {
            let (p, ng, wi) = (
                load3(&s.position, b),
                load3(&s.geometric_normal, b),
                load3(&self.wi, b),
            );
            let (mut beta, weight, rr) = (
                load3(&self.beta, b),
                load3(&self.weight, b),
                load(&self.numbers.roulette, b),
            );
            let (mut o, mut survives) = ([[0.0; W]; 3], [0.0; W]);
            for j in 0..W {
                for k in 0..3 {
                    beta[k][j] *= weight[k][j];
                }
                let mut live = true;
                if roulette {
                    let q = 0.0f32
                        .max(beta[0][j])
                        .max(beta[1][j])
                        .max(beta[2][j])
                        .min(0.95);
                    live = rr[j] < q;
                    let inv_q = 1.0 / q;
                    for b in &mut beta {
                        b[j] *= inv_q;
                    }
                }
                live &= !(beta[0][j] == 0.0 && beta[1][j] == 0.0 && beta[2][j] == 0.0);
                survives[j] = if live { 1.0 } else { 0.0 };
                let pj = [p[0][j], p[1][j], p[2][j]];
                let ngj = [ng[0][j], ng[1][j], ng[2][j]];
                let wij = [wi[0][j], wi[1][j], wi[2][j]];
                let side = if dot(ngj, wij) < 0.0 {
                    ngj.map(|x| -x)
                } else {
                    ngj
                };
                let scale = offset_scale(pj);
                for k in 0..3 {
                    o[k][j] = pj[k] + side[k] * scale;
                }
            }
            store3(&mut self.beta, b, beta);
            store3(&mut self.origin_scratch, b, o);
            store(&mut self.survives, b, survives);
        }
        let (sampled, survives) = (&self.sampled[..n], &self.survives[..n]);
        for ((alive, &sampled), &survives) in self.alive[..n].iter_mut().zip(sampled).zip(survives)
        {
            *alive &= sampled && survives != 0.0;
        }
        // Every lane's next ray and its density, by swapping arrays: the lanes that
        // died keep theirs until `retire` drops them, unread.
        std::mem::swap(&mut self.origin, &mut self.origin_scratch);
        std::mem::swap(&mut self.dir, &mut self.wi);
        std::mem::swap(&mut self.prev_pdf, &mut self.pdf);
    }
}
