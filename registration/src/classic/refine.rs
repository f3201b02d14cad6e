//! Refinement as a stage any method can take: `METHOD+icp` runs METHOD and then the
//! point-to-plane ICP that [`super::fpfh()`] ends with (the same clouds and stages,
//! [`super::ClassicConfig`]) from METHOD's estimate, so a learned or external method
//! can be compared with `fpfh` on equal terms.
//!
//! A failure of METHOD is the refined method's failure (there is nothing to refine).
//! The correspondences are METHOD's (they give the inlier ratio); the timings are
//! METHOD's stages followed by `refine` (the clouds' preparation included).

use std::time::Instant;

use rgbd::{Estimate, FramePair, MethodError, RegistrationMethod};

use super::ClassicConfig;
use crate::pipeline::{Prepared, Refiner, Stage};

/// `inner` followed by ICP.
pub struct IcpRefined {
    inner: Box<dyn RegistrationMethod>,
    name: String,
    /// Cloud preparation and ICP stages (the defaults are `fpfh`'s).
    pub config: ClassicConfig,
}

impl IcpRefined {
    /// `inner` refined with the default ICP; named `<inner>+icp`.
    pub fn new(inner: Box<dyn RegistrationMethod>) -> Self {
        let name = format!("{}+icp", inner.name());
        IcpRefined {
            inner,
            name,
            config: ClassicConfig::default(),
        }
    }
}

impl RegistrationMethod for IcpRefined {
    fn name(&self) -> &str {
        &self.name
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let coarse = self.inner.register(pair)?;
        let t0 = Instant::now();
        let prepared = Prepared {
            clouds: Some(self.config.clouds().prepare(pair)?),
            model_input: None,
        };
        let refined = Refiner::Icp(self.config.icp.clone())
            .refine(&prepared, &coarse.est_ref_from_src)?
            .expect("ICP refines");
        let mut e = Estimate::new(refined);
        e.correspondences = coarse.correspondences;
        e.timings = coarse.timings;
        e.timings.push((Stage::Refine.name().into(), t0.elapsed()));
        Ok(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::Intrinsics;
    use rgbd::Pose;
    use rgbd::geometry::pose_error::{rotation_error_deg, translation_error_m};
    use rgbd::synthetic::room_frame;

    /// Answers the ground truth moved by a fixed error, as a coarse method would.
    struct Off(Pose);

    impl RegistrationMethod for Off {
        fn name(&self) -> &str {
            "off"
        }
        fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
            Ok(Estimate::new(
                self.0 * pair.gt_ref_from_src.expect("synthetic ground truth"),
            ))
        }
    }

    struct Fails;

    impl RegistrationMethod for Fails {
        fn name(&self) -> &str {
            "fails"
        }
        fn register(&mut self, _: &FramePair) -> Result<Estimate, MethodError> {
            Err(MethodError::NotConverged("on purpose".into()))
        }
    }

    #[test]
    fn icp_removes_a_coarse_error_and_failures_pass_through() {
        let k = Intrinsics::PRIMESENSE_640X480.resized(128, 96);
        let pair = FramePair::new(room_frame(10, &k, 2.0), room_frame(14, &k, 2.0));
        let gt = pair.gt_ref_from_src.unwrap();
        let error = Pose::from_parts(
            nalgebra::UnitQuaternion::from_euler_angles(0.03, -0.02, 0.025),
            nalgebra::Vector3::new(0.04, -0.03, 0.02),
        );
        let coarse = Off(error).register(&pair).unwrap().est_ref_from_src;
        let mut m = IcpRefined::new(Box::new(Off(error)));
        assert_eq!(m.name(), "off+icp");
        let e = m.register(&pair).unwrap();
        let (r0, t0) = (
            rotation_error_deg(&coarse, &gt),
            translation_error_m(&coarse, &gt),
        );
        let (r1, t1) = (
            rotation_error_deg(&e.est_ref_from_src, &gt),
            translation_error_m(&e.est_ref_from_src, &gt),
        );
        assert!(
            r0 > 2.0 && t0 > 0.04,
            "the fixture's coarse error shows: {r0} deg, {t0} m"
        );
        assert!(
            r1 < 0.5 * r0 && t1 < 0.5 * t0,
            "{r0} -> {r1} deg, {t0} -> {t1} m"
        );
        assert_eq!(e.timings.last().map(|t| t.0.as_str()), Some("refine"));
        let mut f = IcpRefined::new(Box::new(Fails));
        assert!(matches!(
            f.register(&pair),
            Err(MethodError::NotConverged(_))
        ));
    }
}
