//! Deterministic sampling: every random number is a function of (seed, pixel, sample
//! index, dimension), so an image does not depend on thread order or count.
//!
//! The first [`STRATIFIED_DIMENSIONS`] dimensions (the pixel position and the first two
//! bounces) come from a padded, Owen-scrambled Sobol sequence: each 2D pair is
//! the (0, 2)-sequence of Sobol's first two dimensions, and each 1D number the van der
//! Corput sequence, with the sample index shuffled and the coordinates scrambled by
//! hash-based nested uniform scrambling (Burley, "Practical Hash-based Owen
//! Scrambling", JCGT 2020) keyed by (seed, pixel, dimension). Every number on its own
//! is uniform in [0, 1), so estimates are unbiased; together the samples of a pixel
//! are stratified in each dimension and each pair (for power-of-two sample counts,
//! `2^k` samples put one in every elementary interval of area `2^-k`), which lowers
//! the variance of the box-filtered pixel. Later dimensions are independent hashes:
//! stratifying deep bounces costs more than it gains.

/// A stateless generator for one pixel sample; `next_1d` / `next_2d` walk its
/// dimensions.
#[derive(Clone, Copy, Debug)]
pub struct PixelSampler {
    /// Hash of (seed, pixel, sample): the unstratified dimensions.
    key: u64,
    /// Hash of (seed, pixel): the scrambles of the stratified ones.
    pixel: u64,
    /// This sample's index among the pixel's samples, bits reversed (the form the
    /// index shuffle scrambles).
    index_reversed: u32,
    dimension: u32,
}

/// Dimensions drawn from the scrambled Sobol sequence: the pixel position (2), then per
/// bounce the light (1 + 2) and BSDF (1 + 2) samples, for two bounces.
pub const STRATIFIED_DIMENSIONS: u32 = 14;

/// SplitMix64's finaliser: a good 64-bit mix.
#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A 64-bit hash of a list of words (for deriving seeds of scenes, frames, draws).
pub fn hash64(words: &[u64]) -> u64 {
    words.iter().fold(0x243f_6a88_85a3_08d3, |h, w| {
        mix(h ^ mix(*w ^ 0x9e37_79b9_7f4a_7c15))
    })
}

/// The top 24 bits of `h` as a number in [0, 1) (exactly representable).
#[inline]
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Burley's Laine-Karras-style hash: bit `k` of the result depends only on bits
/// `0..=k` of `x` (additions and products with even constants carry upwards only), so
/// on bit-reversed numbers it is a nested uniform (Owen) scramble.
#[inline]
fn laine_karras(mut x: u32, seed: u32) -> u32 {
    x = x.wrapping_add(seed);
    x ^= x.wrapping_mul(0x6c50_b47c);
    x ^= x.wrapping_mul(0xb82f_1e52);
    x ^= x.wrapping_mul(0xc7af_e638);
    x ^= x.wrapping_mul(0x8d22_f6e6);
    x
}

/// Direction numbers of Sobol's second dimension, 32-bit fixed point:
/// `v_0 = 1/2, v_(j+1) = v_j xor v_j / 2` (the primitive polynomial x + 1).
const fn sobol_1_direction_numbers() -> [u32; 32] {
    let mut v = [0u32; 32];
    v[0] = 1 << 31;
    let mut j = 1;
    while j < 32 {
        v[j] = v[j - 1] ^ (v[j - 1] >> 1);
        j += 1;
    }
    v
}

/// Sobol's second dimension with its bits reversed, as XOR tables per byte of the
/// index: entry `[b][x]` is the XOR of the reversed direction numbers of the bits set
/// in byte `b` = `x`.
const SOBOL_1_REVERSED: [[u32; 256]; 4] = {
    let v = sobol_1_direction_numbers();
    let mut t = [[0u32; 256]; 4];
    let mut b = 0;
    while b < 4 {
        let mut x = 0;
        while x < 256 {
            let mut acc = 0u32;
            let mut k = 0;
            while k < 8 {
                if (x >> k) & 1 == 1 {
                    acc ^= v[b * 8 + k];
                }
                k += 1;
            }
            t[b][x] = acc.reverse_bits();
            x += 1;
        }
        b += 1;
    }
    t
};

/// Sobol's second dimension of index `i`, bits reversed (a bit reversal commutes with
/// the XOR of direction numbers).
#[inline]
fn sobol_1_reversed(i: u32) -> u32 {
    let b = i.to_le_bytes().map(usize::from);
    SOBOL_1_REVERSED[0][b[0]]
        ^ SOBOL_1_REVERSED[1][b[1]]
        ^ SOBOL_1_REVERSED[2][b[2]]
        ^ SOBOL_1_REVERSED[3][b[3]]
}

impl PixelSampler {
    /// The sampler of sample `index` of pixel `(u, v)` under `seed`.
    pub fn new(seed: u64, u: u32, v: u32, index: u32) -> Self {
        let pixel = mix(mix(seed ^ 0x5151_7eed) ^ (u64::from(u) << 32 | u64::from(v)));
        PixelSampler {
            key: mix(pixel ^ u64::from(index)),
            pixel,
            index_reversed: index.reverse_bits(),
            dimension: 0,
        }
    }

    /// The scramble seeds of dimension `d`.
    #[cfg(test)]
    fn seeds(&self, d: u32) -> (u32, u32, u32) {
        seeds(self.pixel, d)
    }

    /// The next uniform number in [0, 1).
    #[inline]
    pub fn next_1d(&mut self) -> f32 {
        let d = self.dimension;
        self.dimension += 1;
        if d >= STRATIFIED_DIMENSIONS {
            unit(hashed(self.key, d))
        } else {
            stratified_1d(self.pixel, self.index_reversed, d)
        }
    }

    /// The next two numbers, stratified together.
    #[inline]
    pub fn next_2d(&mut self) -> (f32, f32) {
        let d = self.dimension;
        self.dimension += 2;
        if d >= STRATIFIED_DIMENSIONS {
            (unit(hashed(self.key, d)), unit(hashed(self.key, d + 1)))
        } else {
            stratified_2d(self.pixel, self.index_reversed, d)
        }
    }
}

/// The scramble seeds of stratified dimension `d` of a pixel: the index shuffle and
/// two coordinates.
#[inline]
fn seeds(pixel: u64, d: u32) -> (u32, u32, u32) {
    let h = mix(pixel ^ u64::from(d).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let g = mix(h);
    (h as u32, (h >> 32) as u32, g as u32)
}

/// An unstratified number of dimension `d`.
#[inline]
fn hashed(key: u64, d: u32) -> u32 {
    (mix(key ^ u64::from(d).wrapping_mul(0x9e37_79b9_7f4a_7c15)) >> 32) as u32
}

/// The shuffled sample index, `owen_scramble(index, shuffle)`.
#[inline]
fn shuffled_index(index_reversed: u32, shuffle: u32) -> u32 {
    laine_karras(index_reversed, shuffle).reverse_bits()
}

/// Stratified number `d` of a pixel's sample.
#[inline]
fn stratified_1d(pixel: u64, index_reversed: u32, d: u32) -> f32 {
    let (shuffle, sx, _) = seeds(pixel, d);
    scrambled_1d(index_reversed, shuffle, sx)
}

/// [`stratified_1d`] from the dimension's scramble seeds.
#[inline]
fn scrambled_1d(index_reversed: u32, shuffle: u32, sx: u32) -> f32 {
    let i = shuffled_index(index_reversed, shuffle);
    // owen_scramble(sobol_0(i), sx) with the reversals that cancel left out.
    unit(laine_karras(i, sx).reverse_bits())
}

/// Stratified numbers `d` and `d + 1` of a pixel's sample.
#[inline]
fn stratified_2d(pixel: u64, index_reversed: u32, d: u32) -> (f32, f32) {
    let (shuffle, sx, sy) = seeds(pixel, d);
    scrambled_2d(index_reversed, shuffle, sx, sy)
}

/// [`stratified_2d`] from the dimensions' scramble seeds.
#[inline]
fn scrambled_2d(index_reversed: u32, shuffle: u32, sx: u32, sy: u32) -> (f32, f32) {
    let i = shuffled_index(index_reversed, shuffle);
    // owen_scramble(sobol_0(i), sx) and owen_scramble(sobol_1(i), sy) with the
    // reversals that cancel left out (the reversed Sobol point from its own
    // tables): three bit reversals instead of seven.
    (
        unit(laine_karras(i, sx).reverse_bits()),
        unit(laine_karras(sobol_1_reversed(i), sy).reverse_bits()),
    )
}

/// The samplers of many pixel samples in structure-of-arrays form, all at the same
/// dimension: a wavefront's paths draw a round's numbers in one pass, on SIMD lanes
/// where the CPU has them, bit for bit the numbers of [`PixelSampler`].
#[derive(Clone, Debug, Default)]
pub struct SamplerLanes {
    pixel: Vec<u64>,
    key: Vec<u64>,
    index_reversed: Vec<u32>,
}

impl SamplerLanes {
    /// No lanes.
    pub fn clear(&mut self) {
        self.pixel.clear();
        self.key.clear();
        self.index_reversed.clear();
    }

    /// Number of lanes.
    pub fn len(&self) -> usize {
        self.key.len()
    }

    /// True without lanes.
    pub fn is_empty(&self) -> bool {
        self.key.is_empty()
    }

    /// Adds `sampler` as the last lane (the dimension is the caller's to track).
    pub fn push(&mut self, sampler: &PixelSampler) {
        self.pixel.push(sampler.pixel);
        self.key.push(sampler.key);
        self.index_reversed.push(sampler.index_reversed);
    }

    /// Adds the `spp` samples of pixel `(u, v)` under `seed` as lanes (the samplers of
    /// [`PixelSampler::new`] for indices `0..spp`) and appends each one's first two
    /// numbers, the pixel position, to `x` and `y`.
    pub fn push_pixel(
        &mut self,
        seed: u64,
        (u, v): (u32, u32),
        spp: u32,
        x: &mut Vec<f32>,
        y: &mut Vec<f32>,
    ) {
        let pixel = PixelSampler::new(seed, u, v, 0).pixel;
        let start = self.len();
        self.pixel.resize(start + spp as usize, pixel);
        self.key.extend((0..spp).map(|s| mix(pixel ^ u64::from(s))));
        self.index_reversed.extend((0..spp).map(u32::reverse_bits));
        let at = x.len();
        x.resize(at + spp as usize, 0.0);
        y.resize(at + spp as usize, 0.0);
        draw_2d_lanes(
            &self.pixel[start..],
            &self.key[start..],
            &self.index_reversed[start..],
            0,
            &mut x[at..],
            &mut y[at..],
        );
    }

    /// Moves lane `from` to lane `to` (for compacting the live lanes in order).
    pub fn move_lane(&mut self, from: usize, to: usize) {
        self.pixel[to] = self.pixel[from];
        self.key[to] = self.key[from];
        self.index_reversed[to] = self.index_reversed[from];
    }

    /// Keeps the first `n` lanes.
    pub fn truncate(&mut self, n: usize) {
        self.pixel.truncate(n);
        self.key.truncate(n);
        self.index_reversed.truncate(n);
    }

    /// Number `d` of every lane, into `out` (resized to the lanes).
    pub fn draw_1d(&self, d: u32, out: &mut Vec<f32>) {
        out.resize(self.len(), 0.0);
        draw_1d_lanes(&self.pixel, &self.key, &self.index_reversed, d, out);
    }

    /// Numbers `d` and `d + 1` of every lane, stratified together, into `x` and `y`.
    pub fn draw_2d(&self, d: u32, x: &mut Vec<f32>, y: &mut Vec<f32>) {
        x.resize(self.len(), 0.0);
        y.resize(self.len(), 0.0);
        draw_2d_lanes(&self.pixel, &self.key, &self.index_reversed, d, x, y);
    }
}

/// Lanes whose scramble seeds [`RunSeeds`] looks up together.
const SEED_CHUNK: usize = 64;

/// The scramble seeds of one stratified dimension for a chunk of lanes. A pixel's
/// samples are adjacent lanes, so the seeds (two 64-bit hashes, emulated on AVX2) are
/// computed once per run of lanes of one pixel instead of once per lane.
struct RunSeeds {
    dimension: u32,
    /// The pixel hash of the last lane filled, and its seeds.
    last: Option<(u64, (u32, u32, u32))>,
    shuffle: [u32; SEED_CHUNK],
    sx: [u32; SEED_CHUNK],
    sy: [u32; SEED_CHUNK],
}

impl RunSeeds {
    #[inline(always)]
    fn new(dimension: u32) -> Self {
        RunSeeds {
            dimension,
            last: None,
            shuffle: [0; SEED_CHUNK],
            sx: [0; SEED_CHUNK],
            sy: [0; SEED_CHUNK],
        }
    }

    /// The seeds of the lanes of pixel hashes `pixels` (at most [`SEED_CHUNK`]).
    #[inline(always)]
    fn fill(&mut self, pixels: &[u64]) {
        let lanes = self.shuffle.iter_mut().zip(&mut self.sx).zip(&mut self.sy);
        for (((shuffle, sx), sy), &p) in lanes.zip(pixels) {
            let (_, s) = match self.last {
                Some(last) if last.0 == p => last,
                _ => *self.last.insert((p, seeds(p, self.dimension))),
            };
            (*shuffle, *sx, *sy) = s;
        }
    }
}

// The lane loops are compiled for AVX-512 and AVX2 besides the baseline, and the best
// the CPU runs is picked at run time. Integer arithmetic only: every clone draws the
// same numbers. The dimension's kind (stratified or hashed) is decided once per loop.

#[allow(unsafe_code)] // the macro's dispatch calls a clone only where the CPU has its features
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn draw_1d_lanes(pixel: &[u64], key: &[u64], index_reversed: &[u32], d: u32, out: &mut [f32]) {
    if d >= STRATIFIED_DIMENSIONS {
        for (o, k) in out.iter_mut().zip(key) {
            *o = unit(hashed(*k, d));
        }
    } else {
        let mut run = RunSeeds::new(d);
        for ((o, p), i) in out
            .chunks_mut(SEED_CHUNK)
            .zip(pixel.chunks(SEED_CHUNK))
            .zip(index_reversed.chunks(SEED_CHUNK))
        {
            run.fill(p);
            for (((o, i), shuffle), sx) in o.iter_mut().zip(i).zip(&run.shuffle).zip(&run.sx) {
                *o = scrambled_1d(*i, *shuffle, *sx);
            }
        }
    }
}

#[allow(unsafe_code)] // as for `draw_1d_lanes`
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn draw_2d_lanes(
    pixel: &[u64],
    key: &[u64],
    index_reversed: &[u32],
    d: u32,
    x: &mut [f32],
    y: &mut [f32],
) {
    if d >= STRATIFIED_DIMENSIONS {
        for ((x, y), k) in x.iter_mut().zip(y.iter_mut()).zip(key) {
            (*x, *y) = (unit(hashed(*k, d)), unit(hashed(*k, d + 1)));
        }
    } else {
        let mut run = RunSeeds::new(d);
        for (((x, y), p), i) in x
            .chunks_mut(SEED_CHUNK)
            .zip(y.chunks_mut(SEED_CHUNK))
            .zip(pixel.chunks(SEED_CHUNK))
            .zip(index_reversed.chunks(SEED_CHUNK))
        {
            run.fill(p);
            let seeds = run.shuffle.iter().zip(&run.sx).zip(&run.sy);
            for (((x, y), i), ((shuffle, sx), sy)) in x.iter_mut().zip(y).zip(i).zip(seeds) {
                (*x, *y) = scrambled_2d(*i, *shuffle, *sx, *sy);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Owen scrambling of a 32-bit fixed-point number in [0, 1): the reference the
    /// sampler's shortened form must match.
    fn owen_scramble(x: u32, seed: u32) -> u32 {
        laine_karras(x.reverse_bits(), seed).reverse_bits()
    }

    /// Sobol's first dimension (van der Corput) of index `i`, 32-bit fixed point.
    fn sobol_0(i: u32) -> u32 {
        i.reverse_bits()
    }

    /// Sobol's second dimension of index `i`, bit by bit from the direction numbers.
    fn sobol_1(i: u32) -> u32 {
        let v = sobol_1_direction_numbers();
        (0..32)
            .filter(|k| (i >> k) & 1 == 1)
            .fold(0, |acc, k| acc ^ v[k])
    }

    #[test]
    fn same_inputs_same_numbers_and_they_look_uniform() {
        let a: Vec<f32> = (0..8)
            .map(|_| 0.0)
            .scan(PixelSampler::new(1, 2, 3, 4), |s, _| Some(s.next_1d()))
            .collect();
        let b: Vec<f32> = (0..8)
            .map(|_| 0.0)
            .scan(PixelSampler::new(1, 2, 3, 4), |s, _| Some(s.next_1d()))
            .collect();
        assert_eq!(a, b);
        let mut sum = 0.0f64;
        let n = 100_000;
        for i in 0..n {
            let x = PixelSampler::new(7, i % 300, i / 300, i % 7).next_1d();
            assert!((0.0..1.0).contains(&x));
            sum += f64::from(x);
        }
        assert!((sum / f64::from(n) - 0.5).abs() < 0.005);
    }

    #[test]
    fn the_sampler_draws_the_scrambled_sobol_points_of_the_reference_formulas() {
        // The sampler leaves out reversals that cancel; the numbers must be those of
        // the formulas as written: owen_scramble(sobol_k(owen_scramble(index))).
        for (seed, u, v, index) in [
            (0, 0, 0, 0),
            (3, 10, 20, 5),
            (9, 639, 479, 255),
            (1, 7, 3, 70_000),
        ] {
            let mut s = PixelSampler::new(seed, u, v, index);
            let mut d = 0;
            while d + 3 <= STRATIFIED_DIMENSIONS {
                let (shuffle, sx, _) = s.seeds(d);
                let i = owen_scramble(index, shuffle);
                assert_eq!(s.next_1d(), unit(owen_scramble(sobol_0(i), sx)));
                let (shuffle, sx, sy) = s.seeds(d + 1);
                let i = owen_scramble(index, shuffle);
                let expected = (
                    unit(owen_scramble(sobol_0(i), sx)),
                    unit(owen_scramble(sobol_1(i), sy)),
                );
                assert_eq!(s.next_2d(), expected, "dimension {}", d + 1);
                d += 3;
            }
        }
        for i in [0u32, 1, 2, 255, 256, 65_537, u32::MAX] {
            assert_eq!(sobol_1_reversed(i), sobol_1(i).reverse_bits());
        }
    }

    #[test]
    fn the_lanes_draw_the_numbers_of_the_pixel_samplers_bit_for_bit() {
        let mut scalar: Vec<PixelSampler> = (0..37)
            .map(|i| PixelSampler::new(u64::from(i % 3), i * 17, i % 5, i * 7))
            .collect();
        let mut lanes = SamplerLanes::default();
        for s in &scalar {
            lanes.push(s);
        }
        let (mut x, mut y) = (Vec::new(), Vec::new());
        let mut d = 0;
        // Across the stratified dimensions and into the hashed ones, 1D and 2D draws.
        while d < STRATIFIED_DIMENSIONS + 9 {
            lanes.draw_1d(d, &mut x);
            for (s, x) in scalar.iter_mut().zip(&x) {
                assert_eq!(s.next_1d().to_bits(), x.to_bits(), "dimension {d}");
            }
            lanes.draw_2d(d + 1, &mut x, &mut y);
            for ((s, x), y) in scalar.iter_mut().zip(&x).zip(&y) {
                let (a, b) = s.next_2d();
                assert_eq!((a.to_bits(), b.to_bits()), (x.to_bits(), y.to_bits()));
            }
            d += 3;
        }
        // A pixel's samples pushed at once start with their pixel-position numbers.
        let mut pixel = SamplerLanes::default();
        let (mut px, mut py) = (Vec::new(), Vec::new());
        pixel.push_pixel(4, (33, 21), 5, &mut px, &mut py);
        for s in 0..5 {
            let mut one = PixelSampler::new(4, 33, 21, s);
            assert_eq!(one.next_2d(), (px[s as usize], py[s as usize]));
            let mut lane = Vec::new();
            pixel.draw_1d(9, &mut lane);
            one.next_2d();
            one.next_1d();
            one.next_2d();
            one.next_2d();
            assert_eq!(one.next_1d(), lane[s as usize]);
        }
        // Compacting keeps each lane's numbers.
        lanes.move_lane(5, 0);
        lanes.truncate(1);
        lanes.draw_1d(d, &mut x);
        assert_eq!(x, [scalar[5].next_1d()]);
    }

    #[test]
    fn runs_of_a_pixels_lanes_draw_their_own_numbers_across_seed_chunks() {
        // Pixels of 50, 1, 90 and 30 samples: runs that start and end inside and across
        // the chunks whose seeds are looked up together, and a pixel seen again later.
        let pixels = [((3, 4), 50), ((4, 4), 1), ((9, 2), 90), ((3, 4), 30)];
        let (mut lanes, mut scalar) = (SamplerLanes::default(), Vec::new());
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for ((u, v), spp) in pixels {
            lanes.push_pixel(11, (u, v), spp, &mut x, &mut y);
            scalar.extend((0..spp).map(|s| PixelSampler::new(11, u, v, s)));
        }
        assert!(lanes.len() > 2 * SEED_CHUNK);
        for (s, (x, y)) in scalar.iter_mut().zip(x.iter().zip(&y)) {
            assert_eq!(s.next_2d(), (*x, *y));
        }
        for d in (2..STRATIFIED_DIMENSIONS + 3).step_by(3) {
            lanes.draw_1d(d, &mut x);
            lanes.draw_2d(d + 1, &mut y, &mut x.clone());
            for (i, s) in scalar.iter_mut().enumerate() {
                assert_eq!(s.next_1d().to_bits(), x[i].to_bits(), "lane {i}, dim {d}");
                assert_eq!(s.next_2d().0.to_bits(), y[i].to_bits(), "lane {i}, dim {d}");
            }
        }
    }

    #[test]
    fn sobol_points_are_the_known_ones_and_form_nets() {
        let first: Vec<f32> = (0..8).map(|i| unit(sobol_1(i))).collect();
        assert_eq!(first, [0.0, 0.5, 0.75, 0.25, 0.625, 0.125, 0.375, 0.875]);
        let vdc: Vec<f32> = (0..4).map(|i| unit(sobol_0(i))).collect();
        assert_eq!(vdc, [0.0, 0.5, 0.25, 0.75]);
        // Any aligned block of 2^k points, scrambled, is a (0, k, 2)-net.
        let k = 6;
        for block in [0u32, 3, 1000] {
            let points: Vec<(u32, u32)> = (0..1u32 << k)
                .map(|i| {
                    let i = (block << k) + i;
                    (owen_scramble(sobol_0(i), 7), owen_scramble(sobol_1(i), 9))
                })
                .collect();
            assert_is_net(&points, k);
        }
    }

    /// Every elementary interval of area `2^-k` holds exactly one of the `2^k` points
    /// (32-bit fixed point).
    fn assert_is_net(points: &[(u32, u32)], k: u32) {
        let top = |v: u32, bits: u32| if bits == 0 { 0 } else { v >> (32 - bits) };
        for a in 0..=k {
            let mut seen = vec![false; 1 << k];
            for &(x, y) in points {
                let cell = ((top(x, a) << (k - a)) | top(y, k - a)) as usize;
                assert!(
                    !seen[cell],
                    "two points in a 2^-{a} x 2^-{} interval",
                    k - a
                );
                seen[cell] = true;
            }
        }
    }

    #[test]
    fn owen_scrambling_is_a_nested_bijection() {
        // On k-bit prefixes it permutes the 2^k intervals: scrambling 0..2^k (as the
        // top bits) hits each once, and a number's top bits depend only on its top bits.
        let k = 8;
        let mut seen = vec![false; 1 << k];
        for i in 0..1u32 << k {
            let x = owen_scramble(i << (32 - k), 12345);
            let y = owen_scramble((i << (32 - k)) | 0x00ab_cdef, 12345);
            assert_eq!(x >> (32 - k), y >> (32 - k));
            let top = (x >> (32 - k)) as usize;
            assert!(!seen[top]);
            seen[top] = true;
        }
    }

    #[test]
    fn a_pixels_samples_are_stratified_in_every_stratified_dimension() {
        for spp in [16u32, 64] {
            let k = spp.trailing_zeros();
            let mut samplers: Vec<PixelSampler> =
                (0..spp).map(|i| PixelSampler::new(3, 10, 20, i)).collect();
            let mut d = 0;
            while d + 3 <= STRATIFIED_DIMENSIONS {
                // 1D: one sample per stratum of width 1 / spp.
                let mut strata = vec![0; spp as usize];
                for s in &mut samplers {
                    strata[(s.next_1d() * spp as f32) as usize] += 1;
                }
                assert!(strata.iter().all(|c| *c == 1), "spp {spp}: {strata:?}");
                // 2D: a (0, k, 2)-net.
                let points: Vec<(u32, u32)> = samplers
                    .iter_mut()
                    .map(|s| {
                        let (x, y) = s.next_2d();
                        let fixed = |t: f32| ((t * 16_777_216.0) as u32) << 8;
                        (fixed(x), fixed(y))
                    })
                    .collect();
                assert_is_net(&points, k);
                d += 3;
            }
        }
    }

    #[test]
    fn stratified_numbers_are_uniform_over_pixels() {
        // Over many pixels each dimension's numbers are uniform, in 1D and in 2D, also
        // for sample counts whose grid has more cells than samples.
        for spp in [13u32, 7, 16] {
            let n = 40_000u32;
            let mut line = [0u32; 5];
            let mut square = [0u32; 25];
            for p in 0..n {
                let mut s = PixelSampler::new(9, p, spp, p % spp);
                line[(s.next_1d() * 5.0) as usize] += 1;
                let (x, y) = s.next_2d();
                square[(y * 5.0) as usize * 5 + (x * 5.0) as usize] += 1;
            }
            // Expected counts 8000 and 1600 (binomial sd about 80 and 39).
            for c in line {
                assert!(
                    (f64::from(c) / 8000.0 - 1.0).abs() < 0.05,
                    "spp {spp}: {line:?}"
                );
            }
            for c in square {
                assert!(
                    (f64::from(c) / 1600.0 - 1.0).abs() < 0.12,
                    "spp {spp}: {square:?}"
                );
            }
        }
    }
}
