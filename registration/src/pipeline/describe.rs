//! The describe stage: descriptors for the points of both views.

use nalgebra::Point3;
use rgbd::image::is_valid_depth;
use rgbd::{FramePair, MethodError, RgbdFrame};
use tch::Tensor;

use super::Prepared;
use crate::classic::fpfh::{FPFH_DIM, compute_fpfh};
use crate::classic::sift::{SIFT_DESCRIPTOR_LEN, SiftConfig, detect_and_describe, opencv_grey};
use crate::model::input::ModelInput;
use crate::model::{ModelConfig, RegistrationModel};

/// The points of one view with a descriptor each.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct View {
    /// Points, camera frame, metres.
    pub points: Vec<Point3<f32>>,
    /// Whether each point may match (false where a pixel has no depth).
    pub valid: Vec<bool>,
    /// Row-major descriptors, `dim` values per point.
    pub descriptors: Vec<f32>,
    /// Values per descriptor.
    pub dim: usize,
}

impl View {
    /// Descriptor `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }

    /// The descriptors in [`crate::matching`]'s form.
    pub fn as_descriptors(&self) -> crate::matching::Descriptors<'_> {
        crate::matching::Descriptors {
            data: &self.descriptors,
            dim: self.dim,
        }
    }
}

/// Both views, described.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Described {
    /// The source view.
    pub src: View,
    /// The reference view.
    pub reference: View,
}

/// The learned model with the configuration its input is built for.
pub struct Network {
    /// The model.
    pub model: RegistrationModel,
    /// Its configuration (the test-time K_v2g in place).
    pub config: ModelConfig,
}

impl Network {
    /// The model's input for the pair: view 0 the source, view 1 the reference.
    pub fn input(&self, pair: &FramePair) -> Result<ModelInput, MethodError> {
        ModelInput::new(&[&pair.src_frame, &pair.ref_frame], &self.config)
            .map_err(|e| MethodError::InsufficientData(e.to_string()))
    }
}

/// The describe stage's choices.
pub enum Describer {
    /// No descriptors: the estimate works on the clouds alone.
    None,
    /// FPFH of the prepared clouds (Open3D's `compute_fpfh_feature` with
    /// `KDTreeSearchParamHybrid(radius_m, max_nn)`), optionally L2-normalised.
    Fpfh {
        /// Neighbourhood radius, metres.
        radius_m: f64,
        /// Neighbours, at most.
        max_nn: usize,
        /// Scale each histogram to unit length (for cosine matching).
        normalise: bool,
    },
    /// OpenCV's SIFT on the grey images, keypoints kept where their pixel has depth.
    Sift(SiftConfig),
    /// The learned model's per-pixel descriptors.
    Model(Box<Network>),
}

impl Describer {
    /// Describes both views; `None` for [`Describer::None`].
    pub fn describe(
        &self,
        pair: &FramePair,
        prepared: &Prepared,
    ) -> Result<Option<Described>, MethodError> {
        Ok(Some(match self {
            Describer::None => return Ok(None),
            Describer::Fpfh {
                radius_m,
                max_nn,
                normalise,
            } => {
                let (s, r) = prepared.clouds()?;
                let view = |c: &crate::classic::cloud::PreparedCloud| View {
                    points: c.points.clone(),
                    valid: vec![true; c.len()],
                    descriptors: compute_fpfh(c, *radius_m, *max_nn)
                        .into_iter()
                        .flat_map(|h| if *normalise { unit(h) } else { h })
                        .collect(),
                    dim: FPFH_DIM,
                };
                Described {
                    reference: view(r),
                    src: view(s),
                }
            }
            Describer::Sift(config) => Described {
                reference: sift_view(&pair.ref_frame, config),
                src: sift_view(&pair.src_frame, config),
            },
            Describer::Model(network) => {
                let input = prepared
                    .model_input
                    .as_ref()
                    .ok_or_else(|| MethodError::Other("the model's input was not built".into()))?;
                let features = network.model.describe(input);
                model_views(input, &features)
            }
        }))
    }
}

fn unit(h: [f32; FPFH_DIM]) -> [f32; FPFH_DIM] {
    let n = h.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-9);
    h.map(|x| x / n)
}

/// SIFT keypoints of a frame whose pixel (the keypoint rounded, ties to even) has a
/// valid depth, back-projected, with their 128-value descriptors.
pub fn sift_view(frame: &RgbdFrame, config: &SiftConfig) -> View {
    let grey = opencv_grey(&frame.color);
    let (kps, descriptors) = detect_and_describe(&grey, config);
    let (w, h) = (frame.depth.width as f32, frame.depth.height as f32);
    let mut view = View {
        dim: SIFT_DESCRIPTOR_LEN,
        ..View::default()
    };
    for (kp, d) in kps.iter().zip(descriptors) {
        let (u, v) = (kp.x.round_ties_even(), kp.y.round_ties_even());
        if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
            continue;
        }
        let z = frame.depth.get(u as u32, v as u32);
        if is_valid_depth(z) {
            let p = frame
                .intrinsics
                .backproject(f64::from(u), f64::from(v), f64::from(z));
            view.points.push(p.cast());
            view.valid.push(true);
            view.descriptors.extend(d);
        }
    }
    view
}

/// The model's descriptors (`[2 * side², dim]`, view 0 the source) as two views of the
/// finest pixel level: every pixel, masked where it has no depth.
pub fn model_views(input: &ModelInput, features: &Tensor) -> Described {
    let (_, dim) = features.size2().expect("descriptor rows");
    let dim = dim as usize;
    let host = field::tensor::to_host(features);
    let level = &input.pixels[0];
    let n = level.side * level.side;
    let view = |v: usize| View {
        points: level.points[v * n..(v + 1) * n].to_vec(),
        valid: level.valid[v * n..(v + 1) * n].to_vec(),
        descriptors: host[v * n * dim..(v + 1) * n * dim].to_vec(),
        dim,
    };
    Described {
        src: view(0),
        reference: view(1),
    }
}
