//! Blocks of SIMD lanes: per-lane arrays in single precision, loaded and stored in
//! blocks of [`W`] lanes, so that a pass written as a loop over a block's lanes
//! compiles to SIMD code (the wavefront's and the glossy BSDFs' passes), and the small
//! vector helpers those loops share.

/// Three arrays, one per coordinate or colour channel.
pub(crate) type Lanes3 = [Vec<f32>; 3];

/// Resizes the three arrays to `n` lanes (zeros where they grow).
pub(crate) fn resize3(v: &mut Lanes3, n: usize) {
    for c in v {
        c.resize(n, 0.0);
    }
}

/// The three arrays as slices, for scalar loops (their pointers then stay in
/// registers instead of being reloaded after every store).
pub(crate) fn lanes(v: &Lanes3) -> [&[f32]; 3] {
    let [x, y, z] = v;
    [x, y, z]
}

/// [`lanes`], mutable.
pub(crate) fn lanes_mut(v: &mut Lanes3) -> [&mut [f32]; 3] {
    let [x, y, z] = v;
    [x, y, z]
}

/// Lane `i` of three slices.
#[inline(always)]
pub(crate) fn at(v: &[&[f32]; 3], i: usize) -> [f32; 3] {
    [v[0][i], v[1][i], v[2][i]]
}

/// Sets lane `i` of three slices.
#[inline(always)]
pub(crate) fn set(v: &mut [&mut [f32]; 3], i: usize, x: [f32; 3]) {
    for (c, x) in v.iter_mut().zip(x) {
        c[i] = x;
    }
}

/// `a . b`.
#[inline(always)]
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Sets lane `j` of a block of three arrays.
#[inline(always)]
pub(crate) fn set_column(v: &mut [[f32; W]; 3], j: usize, x: [f32; 3]) {
    for (v, x) in v.iter_mut().zip(x) {
        v[j] = x;
    }
}

/// Lane `j` of a block of three arrays.
#[inline(always)]
pub(crate) fn column(v: &[[f32; W]; 3], j: usize) -> [f32; 3] {
    [v[0][j], v[1][j], v[2][j]]
}

/// `a - b`.
#[inline(always)]
pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The tangent and bitangent of [`crate::bsdf`]'s shading frame around unit `n` (Duff
/// et al. 2017).
#[inline(always)]
pub(crate) fn frame(n: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let sign = 1.0f32.copysign(n[2]);
    let a = -1.0 / (sign + n[2]);
    let b = n[0] * n[1] * a;
    (
        [1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]],
        [b, sign + n[1] * n[1] * a, -n[1]],
    )
}

/// Lanes per block of the SIMD passes.
pub(crate) const W: usize = 16;

/// `n` rounded up to whole blocks.
pub(crate) fn padded(n: usize) -> usize {
    n.div_ceil(W) * W
}

/// Block `b` of `v`.
#[inline(always)]
pub(crate) fn load(v: &[f32], b: usize) -> [f32; W] {
    v[b * W..b * W + W].try_into().expect("a whole block")
}

/// Block `b` of three arrays.
#[inline(always)]
pub(crate) fn load3(v: &Lanes3, b: usize) -> [[f32; W]; 3] {
    [load(&v[0], b), load(&v[1], b), load(&v[2], b)]
}

/// Stores block `b` of `v`.
#[inline(always)]
pub(crate) fn store(v: &mut [f32], b: usize, x: [f32; W]) {
    v[b * W..b * W + W].copy_from_slice(&x);
}

/// Stores block `b` of three arrays.
#[inline(always)]
pub(crate) fn store3(v: &mut Lanes3, b: usize, x: [[f32; W]; 3]) {
    for (v, x) in v.iter_mut().zip(x) {
        store(v, b, x);
    }
}
