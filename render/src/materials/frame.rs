//! Shading frames and directions: the orthonormal frame around a normal, the
//! cosine-weighted hemisphere, and `(sin, cos)` of a turn in both precisions without
//! library calls (so the wavefront's SIMD lanes compute the same bits as scalar code).

use nalgebra::Vector3;

/// An orthonormal frame with `n` as z.
pub(crate) struct Frame {
    t: Vector3<f64>,
    b: Vector3<f64>,
    n: Vector3<f64>,
}

impl Frame {
    /// The branchless basis of Duff et al., "Building an Orthonormal Basis, Revisited"
    /// (JCGT 2017): no square root, continuous except across `n.z = 0`.
    pub(crate) fn new(n: &Vector3<f64>) -> Self {
        let sign = 1.0f64.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        Frame {
            t: Vector3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            b: Vector3::new(b, sign + n.y * n.y * a, -n.y),
            n: *n,
        }
    }

    /// `v` in the frame's coordinates.
    pub(crate) fn to_local(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(v.dot(&self.t), v.dot(&self.b), v.dot(&self.n))
    }

    /// Local `v` in world coordinates.
    pub(crate) fn to_world(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.t * v.x + self.b * v.y + self.n * v.z
    }
}

/// A cosine-weighted local direction from two uniform numbers (density `z / pi`).
pub(crate) fn cosine_hemisphere(a: f64, b: f64) -> Vector3<f64> {
    let (r, (sin_phi, cos_phi)) = (a.sqrt(), unit_circle(b));
    Vector3::new(r * cos_phi, r * sin_phi, (1.0 - a).max(0.0).sqrt())
}

/// `(sin, cos)` of `2 pi v` for `v` in [0, 1]: the quarter turn nearest to `v`, then
/// Taylor polynomials of the rest (at most an eighth of a turn, where the first left-out
/// terms are below 5e-17). Plain IEEE arithmetic without library calls, so the
/// wavefront's SIMD lanes compute it too, with the same bits as scalar code on any
/// x86-64 CPU (libm's `sincosf` has FMA and non-FMA variants).
#[inline(always)]
pub(crate) fn unit_circle(v: f64) -> (f64, f64) {
    let x = 4.0 * v;
    let quarter = x.round();
    let t = (x - quarter) * std::f64::consts::FRAC_PI_2;
    let t2 = t * t;
    // 1/3!, 1/5!, ... 1/15! and 1/2!, 1/4!, ... 1/16!, by Horner's rule.
    let sin = t
        * (1.0
            - t2 * (1.0 / 6.0
                - t2 * (1.0 / 120.0
                    - t2 * (1.0 / 5040.0
                        - t2 * (1.0 / 362_880.0
                            - t2 * (1.0 / 39_916_800.0
                                - t2 * (1.0 / 6_227_020_800.0
                                    - t2 * (1.0 / 1_307_674_368_000.0))))))));
    let cos = 1.0
        - t2 * (1.0 / 2.0
            - t2 * (1.0 / 24.0
                - t2 * (1.0 / 720.0
                    - t2 * (1.0 / 40_320.0
                        - t2 * (1.0 / 3_628_800.0
                            - t2 * (1.0 / 479_001_600.0
                                - t2 * (1.0 / 87_178_291_200.0
                                    - t2 * (1.0 / 20_922_789_888_000.0))))))));
    quarter_turns(quarter as i32, sin, cos)
}

/// `(sin, cos)` of an angle `k` quarter turns (modulo 4) past one of sine `sin` and
/// cosine `cos`: [`unit_circle`]'s last step in either precision.
#[inline(always)]
fn quarter_turns<T: Copy + std::ops::Neg<Output = T>>(k: i32, sin: T, cos: T) -> (T, T) {
    let k = k & 3;
    let (s, c) = if k & 1 == 1 { (cos, sin) } else { (sin, cos) };
    let s = if k >= 2 { -s } else { s };
    let c = if k == 1 || k == 2 { -c } else { c };
    (s, c)
}

/// [`unit_circle`] in single precision (the wavefront's lanes): the same quarter-turn
/// reduction, then polynomials to the ninth and tenth power (the first left-out terms
/// are below 3e-8); error below 4e-7.
#[inline(always)]
pub(crate) fn unit_circle_f32(v: f32) -> (f32, f32) {
    let x = 4.0 * v;
    let quarter = x.round();
    let t = (x - quarter) * std::f32::consts::FRAC_PI_2;
    let t2 = t * t;
    let sin = t
        * (1.0
            - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 * (1.0 / 362_880.0)))));
    let cos = 1.0
        - t2 * (1.0 / 2.0
            - t2 * (1.0 / 24.0
                - t2 * (1.0 / 720.0 - t2 * (1.0 / 40_320.0 - t2 * (1.0 / 3_628_800.0)))));
    quarter_turns(quarter as i32, sin, cos)
}
