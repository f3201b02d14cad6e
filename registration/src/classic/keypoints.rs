//! The settings of the SIFT front end: [`super::sift`] features of both grey images
//! lifted to 3-D by their depth ([`crate::pipeline::describe::sift_view`]), brute-force L2
//! nearest neighbours with Lowe's ratio test ([`crate::pipeline::Matcher::Ratio`]); the
//! pipeline runs RANSAC on the 3-D matches and a Kabsch refit on the inliers.
//!
//! (An ORB/BRIEF front end lived here until SIFT replaced it: on ICL-NUIM's 20 pairs at
//! 20 frames it scored 80 % at 5 deg against SIFT's 100 %, and 23.5 % against 52.9 % on
//! the 17 pairs at 50 frames.)

/// Settings of the SIFT front end.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiftMatchConfig {
    /// The detector and descriptor (OpenCV's defaults).
    pub sift: super::sift::SiftConfig,
    /// Lowe's ratio between the best and second-best L2 distances.
    pub ratio: f32,
    /// Fewer depth-backed matches than this is a failure (METHOD-SOURCES.md §11: 6).
    pub min_matches: usize,
}

impl Default for SiftMatchConfig {
    fn default() -> Self {
        SiftMatchConfig {
            sift: super::sift::SiftConfig::default(),
            ratio: 0.8,
            min_matches: 6,
        }
    }
}
