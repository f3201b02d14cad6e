//! The records a dataset keeps about itself, shared by the generator that writes
//! them and the exporters and tools that read them: each scene's `scene.json`
//! ([`SceneRecord`], with its [`PairRecord`]s) and the dataset's `manifest.json`
//! ([`Manifest`]).

use std::path::Path;

use rgbd::Intrinsics;
use rgbd::provenance::Provenance;
use serde::{Deserialize, Serialize};

use crate::config::{GenerateConfig, Mode, provenance_of};
use crate::recipe::CeilingLight;

/// The `format` of `manifest.json`.
pub const FORMAT: &str = "sim-rgbd-native/1";

/// Depth PNG units per metre (millimetres).
pub const DEPTH_PNG_UNITS_PER_M: u32 = 1000;

/// How one light differs in a pair's second frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightChange {
    /// Multiplier of the light's intensity.
    pub intensity_scale: f64,
    /// Multiplier per colour channel.
    pub color_scale: [f64; 3],
    /// Offset of the light's centre along x and y, metres.
    pub offset_m: [f64; 2],
}

/// One kept pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairRecord {
    /// Reference frame index.
    pub reference: u32,
    /// Source frame index.
    pub source: u32,
    /// Row-major 4x4 `ref_from_src`.
    pub gt_ref_from_src: [f64; 16],
    /// Overlap ratio (source onto reference, `rgbd::geometry::overlap`).
    pub overlap: f64,
    /// Candidates rejected before this pair.
    pub rejected: u32,
    /// Lighting change of the source frame, per light.
    pub lighting_change: Vec<LightChange>,
}

/// The record of one finished scene (`scene.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// Folder name.
    pub name: String,
    /// Index.
    pub index: u32,
    /// Split.
    pub split: String,
    /// Frames written.
    pub frames: u32,
    /// Triangles in the scene.
    pub triangles: usize,
    /// Pairs (empty in sequence mode).
    pub pairs: Vec<PairRecord>,
    /// The base lights.
    pub lights: Vec<CeilingLight>,
    /// Environment radiance.
    pub environment: [f32; 3],
    /// The objects.
    pub objects: Vec<crate::recipe::PlacedObject>,
    /// Objects skipped because they failed to load.
    pub skipped_objects: Vec<String>,
}

impl SceneRecord {
    /// Reads `scene.json` at `path`; errors name the file and line.
    pub fn read(path: &Path) -> rgbd::Result<SceneRecord> {
        let text = std::fs::read_to_string(path).map_err(|e| rgbd::Error::io(path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| rgbd::Error::invalid(path, format!("line {}: {e}", e.line())))
    }

    /// Writes the record to `path` atomically, as pretty JSON.
    pub fn write(&self, path: &Path) -> rgbd::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("serialisable") + "\n";
        rgbd::io::atomic_write_bytes(path, text.as_bytes())
    }
}

/// Folder name of scene `i`.
pub fn scene_name(i: u32) -> String {
    format!("scene_{i:04}")
}

/// `manifest.json`: what the dataset holds, rebuilt from the finished scenes by every
/// shard that finishes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// Whether every scene of the configuration is there.
    pub complete: bool,
    /// The scenes not finished yet, by folder name.
    #[serde(default)]
    pub missing_scenes: Vec<String>,
    /// Who made the dataset, with which configuration.
    pub provenance: Provenance,
    /// The intrinsics of every frame.
    pub intrinsics: Intrinsics,
    /// Pairs or sequences.
    pub mode: Mode,
    /// [`DEPTH_PNG_UNITS_PER_M`].
    pub depth_png_units_per_m: u32,
    /// The finished scenes, in index order.
    pub scenes: Vec<ManifestScene>,
}

/// A finished scene as the manifest lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManifestScene {
    /// Folder name under `scenes/`.
    pub name: String,
    /// `train` or `val`.
    pub split: String,
    /// Frames written.
    pub frames: u32,
    /// Triangles in the scene.
    pub triangles: usize,
    /// Objects placed.
    pub objects: usize,
    /// Objects skipped because they failed to load.
    pub skipped_objects: usize,
    /// The pairs (empty in sequence mode).
    pub pairs: Vec<PairRecord>,
}

impl Manifest {
    /// The manifest of a dataset made with `config` whose finished scenes are `scenes`
    /// and whose unfinished ones are `missing`.
    pub fn new(config: &GenerateConfig, scenes: &[SceneRecord], missing: Vec<String>) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            complete: missing.is_empty(),
            missing_scenes: missing,
            provenance: provenance_of(config),
            intrinsics: config.intrinsics(),
            mode: config.mode,
            depth_png_units_per_m: DEPTH_PNG_UNITS_PER_M,
            scenes: scenes
                .iter()
                .map(|s| ManifestScene {
                    name: s.name.clone(),
                    split: s.split.clone(),
                    frames: s.frames,
                    triangles: s.triangles,
                    objects: s.objects.len(),
                    skipped_objects: s.skipped_objects.len(),
                    pairs: s.pairs.clone(),
                })
                .collect(),
        }
    }

    /// Parses the bytes of `path`; errors name the file and line, and a manifest of
    /// another format is refused.
    pub fn parse(path: &Path, bytes: &[u8]) -> rgbd::Result<Manifest> {
        let m: Manifest = serde_json::from_slice(bytes)
            .map_err(|e| rgbd::Error::invalid(path, format!("line {}: {e}", e.line())))?;
        if m.format != FORMAT {
            return Err(rgbd::Error::invalid(
                path,
                format!("format {:?} is not {FORMAT:?}", m.format),
            ));
        }
        Ok(m)
    }

    /// Reads `manifest.json` at `path`, as [`Manifest::parse`].
    pub fn read(path: &Path) -> rgbd::Result<Manifest> {
        let bytes = std::fs::read(path).map_err(|e| rgbd::Error::io(path, e))?;
        Manifest::parse(path, &bytes)
    }

    /// The file's text: pretty JSON with every object's keys in sorted order (as
    /// `serde_json`'s maps keep them), and a final newline.
    pub fn to_json(&self) -> String {
        let value = serde_json::to_value(self).expect("serialisable");
        serde_json::to_string_pretty(&value).expect("serialisable") + "\n"
    }
}
