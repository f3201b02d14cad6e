//! Checks of the sampler: the reference formulas of scrambled Sobol points, their nets
//! and stratification, determinism, and the lanes against the per-pixel draws.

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
