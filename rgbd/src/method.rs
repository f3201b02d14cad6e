//! The one interface every registration method implements, so `bench` can measure
//! classic baselines, learned checkpoints and external programs alike.

use std::time::Duration;

use nalgebra::Point3;

use crate::pair::FramePair;
use crate::pose::Pose;

/// A putative correspondence: a source point and the reference point it is matched
/// to, each in its own camera frame, with the method's confidence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// Point of the source frame (source camera coordinates).
    pub src: Point3<f32>,
    /// Matched point of the reference frame (reference camera coordinates).
    pub reference: Point3<f32>,
    /// Confidence in [0, 1] (1 when the method has none).
    pub weight: f32,
}

/// What a method returns for a pair it registered.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    /// The estimated transform from source to reference camera coordinates.
    pub est_ref_from_src: Pose,
    /// The correspondences the estimate came from, if the method has them (used for
    /// the inlier ratio).
    pub correspondences: Option<Vec<Correspondence>>,
    /// Named timings of the method's stages (`registration::pipeline`'s `prepare`,
    /// `describe`, `match`, `estimate`, `refine`; an external program's `process` or
    /// `exchange` and its own `method`).
    pub timings: Vec<(String, Duration)>,
}

impl Estimate {
    /// An estimate with no correspondences or timings.
    pub fn new(est_ref_from_src: Pose) -> Self {
        Estimate {
            est_ref_from_src,
            correspondences: None,
            timings: Vec::new(),
        }
    }
}

/// Why a method produced no estimate for a pair. Every one of these is recorded and
/// counts as a failure in every metric; none is a panic, none drops the pair.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MethodError {
    /// Too little data to work with (e.g. fewer valid points or matches than needed).
    #[error("insufficient data: {0}")]
    InsufficientData(String),
    /// The method ran but did not converge to an answer.
    #[error("did not converge: {0}")]
    NotConverged(String),
    /// The method ran out of time.
    #[error("timed out after {0:?}")]
    Timeout(Duration),
    /// An external program failed or answered garbage.
    #[error("external method failed: {0}")]
    External(String),
    /// Anything else.
    #[error("{0}")]
    Other(String),
}

/// A registration method. Object-safe: the bench holds `Box<dyn RegistrationMethod>`.
pub trait RegistrationMethod: Send {
    /// A short, stable name used in result files and tables (e.g. `icp`, `fpfh`).
    fn name(&self) -> &str;

    /// Estimates `ref_from_src` for one pair. `pair.gt_ref_from_src` must not be read,
    /// except by the `oracle` sanity method.
    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError>;
}
