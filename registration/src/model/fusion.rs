//! PointMBF's bidirectional fusion (METHOD-SOURCES.md §4.3), one instance per scale:
//! p2i (geometry to vision, K_g2v = 1) gathers each pixel's nearest point feature,
//! projects it to the image width, concatenates it with the image features and maps
//! the pair back with a 1x1 convolution + GroupNorm + ReLU; i2p (vision to geometry)
//! max-pools the features of up to K_v2g pixels around each point, projects them to the
//! point width, concatenates and maps back with a unary block. Both results are added
//! to the features they came to. The gathers use fixed indices (no gradient to the
//! geometry), so gradients reach both branches' features.

use burn::module::Module;
use burn::nn::GroupNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;
use burn::tensor::activation::relu;

use super::init::Init;
use super::input::Neighbours;
use super::layers::{Unary, gather_rows};

/// Image features `[v, c, h, w]` as pixel rows `[v h w, c]`.
pub fn pixel_rows(x: Tensor<4>) -> Tensor<2> {
    let [v, c, h, w] = x.dims();
    x.permute([0, 2, 3, 1]).reshape([v * h * w, c])
}

/// Pixel rows `[v h w, c]` back to `[v, c, h, w]`.
pub fn rows_to_image(x: Tensor<2>, v: usize, h: usize, w: usize) -> Tensor<4> {
    let [_, c] = x.dims();
    x.reshape([v, h, w, c]).permute([0, 3, 1, 2])
}

/// One fusion scale between `image` channels and `point` channels.
#[derive(Module, Debug)]
pub struct Fusion {
    p2i_project: Unary,
    p2i_conv: Conv2d,
    p2i_norm: GroupNorm,
    i2p_project: Unary,
    i2p_merge: Unary,
}

impl Fusion {
    /// A fusion of `image` and `point` channels.
    pub fn new(init: &mut Init, image: usize, point: usize, groups: usize) -> Self {
        Fusion {
            p2i_project: Unary::new(init, point, image, true),
            p2i_conv: init.conv2d(2 * image, image, 1, 1, false),
            p2i_norm: init.group_norm(groups, image),
            i2p_project: Unary::new(init, image, point, true),
            i2p_merge: Unary::new(init, 2 * point, point, true),
        }
    }

    /// Fused `(image, points)` from the features before fusion, with each pixel's p2i
    /// point index and each point's i2p pixel neighbours.
    pub fn forward(
        &self,
        image: Tensor<4>,
        points: Tensor<2>,
        p2i: &[i64],
        i2p: &Neighbours,
    ) -> (Tensor<4>, Tensor<2>) {
        let [v, c, h, w] = image.dims();
        let [n, cp] = points.dims();
        let gathered = self.p2i_project.forward(gather_rows(points.clone(), p2i));
        let cat = Tensor::cat(vec![image.clone(), rows_to_image(gathered, v, h, w)], 1);
        let to_image = relu(self.p2i_norm.forward(self.p2i_conv.forward(cat)));
        let pooled = gather_rows(pixel_rows(image.clone()), &i2p.index)
            .reshape([n, i2p.k, c])
            .max_dim(1)
            .reshape([n, c]);
        let projected = self.i2p_project.forward(pooled);
        let to_points = self
            .i2p_merge
            .forward(Tensor::cat(vec![points.clone(), projected], 1));
        debug_assert_eq!(to_points.dims(), [n, cp]);
        (image + to_image, points + to_points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    /// Both directions of one fusion (gathers, max-pool, unary blocks, 1x1 conv, group
    /// norm) against central differences of a nonlinear loss of both outputs, with
    /// respect to image and point features (f32; tolerances for its rounding).
    #[test]
    fn fusion_gradients_match_finite_differences() {
        let device = Device::flex().autodiff();
        let mut init = Init::new(11, &device);
        let fusion = Fusion::new(&mut init, 4, 6, 2);
        // One view of 2x2 pixels, 3 points. p2i: pixel -> point (4 = none);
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
            let x = Tensor::<4>::from_data(TensorData::new(img.to_vec(), [1, 4, 2, 2]), &device)
                .require_grad();
            let p = Tensor::<2>::from_data(TensorData::new(pts.to_vec(), [3, 6]), &device)
                .require_grad();
            let (a, b) = fusion.forward(x.clone(), p.clone(), &p2i, &i2p);
            let t1 = Tensor::<4>::from_data(TensorData::new(r1.clone(), [1, 4, 2, 2]), &device);
            let t2 = Tensor::<2>::from_data(TensorData::new(r2.clone(), [3, 6]), &device);
            let loss = (a * t1).tanh().sum() + (b * t2).tanh().sum();
            (loss, x, p)
        };
        let (loss, x, p) = run(&img0, &pts0);
        let grads = loss.backward();
        let gx: Vec<f32> = x.grad(&grads).unwrap().to_data().try_to_vec().unwrap();
        let gp: Vec<f32> = p.grad(&grads).unwrap().to_data().try_to_vec().unwrap();
        let value = |img: &[f32], pts: &[f32]| f64::from(run(img, pts).0.into_scalar::<f32>());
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
