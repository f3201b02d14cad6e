//! Deterministic sampling: every random number is a hash of (seed, pixel, sample index,
//! dimension), so an image does not depend on thread order or count. The first two
//! dimensions of each sample (the position inside the pixel) are stratified on a
//! `sqrt(spp)` grid with a hashed jitter in each cell.

/// A stateless generator for one pixel sample; `next` walks its dimensions.
#[derive(Clone, Copy, Debug)]
pub struct PixelSampler {
    key: u64,
    dimension: u32,
}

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

impl PixelSampler {
    /// The sampler of sample `index` of pixel `(u, v)` under `seed`.
    pub fn new(seed: u64, u: u32, v: u32, index: u32) -> Self {
        let key = mix(
            mix(mix(seed ^ 0x5151_7eed) ^ (u64::from(u) << 32 | u64::from(v))) ^ u64::from(index),
        );
        PixelSampler { key, dimension: 0 }
    }

    /// The next uniform number in [0, 1).
    #[inline]
    pub fn next_1d(&mut self) -> f32 {
        let h = mix(self.key ^ u64::from(self.dimension).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        self.dimension += 1;
        // 24 random bits: exactly representable, strictly below 1.
        (h >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Two numbers.
    #[inline]
    pub fn next_2d(&mut self) -> (f32, f32) {
        (self.next_1d(), self.next_1d())
    }
}

/// The position in the pixel of sample `index` of `spp`: stratified over a
/// `ceil(sqrt(spp))` grid, jittered inside its cell.
pub fn pixel_offset(sampler: &mut PixelSampler, index: u32, spp: u32) -> (f32, f32) {
    let n = (f64::from(spp).sqrt().ceil() as u32).max(1);
    let cell = index % (n * n);
    let (cx, cy) = (cell % n, cell / n);
    let (jx, jy) = sampler.next_2d();
    ((cx as f32 + jx) / n as f32, (cy as f32 + jy) / n as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn pixel_offsets_are_stratified() {
        let spp = 16;
        let mut cells = [0u32; 16];
        for i in 0..spp {
            let mut s = PixelSampler::new(3, 10, 10, i);
            let (x, y) = pixel_offset(&mut s, i, spp);
            cells[(y * 4.0) as usize * 4 + (x * 4.0) as usize] += 1;
        }
        assert!(cells.iter().all(|c| *c == 1), "{cells:?}");
    }
}
