//! PointMBF's bidirectional fusion (METHOD-SOURCES.md §4.3), one instance per scale:
//! p2i (geometry to vision, K_g2v = 1) gathers each pixel's nearest point feature,
//! projects it to the image width, concatenates it with the image features and maps
//! the pair back with a 1x1 convolution + GroupNorm + ReLU; i2p (vision to geometry)
//! max-pools the features of up to K_v2g pixels around each point, projects them to the
//! point width, concatenates and maps back with a unary block. Both results are added
//! to the features they came to. The gathers use fixed indices (no gradient to the
//! geometry), so gradients reach both branches' features.

use tch::Tensor;

use super::init::Init;
use super::input::Neighbours;
use super::layers::{Unary, max_rows};
use super::params::{Conv2d, GroupNorm, Params};

/// Image features `[v, c, h, w]` as pixel rows `[v h w, c]`.
pub fn pixel_rows(x: &Tensor) -> Tensor {
    let (v, c, h, w) = x.size4().expect("an image batch");
    x.permute([0, 2, 3, 1]).reshape([v * h * w, c])
}

/// Pixel rows `[v h w, c]` back to `[v, c, h, w]`.
pub fn rows_to_image(x: &Tensor, v: i64, h: i64, w: i64) -> Tensor {
    let (_, c) = x.size2().expect("a matrix");
    x.reshape([v, h, w, c]).permute([0, 3, 1, 2])
}

/// One fusion scale between `image` channels and `point` channels (names
/// `p2i_project`, `p2i_conv`, `p2i_norm`, `i2p_project`, `i2p_merge` under its own).
#[derive(Clone, Copy, Debug)]
pub struct Fusion {
    p2i_project: Unary,
    p2i_conv: Conv2d,
    p2i_norm: GroupNorm,
    i2p_project: Unary,
    i2p_merge: Unary,
}

impl Fusion {
    /// A fusion of `image` and `point` channels named `name`.
    pub fn new(init: &mut Init, name: &str, image: usize, point: usize, groups: usize) -> Self {
        Fusion {
            p2i_project: Unary::new(init, &format!("{name}.p2i_project"), point, image, true),
            p2i_conv: init.conv2d(&format!("{name}.p2i_conv"), 2 * image, image, 1, 1),
            p2i_norm: init.group_norm(&format!("{name}.p2i_norm"), groups, image),
            i2p_project: Unary::new(init, &format!("{name}.i2p_project"), image, point, true),
            i2p_merge: Unary::new(init, &format!("{name}.i2p_merge"), 2 * point, point, true),
        }
    }

    /// Fused `(image, points)` from the features before fusion, with each pixel's p2i
    /// point index and each point's i2p pixel neighbours.
    pub fn forward(
        &self,
        p: &Params,
        image: &Tensor,
        points: &Tensor,
        p2i: &[i64],
        i2p: &Neighbours,
    ) -> (Tensor, Tensor) {
        let (v, _, h, w) = image.size4().expect("an image batch");
        let gathered = self.p2i_project.forward_gathered(p, points, p2i);
        let cat = Tensor::cat(&[image, &rows_to_image(&gathered, v, h, w)], 1);
        let to_image = self
            .p2i_norm
            .forward(p, &self.p2i_conv.forward(p, &cat))
            .relu();
        let pooled = max_rows(&pixel_rows(image), &i2p.index, i2p.k);
        let projected = self.i2p_project.forward(p, &pooled);
        let to_points = self
            .i2p_merge
            .forward(p, &Tensor::cat(&[points, &projected], 1));
        debug_assert_eq!(to_points.size(), points.size());
        (image + to_image, points + to_points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use field::tensor::{from_host, gradients, scalar, to_host};
    use tch::Device;

    /// Both directions of one fusion (gathers, max-pool, unary blocks, 1x1 conv, group
    /// norm) against central differences of a nonlinear loss of both outputs, with
    /// respect to image and point features (f32; tolerances for its rounding).
    #[test]
    fn fusion_gradients_match_finite_differences() {
        let mut init = Init::new(11, Device::Cpu);
        let fusion = Fusion::new(&mut init, "fusion", 4, 6, 2);
        let params = init.finish();
        // One view of 2x2 pixels, 3 points. p2i: pixel -> point (3 = none);
        // i2p: 2 pixels per point (4 = none).
        let p2i = vec![0i64, 2, 3, 1];
        let i2p = Neighbours {
            queries: 3,
            supports: 4,
            k: 2,
            index: vec![0, 1, 3, 4, 2, 0],
            count: vec![2, 1, 2],
        };
        let img0: Vec<f32> = (0..16)
            .map(|i| ((i * 37 % 17) as f32 - 8.0) / 5.0)
            .collect();
        let pts0: Vec<f32> = (0..18)
            .map(|i| ((i * 29 % 19) as f32 - 9.0) / 6.0)
            .collect();
        let r1: Vec<f32> = (0..16).map(|i| ((i * 13 % 7) as f32 - 3.0) / 3.0).collect();
        let r2: Vec<f32> = (0..18).map(|i| ((i * 11 % 5) as f32 - 2.0) / 2.0).collect();
        let run = |img: &[f32], pts: &[f32]| {
            let x = from_host(img, &[1, 4, 2, 2], Device::Cpu).set_requires_grad(true);
            let q = from_host(pts, &[3, 6], Device::Cpu).set_requires_grad(true);
            let (a, b) = fusion.forward(&params, &x, &q, &p2i, &i2p);
            let t1 = from_host(&r1, &[1, 4, 2, 2], Device::Cpu);
            let t2 = from_host(&r2, &[3, 6], Device::Cpu);
            let loss =
                (a * t1).tanh().sum(tch::Kind::Float) + (b * t2).tanh().sum(tch::Kind::Float);
            (loss, x, q)
        };
        let (loss, x, q) = run(&img0, &pts0);
        let grads = gradients(&loss, &[&x, &q]);
        let gx = to_host(grads[0].as_ref().unwrap());
        let gp = to_host(grads[1].as_ref().unwrap());
        assert!(gx.iter().chain(&gp).map(|g| g.abs()).sum::<f32>() > 0.1);
        let value = |img: &[f32], pts: &[f32]| scalar(&run(img, pts).0);
        let h = 2e-3f32;
        let check = |fd: f64, g: f32, what: &str| {
            assert!(
                (fd - f64::from(g)).abs() < 2e-2 * fd.abs().max(0.5),
                "{what}: numeric {fd} vs analytic {g}"
            );
        };
        for i in 0..img0.len() {
            let (mut a, mut b) = (img0.clone(), img0.clone());
            a[i] += h;
            b[i] -= h;
            check(
                (value(&a, &pts0) - value(&b, &pts0)) / (2.0 * f64::from(h)),
                gx[i],
                &format!("pixel value {i}"),
            );
        }
        for i in 0..pts0.len() {
            let (mut a, mut b) = (pts0.clone(), pts0.clone());
            a[i] += h;
            b[i] -= h;
            check(
                (value(&img0, &a) - value(&img0, &b)) / (2.0 * f64::from(h)),
                gp[i],
                &format!("point value {i}"),
            );
        }
    }
}
