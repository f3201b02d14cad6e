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
#[path = "sampler_tests.rs"]
mod tests;
