//! Checks of the encodings: the published layout, trilinear weights, the one-blob
//! closed form, and the tensor grid against the reference with its gradients.

use super::*;
use crate::tensor::{from_host, to_host};

#[test]
fn co_slam_layout_matches_the_published_example() {
    // scene0000: extents 8.7 x 9.0 x 3.6 m, voxel 0.04 m: R_fine = 225, b = 1.193.
    let spec = HashGridSpec::co_slam(9.0, 0.04, 16);
    assert!(
        (spec.per_level_scale - 1.193).abs() < 1e-3,
        "{}",
        spec.per_level_scale
    );
    assert_eq!(spec.level_resolution(0), 16);
    assert!((spec.level_scale(15) - 224.0).abs() < 1e-6);
    // Level 0: 16^3 = 4096 vertices fit 2^16: dense, exactly 4096 rows.
    assert_eq!(spec.level_size(0), 4096);
    assert_eq!(spec.vertex_index(0, [3, 2, 1]), 3 + 2 * 16 + 16 * 16);
    // The finest level is hashed into the full table.
    assert_eq!(spec.level_size(15), 1 << 16);
    let v = [100u32, 57, 3];
    let h = (100u32 ^ 57u32.wrapping_mul(2_654_435_761) ^ 3u32.wrapping_mul(805_459_861)) as usize
        % (1 << 16);
    assert_eq!(spec.vertex_index(15, v), h);
}

#[test]
fn trilinear_weights_sum_to_one_and_reproduce_vertex_values() {
    let spec = HashGridSpec {
        levels: 2,
        features: 1,
        base_resolution: 4.0,
        per_level_scale: 2.0,
        log2_table: 10,
    };
    for x in [[0.1, 0.5, 0.9], [0.0, 0.0, 0.0], [0.33, 0.77, 0.51]] {
        for l in 0..2 {
            let c = spec.corners(l, x, 0);
            let sum: f64 = c.iter().map(|(_, w)| w).sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
    }
    // A table holding a linear function of the vertex position reproduces it exactly.
    let (offsets, rows) = spec.offsets();
    let mut table = vec![0.0f32; rows];
    for (l, &off) in offsets.iter().enumerate() {
        let res = spec.level_resolution(l);
        for z in 0..res {
            for y in 0..res {
                for x in 0..res {
                    table[off + spec.vertex_index(l, [x, y, z])] = (x + 2 * y + 3 * z) as f32;
                }
            }
        }
    }
    let p = [0.3, 0.6, 0.2];
    let e = spec.encode_reference(&table, p);
    for (l, value) in e.iter().enumerate() {
        let s = spec.level_scale(l);
        let pos = p.map(|c| c * s + 0.5);
        let expected = pos[0] + 2.0 * pos[1] + 3.0 * pos[2];
        assert!(
            (value - expected).abs() < 1e-4,
            "level {l}: {value} vs {expected}"
        );
    }
}

#[test]
fn one_blob_matches_its_closed_form() {
    // The kernel integrates to one: the bins of any x sum to 1.
    for x in [0.0, 0.13, 0.5, 0.999] {
        let b = one_blob(x, 16);
        assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12, "x {x}");
        assert!(b.iter().all(|v| *v >= 0.0));
    }
    // At a bin centre, the kernel's support (one bin either side) splits symmetrically:
    // the centre bin holds CDF(0.5) - CDF(-0.5) and each neighbour CDF(1.5) - CDF(0.5).
    let x = 7.5 / 16.0;
    let b = one_blob(x, 16);
    let centre = quartic_cdf(0.5) - quartic_cdf(-0.5);
    assert!((b[7] - centre).abs() < 1e-12);
    assert!((b[6] - b[8]).abs() < 1e-12);
    assert!((b[6] - (quartic_cdf(1.5) - quartic_cdf(0.5))).abs() < 1e-12);
    assert!(b[4].abs() < 1e-12, "outside the support");
    // Periodic: x = 0 shares mass with the last bin.
    let z = one_blob(0.0, 16);
    assert!((z[0] - z[15]).abs() < 1e-12 && z[0] > 0.0);
}

#[test]
fn tensor_grid_matches_the_reference_and_its_position_gradient_matches_finite_differences() {
    let device = Device::Cpu;
    let spec = HashGridSpec {
        levels: 3,
        features: 2,
        base_resolution: 8.0,
        per_level_scale: 1.5,
        log2_table: 10,
    };
    let mut grid = HashGrid::new(spec.clone(), 1, device);
    // Replace the tiny init by values large enough to see.
    let (_, rows) = spec.offsets();
    let values: Vec<f32> = (0..rows * 2)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    grid.table = from_host(&values, &[rows, 2], device).set_requires_grad(true);
    let pts = [[0.21f32, 0.47, 0.83], [0.66, 0.12, 0.35]];
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    let x = from_host(&flat, &[2, 3], device).set_requires_grad(true);
    let y = grid.forward(&x);
    let out = to_host(&y);
    for (i, p) in pts.iter().enumerate() {
        let r = spec.encode_reference(&values, p.map(f64::from));
        for (k, v) in r.iter().enumerate() {
            assert!(
                (f64::from(out[i * 6 + k]) - v).abs() < 1e-5,
                "point {i} feature {k}"
            );
        }
    }
    // d(sum of features)/dx against central differences of the reference.
    let grads = crate::tensor::gradients(&y.sum(tch::Kind::Float), &[&x, &grid.table]);
    let gx = to_host(grads[0].as_ref().unwrap());
    let gt = grads[1].as_ref().unwrap();
    assert!(
        crate::tensor::scalar(&gt.abs().sum(tch::Kind::Float)) > 0.0,
        "the table receives gradients"
    );
    let h = 1e-4;
    for (i, p) in pts.iter().enumerate() {
        for d in 0..3 {
            let mut a = p.map(f64::from);
            let mut b = a;
            a[d] += h;
            b[d] -= h;
            let fd = (spec.encode_reference(&values, a).iter().sum::<f64>()
                - spec.encode_reference(&values, b).iter().sum::<f64>())
                / (2.0 * h);
            assert!(
                (fd - f64::from(gx[i * 3 + d])).abs() < 1e-2 * fd.abs().max(1.0),
                "point {i} axis {d}: {fd} vs {}",
                gx[i * 3 + d]
            );
        }
    }
}

#[test]
fn a_frozen_table_gives_the_same_values_and_position_gradients() {
    let device = Device::Cpu;
    let spec = HashGridSpec::co_slam(4.0, 0.1, 12);
    let mut grid = HashGrid::new(spec.clone(), 3, device);
    let (_, rows) = spec.offsets();
    let values: Vec<f32> = (0..rows * 2)
        .map(|i| ((i * 104_729) % 997) as f32 / 997.0 - 0.5)
        .collect();
    grid.table = from_host(&values, &[rows, 2], device).set_requires_grad(true);
    let frozen = grid.with_table(crate::tensor::frozen(&grid.table));
    let flat: Vec<f32> = (0..300).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
    let run = |g: &HashGrid| {
        let x = from_host(&flat, &[100, 3], device).set_requires_grad(true);
        let y = g.forward(&x);
        let loss = (&y * &y).sum(tch::Kind::Float);
        let gx = crate::tensor::gradients(&loss, &[&x]).remove(0).unwrap();
        (to_host(&y), to_host(&gx))
    };
    let (ya, ga) = run(&grid);
    let (yb, gb) = run(&frozen);
    let max = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(max(&ya, &yb) < 1e-6, "values {}", max(&ya, &yb));
    assert!(max(&ga, &gb) < 1e-4, "gradients {}", max(&ga, &gb));
    assert!(ga.iter().any(|g| g.abs() > 1e-3), "a real gradient");
}
