//! The host-side input of the model: everything about a batch of views that is geometry,
//! not learning, computed outside the autodiff graph (METHOD-SOURCES.md §4.2-4.3).
//!
//! Per view (a 128x128 frame after UR&R's preprocessing):
//! - the colour image in [-1, 1], channel-major;
//! - pixel points at three image levels (128², 64², 32²): level 0 back-projects every
//!   pixel, level `l + 1` averages the valid depths of each 2x2 block of level `l` and
//!   back-projects it at the block centre (invalid blocks have no point);
//! - KPConv layers: the valid level-0 points grid-subsampled at 2.5 cm (layer 0), then
//!   at 5 cm and 10 cm (barycentres, KPConv's grid origin `floor(min / dl) dl`);
//! - radius neighbours (closest first, truncated at the layer's limit) for the
//!   convolutions and the strided pools, nearest neighbours for the upsamplings, and the
//!   fusion indices p2i (pixel -> nearest point within r, K_g2v = 1) and i2p (point ->
//!   up to K_v2g pixels within r).
//!
//! Views are stacked: indices are global, and every missing neighbour is the "shadow"
//! index one past the end, which the model maps to a zero row.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use rgbd::geometry::knn::NearestNeighbors;
use rgbd::geometry::voxel::{GridOrigin, voxel_centroids};
use rgbd::preprocess::normalized_color_chw;
use rgbd::{Intrinsics, RgbdFrame};

use super::ModelConfig;

/// Image levels and KPConv layers.
pub const LEVELS: usize = 3;

/// Neighbour lists of a set of queries into a set of supports, padded to `k` with the
/// shadow index (`supports`).
#[derive(Clone, Debug, Default)]
pub struct Neighbours {
    /// Number of queries.
    pub queries: usize,
    /// Number of supports (the shadow index).
    pub supports: usize,
    /// Slots per query.
    pub k: usize,
    /// `queries * k` support indices, closest first.
    pub index: Vec<i64>,
    /// Real neighbours per query.
    pub count: Vec<u32>,
}

impl Neighbours {
    fn stack(parts: Vec<(Vec<Vec<usize>>, usize, usize)>, k_limit: usize) -> Neighbours {
        // parts: per view (lists, query offset unused, support offset), supports total known.
        let k = parts
            .iter()
            .flat_map(|(lists, _, _)| lists.iter().map(Vec::len))
            .max()
            .unwrap_or(0)
            .clamp(1, k_limit.max(1));
        let supports: usize = parts.iter().map(|(_, _, n)| *n).sum();
        let queries: usize = parts.iter().map(|(l, _, _)| l.len()).sum();
        let mut index = Vec::with_capacity(queries * k);
        let mut count = Vec::with_capacity(queries);
        let mut offset = 0;
        for (lists, _, n) in &parts {
            for list in lists {
                count.push(list.len().min(k) as u32);
                for slot in 0..k {
                    index.push(match list.get(slot) {
                        Some(&j) => (offset + j) as i64,
                        None => supports as i64,
                    });
                }
            }
            offset += n;
        }
        Neighbours {
            queries,
            supports,
            k,
            index,
            count,
        }
    }
}

/// The pixel points of one image level, over all views.
#[derive(Clone, Debug, Default)]
pub struct PixelLevel {
    /// Side of the level's square image.
    pub side: usize,
    /// `views * side²` points, row-major per view (the origin where invalid).
    pub points: Vec<Point3<f32>>,
    /// Whether each pixel has depth.
    pub valid: Vec<bool>,
}

/// The points of one KPConv layer, over all views.
#[derive(Clone, Debug, Default)]
pub struct PointLayer {
    /// Stacked points.
    pub points: Vec<Point3<f32>>,
    /// `views + 1` offsets into `points`.
    pub offsets: Vec<usize>,
}

/// A KPConv neighbourhood: neighbour indices plus the support positions relative to
/// their query (`queries * k * 3`, shadow slots far away), which give the kernel
/// influences.
#[derive(Clone, Debug, Default)]
pub struct Neighbourhood {
    /// The neighbour lists.
    pub neighbours: Neighbours,
    /// Relative positions `support - query`, metres.
    pub relative: Vec<f32>,
}

/// Everything the model needs about a batch of views besides its weights.
#[derive(Clone, Debug, Default)]
pub struct ModelInput {
    /// Number of views.
    pub views: usize,
    /// Side of the input image (128).
    pub side: usize,
    /// `views * 3 * side²` colour values in [-1, 1].
    pub image: Vec<f32>,
    /// Pixel points per image level.
    pub pixels: Vec<PixelLevel>,
    /// Points per KPConv layer.
    pub layers: Vec<PointLayer>,
    /// Convolution neighbourhoods of each layer (queries = supports = that layer).
    pub conv: Vec<Neighbourhood>,
    /// Strided neighbourhoods: queries of layer `l + 1` into supports of layer `l`.
    pub pool: Vec<Neighbourhood>,
    /// For each point of layer `l`, its nearest point of layer `l + 1`.
    pub upsample: Vec<Vec<i64>>,
    /// p2i per level: each pixel's nearest point of the layer within r (or the shadow).
    pub p2i: Vec<Vec<i64>>,
    /// i2p per level: up to K pixels per point of the layer within r.
    pub i2p: Vec<Neighbours>,
}

/// Why a batch cannot be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum InputError {
    /// A frame is not square at the model's size.
    #[error(
        "view {view}: frame is {width}x{height}, the model takes {side}x{side} (UR&R preprocessing)"
    )]
    Size {
        /// View index.
        view: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Expected side.
        side: usize,
    },
    /// A frame has no valid depth.
    #[error("view {view}: no valid depth")]
    NoDepth {
        /// View index.
        view: usize,
    },
}

/// Neighbour lists of each query with the supports' positions relative to it.
type Lists = (Vec<Vec<usize>>, Vec<Vec<Vector3<f32>>>);

struct ViewGeometry {
    pixels: Vec<(Vec<Point3<f32>>, Vec<bool>)>,
    layers: Vec<Vec<Point3<f32>>>,
    conv: Vec<Lists>,
    pool: Vec<Lists>,
    upsample: Vec<Vec<usize>>,
    p2i: Vec<Vec<Option<usize>>>,
    i2p: Vec<Vec<Vec<usize>>>,
}

impl ModelInput {
    /// Builds the input of `frames` (each a view), in parallel over views.
    pub fn new(frames: &[&RgbdFrame], config: &ModelConfig) -> Result<ModelInput, InputError> {
        let side = config.image_size;
        check_views(frames, side)?;
        let geometry: Vec<ViewGeometry> = frames
            .par_iter()
            .map(|f| view_geometry(f, config))
            .collect();
        let views = frames.len();
        let mut image = Vec::with_capacity(views * 3 * side * side);
        for f in frames {
            image.extend(normalized_color_chw(&f.color));
        }
        let pixels = (0..LEVELS)
            .map(|l| PixelLevel {
                side: side >> l,
                points: geometry
                    .iter()
                    .flat_map(|g| g.pixels[l].0.iter().copied())
                    .collect(),
                valid: geometry
                    .iter()
                    .flat_map(|g| g.pixels[l].1.iter().copied())
                    .collect(),
            })
            .collect();
        let layers: Vec<PointLayer> = (0..LEVELS)
            .map(|l| {
                let mut offsets = vec![0];
                let mut points = Vec::new();
                for g in &geometry {
                    points.extend(g.layers[l].iter().copied());
                    offsets.push(points.len());
                }
                PointLayer { points, offsets }
            })
            .collect();
        let conv = (0..LEVELS)
            .map(|l| {
                stacked_neighbourhood(
                    geometry
                        .iter()
                        .map(|g| (&g.conv[l], g.layers[l].len()))
                        .collect(),
                    config.neighbour_limits[l],
                )
            })
            .collect();
        let pool = (0..LEVELS - 1)
            .map(|l| {
                stacked_neighbourhood(
                    geometry
                        .iter()
                        .map(|g| (&g.pool[l], g.layers[l].len()))
                        .collect(),
                    config.neighbour_limits[l],
                )
            })
            .collect();
        let (upsample, p2i) = stacked_links(&geometry, &layers);
        let i2p = (0..LEVELS)
            .map(|l| {
                let n = (side >> l) * (side >> l);
                Neighbours::stack(
                    geometry.iter().map(|g| (g.i2p[l].clone(), 0, n)).collect(),
                    config.k_v2g,
                )
            })
            .collect();
        Ok(ModelInput {
            views,
            side,
            image,
            pixels,
            layers,
            conv,
            pool,
            upsample,
            p2i,
            i2p,
        })
    }
}

/// Every view is `side` x `side` in colour and depth and has valid depth.
fn check_views(frames: &[&RgbdFrame], side: usize) -> Result<(), InputError> {
    for (view, f) in frames.iter().enumerate() {
        let (w, h) = f.color.dimensions();
        if w as usize != side
            || h as usize != side
            || f.depth.width as usize != side
            || f.depth.height as usize != side
        {
            return Err(InputError::Size {
                view,
                width: w,
                height: h,
                side,
            });
        }
        if f.depth.valid_count() == 0 {
            return Err(InputError::NoDepth { view });
        }
    }
    Ok(())
}

/// The views' neighbour lists of one level stacked (each `(lists, points)`), padded
/// to `limit`, with the offsets from each query (1e6 in the padding).
fn stacked_neighbourhood(lists: Vec<(&Lists, usize)>, limit: usize) -> Neighbourhood {
    let neighbours = Neighbours::stack(
        lists.iter().map(|(l, n)| (l.0.clone(), 0, *n)).collect(),
        limit,
    );
    let k = neighbours.k;
    let mut relative = Vec::with_capacity(neighbours.queries * k * 3);
    for (l, _) in &lists {
        let rel = &l.1;
        for r in rel.iter() {
            for slot in 0..k {
                let v = r.get(slot).copied().unwrap_or(Vector3::repeat(1e6));
                relative.extend([v.x, v.y, v.z]);
            }
        }
    }
    Neighbourhood {
        neighbours,
        relative,
    }
}

/// Per level, the views' upsampling indices and pixel-to-point links, as indices into
/// the stacked layers (a pixel without a point gets the shadow index, one past the
/// layer's points).
fn stacked_links(
    geometry: &[ViewGeometry],
    layers: &[PointLayer],
) -> (Vec<Vec<i64>>, Vec<Vec<i64>>) {
    let upsample = (0..LEVELS - 1)
        .map(|l| {
            let mut out = Vec::new();
            for (v, g) in geometry.iter().enumerate() {
                let off = layers[l + 1].offsets[v];
                out.extend(g.upsample[l].iter().map(|&j| (off + j) as i64));
            }
            out
        })
        .collect();
    let p2i = (0..LEVELS)
        .map(|l| {
            let shadow = layers[l].points.len() as i64;
            let mut out = Vec::new();
            for (v, g) in geometry.iter().enumerate() {
                let off = layers[l].offsets[v];
                out.extend(
                    g.p2i[l]
                        .iter()
                        .map(|o| o.map_or(shadow, |j| (off + j) as i64)),
                );
            }
            out
        })
        .collect();
    (upsample, p2i)
}

/// Radius of KPConv layer `l` (METHOD-SOURCES.md §4.2: 2.5 x the layer's cell).
pub fn conv_radius_m(config: &ModelConfig, layer: usize) -> f32 {
    (config.voxel_m * 2.5 * f64::from(1u32 << layer)) as f32
}

fn view_geometry(frame: &RgbdFrame, config: &ModelConfig) -> ViewGeometry {
    let pixels = pixel_pyramid(frame, config.image_size);
    let valid0: Vec<Point3<f32>> = pixels[0]
        .0
        .iter()
        .zip(&pixels[0].1)
        .filter(|(_, v)| **v)
        .map(|(p, _)| *p)
        .collect();
    let mut layers = Vec::with_capacity(LEVELS);
    let mut cell = config.voxel_m;
    let mut current = grid_subsample(&valid0, cell);
    for _ in 0..LEVELS {
        layers.push(current.clone());
        cell *= 2.0;
        current = grid_subsample(&current, cell);
    }
    let trees: Vec<NearestNeighbors> = layers.iter().map(|l| NearestNeighbors::new(l)).collect();
    let radius = |l: usize| conv_radius_m(config, l);
    let conv = (0..LEVELS)
        .map(|l| {
            within(
                &trees[l],
                &layers[l],
                &layers[l],
                radius(l),
                config.neighbour_limits[l],
            )
        })
        .collect();
    let pool = (0..LEVELS - 1)
        .map(|l| {
            within(
                &trees[l],
                &layers[l],
                &layers[l + 1],
                radius(l),
                config.neighbour_limits[l],
            )
        })
        .collect();
    let upsample = (0..LEVELS - 1)
        .map(|l| {
            layers[l]
                .iter()
                .map(|q| trees[l + 1].nearest(q).map_or(0, |n| n.index))
                .collect()
        })
        .collect();
    let p2i = (0..LEVELS)
        .map(|l| pixel_to_point(&pixels[l], &trees[l], radius(l)))
        .collect();
    let i2p = (0..LEVELS)
        .map(|l| point_to_pixels(&pixels[l], &layers[l], config.k_v2g, radius(l)))
        .collect();
    ViewGeometry {
        pixels,
        layers,
        conv,
        pool,
        upsample,
        p2i,
        i2p,
    }
}

/// Per level, each pixel's back-projected point and whether its depth is valid: the
/// full image, then depth averaged over valid pixels of 2 x 2 blocks per level.
fn pixel_pyramid(frame: &RgbdFrame, side: usize) -> Vec<(Vec<Point3<f32>>, Vec<bool>)> {
    let mut pixels = Vec::with_capacity(LEVELS);
    let mut depth: Vec<f32> = frame.depth.data.clone();
    let mut intr = frame.intrinsics;
    let mut s = side;
    for level in 0..LEVELS {
        if level > 0 {
            let half = s / 2;
            let mut next = vec![0f32; half * half];
            for v in 0..half {
                for u in 0..half {
                    let (mut sum, mut n) = (0f32, 0);
                    for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let d = depth[(2 * v + dv) * s + 2 * u + du];
                        if rgbd::image::is_valid_depth(d) {
                            sum += d;
                            n += 1;
                        }
                    }
                    next[v * half + u] = if n > 0 { sum / n as f32 } else { 0.0 };
                }
            }
            depth = next;
            // Pixel u of the half image is centred on 2u + 0.5 of the full one.
            intr = Intrinsics {
                fx: intr.fx / 2.0,
                fy: intr.fy / 2.0,
                cx: (intr.cx - 0.5) / 2.0,
                cy: (intr.cy - 0.5) / 2.0,
                width: half as u32,
                height: half as u32,
            };
            s = half;
        }
        let mut pts = Vec::with_capacity(s * s);
        let mut valid = Vec::with_capacity(s * s);
        for v in 0..s {
            for u in 0..s {
                let d = depth[v * s + u];
                if rgbd::image::is_valid_depth(d) {
                    pts.push(
                        intr.backproject(u as f64, v as f64, f64::from(d))
                            .cast::<f32>(),
                    );
                    valid.push(true);
                } else {
                    pts.push(Point3::origin());
                    valid.push(false);
                }
            }
        }
        pixels.push((pts, valid));
    }
    pixels
}

/// For each query, the supports within `r` among its `limit` nearest (indices), and
/// their offsets from it.
fn within(
    tree: &NearestNeighbors,
    supports: &[Point3<f32>],
    queries: &[Point3<f32>],
    r: f32,
    limit: usize,
) -> (Vec<Vec<usize>>, Vec<Vec<Vector3<f32>>>) {
    let mut lists = Vec::with_capacity(queries.len());
    let mut rel = Vec::with_capacity(queries.len());
    for q in queries {
        let nn: Vec<usize> = tree
            .k_nearest(q, limit)
            .into_iter()
            .filter(|n| n.distance <= r)
            .map(|n| n.index)
            .collect();
        rel.push(nn.iter().map(|&j| supports[j] - q).collect());
        lists.push(nn);
    }
    (lists, rel)
}

/// Each valid pixel's nearest point of the level within `r` (None elsewhere).
fn pixel_to_point(
    pixels: &(Vec<Point3<f32>>, Vec<bool>),
    tree: &NearestNeighbors,
    r: f32,
) -> Vec<Option<usize>> {
    pixels
        .0
        .iter()
        .zip(&pixels.1)
        .map(|(p, ok)| {
            if !ok {
                return None;
            }
            tree.nearest(p).filter(|n| n.distance <= r).map(|n| n.index)
        })
        .collect()
}

/// Each point's `k` nearest valid pixels within `r` (pixel indices).
fn point_to_pixels(
    pixels: &(Vec<Point3<f32>>, Vec<bool>),
    layer: &[Point3<f32>],
    k: usize,
    r: f32,
) -> Vec<Vec<usize>> {
    let (pts, valid) = pixels;
    let index: Vec<usize> = (0..pts.len()).filter(|&i| valid[i]).collect();
    let kept: Vec<Point3<f32>> = index.iter().map(|&i| pts[i]).collect();
    let tree = NearestNeighbors::new(&kept);
    layer
        .iter()
        .map(|q| {
            tree.k_nearest(q, k)
                .into_iter()
                .filter(|n| n.distance <= r)
                .map(|n| index[n.index])
                .collect()
        })
        .collect()
}

/// KPConv's grid subsampling: one barycentre per occupied cell of edge `cell_m`, the
/// grid anchored at `floor(min / cell) cell`; cells in (z, y, x) order
/// ([`rgbd::geometry::voxel`], the toolkit's one voxel grid).
pub fn grid_subsample(points: &[Point3<f32>], cell_m: f64) -> Vec<Point3<f32>> {
    voxel_centroids(points, cell_m, GridOrigin::CellMultipleBelowMin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbour_stacking_offsets_views_and_pads_with_the_shadow() {
        let n = Neighbours::stack(
            vec![
                (vec![vec![1, 0], vec![]], 0, 2),
                (vec![vec![0, 1, 2]], 0, 3),
            ],
            2,
        );
        assert_eq!((n.queries, n.supports, n.k), (3, 5, 2));
        assert_eq!(n.index, vec![1, 0, 5, 5, 2, 3]);
        assert_eq!(n.count, vec![2, 0, 2]);
    }
}
