//! The field itself: scene bounds, the hash grid and the decoders behind one query, and
//! the rendering of rays through it.
//!
//! Bounds come from the back-projected depth of the keyframes under the *current
//! estimated* poses plus a margin (METHOD-SOURCES.md §5.4, recommendation), never from
//! ground truth. World positions are normalised per axis to [0, 1] over the bounds and
//! clamped (Co-SLAM does not clamp; samples far outside the box would otherwise hash
//! to arbitrary cells).

use rgbd::{Pose, RgbdFrame};
use tch::{Device, Tensor};

use crate::decoder::{DecoderConfig, Decoders, one_blob_tensor};
use crate::encoding::{HashGrid, HashGridSpec};
use crate::render::{composite, sdf_weights};
use crate::tensor::from_host;

/// An axis-aligned box in world coordinates, metres.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bounds {
    /// Lower corner.
    pub min_m: [f64; 3],
    /// Upper corner.
    pub max_m: [f64; 3],
}

impl Bounds {
    /// The box of the back-projected valid depth of `frames` under `world_from_camera`
    /// (every `stride`-th pixel in each direction), grown by `margin_m` on every side.
    /// `None` when no frame has valid depth.
    pub fn from_depth(
        frames: &[RgbdFrame],
        world_from_camera: &[Pose],
        stride: u32,
        margin_m: f64,
    ) -> Option<Bounds> {
        let mut min_m = [f64::INFINITY; 3];
        let mut max_m = [f64::NEG_INFINITY; 3];
        for (frame, pose) in frames.iter().zip(world_from_camera) {
            let k = &frame.intrinsics;
            for v in (0..frame.depth.height).step_by(stride.max(1) as usize) {
                for u in (0..frame.depth.width).step_by(stride.max(1) as usize) {
                    let d = frame.depth.get(u, v);
                    if !rgbd::image::is_valid_depth(d) {
                        continue;
                    }
                    let p = pose.transform_point(&k.backproject(
                        f64::from(u),
                        f64::from(v),
                        f64::from(d),
                    ));
                    for a in 0..3 {
                        min_m[a] = min_m[a].min(p[a]);
                        max_m[a] = max_m[a].max(p[a]);
                    }
                }
            }
        }
        min_m[0].is_finite().then(|| Bounds {
            min_m: min_m.map(|v| v - margin_m),
            max_m: max_m.map(|v| v + margin_m),
        })
    }

    /// Extent along each axis, metres.
    pub fn extent_m(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.max_m[a] - self.min_m[a])
    }

    /// Positions `[n, 3]` normalised to [0, 1] per axis and clamped.
    pub fn normalise(&self, world: &Tensor) -> Tensor {
        let device = world.device();
        let min: Vec<f32> = self.min_m.iter().map(|v| *v as f32).collect();
        let inv: Vec<f32> = self.extent_m().iter().map(|e| (1.0 / e) as f32).collect();
        let min = from_host(&min, &[1, 3], device);
        let inv = from_host(&inv, &[1, 3], device);
        ((world - min) * inv).clamp(0.0, 1.0)
    }
}

/// Layout of the field.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FieldConfig {
    /// SDF voxel: the finest grid resolution is `largest extent / voxel_m` (Co-SLAM ScanNet
    /// 0.04 m).
    pub voxel_m: f64,
    /// log2 of the hash table size per level (16 to 19).
    pub log2_table: u32,
    /// One-blob bins per coordinate (16).
    pub one_blob_bins: usize,
    /// Decoder widths.
    pub decoder: DecoderConfig,
    /// Truncation, metres (0.1).
    pub truncation_m: f64,
}

impl Default for FieldConfig {
    fn default() -> Self {
        FieldConfig {
            voxel_m: 0.04,
            log2_table: 16,
            one_blob_bins: 16,
            decoder: DecoderConfig::default(),
            truncation_m: 0.1,
        }
    }
}

/// The neural field: a hash grid and the two decoders over fixed bounds.
#[derive(Debug)]
pub struct Field {
    /// The hash-grid encoding.
    pub grid: HashGrid,
    /// SDF and colour MLPs.
    pub decoders: Decoders,
    /// Scene box.
    pub bounds: Bounds,
    /// One-blob bins.
    pub one_blob_bins: usize,
}

/// What rendering a set of rays produces.
pub struct Rendered {
    /// Colour `[rays, 3]`.
    pub color: Tensor,
    /// Depth `[rays, 1]`, metres.
    pub depth: Tensor,
    /// Raw SDF `[rays, samples]` (truncation units).
    pub sdf: Tensor,
}

impl Field {
    /// A freshly initialised field over `bounds`, every weight drawn from `seed`.
    pub fn new(bounds: Bounds, config: &FieldConfig, seed: u64, device: Device) -> Self {
        let extent = bounds.extent_m().into_iter().fold(0.0, f64::max);
        let spec = HashGridSpec::co_slam(extent, config.voxel_m, config.log2_table);
        let grid_dim = spec.output_dim();
        Field {
            grid: HashGrid::new(spec, seed, device),
            decoders: Decoders::new(
                grid_dim,
                3 * config.one_blob_bins,
                &config.decoder,
                seed.wrapping_add(1),
                device,
            ),
            bounds,
            one_blob_bins: config.one_blob_bins,
        }
    }

    /// `(sdf [n, 1], rgb [n, 3])` at world positions `[n, 3]`.
    pub fn query(&self, world: &Tensor) -> (Tensor, Tensor) {
        let x = self.bounds.normalise(world);
        let g = self.grid.forward(&x);
        let b = one_blob_tensor(&x, self.one_blob_bins);
        self.decoders.forward(&g, &b)
    }

    /// Hash-grid features at world positions `[n, 3]` (for the smoothness term).
    pub fn grid_features(&self, world: &Tensor) -> Tensor {
        self.grid.forward(&self.bounds.normalise(world))
    }

    /// Renders rays: per ray a world origin and direction (`[rays, 3]`, the direction with
    /// unit camera z so that `z` is z-depth) and sorted sample depths `z` (host,
    /// `[rays, samples]` row-major).
    pub fn render(
        &self,
        origins: &Tensor,
        directions: &Tensor,
        z: &[f32],
        truncation_m: f64,
    ) -> Rendered {
        let device = origins.device();
        let rays = origins.size()[0] as usize;
        let samples = z.len() / rays.max(1);
        let zt = from_host(z, &[rays, samples, 1], device);
        let (r, s) = (rays as i64, samples as i64);
        let points = origins.reshape([r, 1, 3]) + directions.reshape([r, 1, 3]) * zt;
        let (sdf, rgb) = self.query(&points.reshape([r * s, 3]));
        let sdf = sdf.reshape([r, s]);
        let rgb = rgb.reshape([r, s, 3]);
        let weights = sdf_weights(&sdf, z, truncation_m);
        let (color, depth) = composite(&weights, &rgb, z);
        Rendered { color, depth, sdf }
    }

    /// The same field without gradients (tracking's frozen field), sharing the tensors.
    pub fn frozen(&self) -> Field {
        self.with_tensors(crate::tensor::frozen)
    }

    /// The same field sharing the tensors (parameters stay parameters).
    pub fn shallow_clone(&self) -> Field {
        self.with_tensors(Tensor::shallow_clone)
    }

    /// The field with every tensor passed through `f`.
    fn with_tensors(&self, f: impl Fn(&Tensor) -> Tensor) -> Field {
        Field {
            grid: self.grid.with_table(f(&self.grid.table)),
            decoders: self.decoders.map(&f),
            bounds: self.bounds,
            one_blob_bins: self.one_blob_bins,
        }
    }

    /// Every parameter: the table, then the decoders' weights (the optimisers' order).
    pub fn parameters(&self) -> [&Tensor; 5] {
        let [a, b, c, d] = self.decoders.weights();
        [&self.grid.table, a, b, c, d]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::{DepthImage, Intrinsics};

    #[test]
    fn bounds_cover_the_back_projected_depth_plus_the_margin() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 2.0,
            cy: 1.0,
            width: 5,
            height: 3,
        };
        let mut depth = DepthImage::zeros(5, 3);
        depth.set(0, 0, 2.0);
        depth.set(4, 2, 1.0);
        let frame = RgbdFrame {
            id: "0".into(),
            timestamp: None,
            color: rgbd::ColorImage::new(5, 3),
            depth,
            intrinsics: k,
            world_from_camera: None,
        };
        let pose = Pose::from_parts(
            nalgebra::UnitQuaternion::identity(),
            nalgebra::Vector3::new(1.0, 0.0, 0.0),
        );
        let b = Bounds::from_depth(&[frame], &[pose], 1, 0.2).unwrap();
        // Points: (-0.04, -0.02, 2) and (0.02, 0.01, 1), shifted by x + 1.
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(b.min_m[0], 0.96 - 0.2) && close(b.max_m[0], 1.02 + 0.2));
        assert!(close(b.min_m[2], 0.8) && close(b.max_m[2], 2.2));
        assert!(close(b.min_m[1], -0.22) && close(b.max_m[1], 0.21));
    }
}
