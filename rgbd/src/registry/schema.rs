//! The registry file's schema as serde reads it, before validation: every value that
//! an error must point at keeps its span.

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::color_camera::ColorCamera;
use crate::formats::Format;
use crate::intrinsics::Intrinsics;
use crate::provenance::Provenance;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRegistry {
    #[serde(default)]
    pub(super) datasets: BTreeMap<String, Spanned<RawEntry>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawEntry {
    pub(super) format: Format,
    pub(super) root: Spanned<String>,
    #[serde(default)]
    pub(super) description: Option<String>,
    #[serde(default)]
    pub(super) depth_scale: Option<Spanned<f64>>,
    #[serde(default)]
    pub(super) invalid_depth: Option<Vec<u16>>,
    #[serde(default)]
    pub(super) max_depth_m: Option<Spanned<f64>>,
    #[serde(default)]
    pub(super) intrinsics: Option<Spanned<RawIntrinsics>>,
    #[serde(default)]
    pub(super) color_camera: Option<Spanned<ColorCamera>>,
    #[serde(default)]
    pub(super) auto_exposure: Option<bool>,
    #[serde(default)]
    pub(super) trajectory: Option<String>,
    #[serde(default)]
    pub(super) splits: Option<BTreeMap<String, Spanned<RawSplit>>>,
    #[serde(default)]
    pub(super) provenance: Option<Provenance>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawIntrinsics {
    Values(Intrinsics),
    File(IntrinsicsFile),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct IntrinsicsFile {
    pub(super) file: String,
    #[serde(default)]
    pub(super) width: Option<u32>,
    #[serde(default)]
    pub(super) height: Option<u32>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawSplit {
    Scenes(Vec<String>),
    File { file: String },
}
