//! What determines a dataset's bytes: the generator's configuration
//! ([`GenerateConfig`], hashed into every record it writes) with its checks, the
//! provenance it records, and why a run stops ([`GenerateError`]).

use std::path::{Path, PathBuf};

use render::accel::{self, Backend};
use rgbd::Intrinsics;
use rgbd::provenance::Provenance;
use serde::{Deserialize, Serialize};
use sha2::Digest;

use crate::objects::source::ObjectSource;
use crate::poses::{PairConfig, SequenceConfig};
use crate::recipe::RecipeConfig;

/// Pairs of frames, or smooth sequences.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Camera pairs filtered by overlap (the paper's Sim-RGBD).
    Pairs,
    /// Smooth trajectories with ground truth per frame.
    Sequence,
}

/// The ray-casting backend of a run: one of the renderer's two fast ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CasterBackend {
    /// Embree 3.
    Embree,
    /// obvhs (pure Rust).
    Obvhs,
}

impl CasterBackend {
    /// The renderer's backend.
    pub fn backend(self) -> Backend {
        match self {
            CasterBackend::Embree => Backend::Embree,
            CasterBackend::Obvhs => Backend::Obvhs,
        }
    }
}

/// Everything that determines a dataset's bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateConfig {
    /// Number of scenes.
    pub scenes: u32,
    /// Pairs per scene (pairs mode).
    pub pairs_per_scene: u32,
    /// Train/validation proportions (the paper: 60 and 30 of 90).
    pub split: [u32; 2],
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Samples per pixel.
    pub spp: u32,
    /// Maximum path vertices.
    pub max_depth: u32,
    /// The seed.
    pub seed: u64,
    /// Where the objects come from (written as given: `procedural`, `shapenet:PATH`, ...).
    pub objects_from: ObjectSource,
    /// Pairs or sequences.
    pub mode: Mode,
    /// The recipe.
    pub recipe: RecipeConfig,
    /// Pair sampling.
    pub pairs: PairConfig,
    /// Sequence sampling.
    pub sequence: SequenceConfig,
    /// A pair is kept when its overlap exceeds this.
    pub min_overlap: f64,
    /// Candidate pairs tried per kept pair before the scene is an error.
    pub max_tries_per_pair: u32,
    /// Strength of the lighting change between a pair's frames (0 = none).
    pub lighting_change: f64,
    /// Write camera-frame normals.
    pub normals: bool,
    /// Write instance ids.
    pub instances: bool,
    /// Ray-casting backend.
    pub backend: CasterBackend,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            scenes: 90,
            pairs_per_scene: 400,
            split: [60, 30],
            width: 640,
            height: 480,
            spp: 16,
            max_depth: 6,
            seed: 0,
            objects_from: ObjectSource::Procedural {
                categories: Vec::new(),
            },
            mode: Mode::Pairs,
            recipe: RecipeConfig::default(),
            pairs: PairConfig::default(),
            sequence: SequenceConfig::default(),
            min_overlap: 0.3,
            max_tries_per_pair: 200,
            lighting_change: 0.3,
            normals: false,
            instances: true,
            backend: CasterBackend::Embree,
        }
    }
}

impl GenerateConfig {
    /// The configuration in the JSON file `path`: a dataset's `simgen.json` (the
    /// config beside its hash) or the config object alone. Every field must be there
    /// and no other; errors name the file, line and field.
    pub fn load(path: &Path) -> Result<GenerateConfig, GenerateError> {
        let text = std::fs::read_to_string(path).map_err(|e| rgbd::Error::io(path, e))?;
        // serde_json's messages end with the line and column.
        let at = |e: serde_json::Error| rgbd::Error::invalid(path, e.to_string());
        let value: serde_json::Value = serde_json::from_str(&text).map_err(at)?;
        // Parsed from the text again, so that an error carries its line and column.
        let config: GenerateConfig = if value.get("config_hash").is_some() {
            /// A dataset's `simgen.json`.
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Claim {
                #[serde(rename = "config_hash")]
                _hash: String,
                config: GenerateConfig,
            }
            serde_json::from_str::<Claim>(&text).map_err(at)?.config
        } else {
            serde_json::from_str(&text).map_err(at)?
        };
        config.validate().map_err(|error| GenerateError::Setting {
            file: Some(path.to_path_buf()),
            error,
        })?;
        Ok(config)
    }

    /// SHA-256 of the canonical JSON of the config (hex, first 16 digits).
    pub fn hash(&self) -> String {
        let json = serde_json::to_vec(self).expect("serialisable");
        let digest = sha2::Sha256::digest(&json);
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }

    /// The intrinsics of every frame: the PrimeSense 640x480 camera (fx = fy = 525)
    /// scaled to the image size, principal point at the centre.
    pub fn intrinsics(&self) -> Intrinsics {
        let mut k = Intrinsics::PRIMESENSE_640X480.resized(self.width, self.height);
        k.cx = f64::from(self.width) / 2.0 - 0.5;
        k.cy = f64::from(self.height) / 2.0 - 0.5;
        k
    }

    /// Frames per scene.
    pub fn frames_per_scene(&self) -> u32 {
        match self.mode {
            Mode::Pairs => 2 * self.pairs_per_scene,
            Mode::Sequence => self.sequence.frames,
        }
    }

    /// The split of scene `i`: the first `round(n * train / (train + val))` are `train`.
    pub fn split_of(&self, i: u32) -> &'static str {
        let total = u64::from(self.split[0] + self.split[1]).max(1);
        let train =
            ((u64::from(self.scenes) * u64::from(self.split[0]) + total / 2) / total) as u32;
        if i < train { "train" } else { "val" }
    }

    /// Checks ranges; the error names the setting by its key in the config file and by
    /// the flag that sets it.
    pub fn validate(&self) -> Result<(), SettingError> {
        let bad = |key, flag, value: String, expected| {
            Err(SettingError {
                key,
                flag,
                value,
                expected,
            })
        };
        if self.scenes == 0 {
            return bad("scenes", "scenes", "0".into(), "at least 1");
        }
        if self.width < 8 {
            return bad("width", "width", self.width.to_string(), "at least 8");
        }
        if self.height < 8 {
            return bad("height", "height", self.height.to_string(), "at least 8");
        }
        if self.spp == 0 {
            return bad("spp", "spp", "0".into(), "at least 1");
        }
        if self.max_depth == 0 {
            return bad("max_depth", "max-depth", "0".into(), "at least 1");
        }
        if !(0.0..1.0).contains(&self.min_overlap) {
            let v = self.min_overlap.to_string();
            return bad("min_overlap", "min-overlap", v, "in [0, 1)");
        }
        if !(0.0..=1.0).contains(&self.lighting_change) {
            let v = self.lighting_change.to_string();
            return bad("lighting_change", "lighting-change", v, "in [0, 1]");
        }
        if self.mode == Mode::Pairs && self.pairs_per_scene == 0 {
            return bad(
                "pairs_per_scene",
                "pairs-per-scene",
                "0".into(),
                "at least 1",
            );
        }
        if self.mode == Mode::Sequence && self.sequence.frames < 2 {
            let v = self.sequence.frames.to_string();
            return bad("sequence.frames", "sequence-frames", v, "at least 2");
        }
        let s = self.recipe.object_size_m;
        if !(s[0] > 0.0 && s[0] <= s[1]) {
            let v = format!("{s:?}");
            return bad("recipe.object_size_m", "object-size-m", v, "0 < min <= max");
        }
        Ok(())
    }
}

/// A setting outside its range ([`GenerateConfig::validate`]): its key in a config file
/// (`simgen.json`, `--config`) and the flag that sets it, with the value and what it
/// must be.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{key} (--{flag}) is {value}; it must be {expected}")]
pub struct SettingError {
    /// The key in the config's JSON (dotted for nested settings).
    pub key: &'static str,
    /// The command-line flag, without its dashes.
    pub flag: &'static str,
    /// The value given.
    pub value: String,
    /// What it must be.
    pub expected: &'static str,
}

/// Why generation stopped.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A setting outside its range, in the config file `file` when it came from one.
    #[error("{}{error}", file.as_ref().map(|f| format!("{}: ", f.display())).unwrap_or_default())]
    Setting {
        /// The config file the setting was read from (none: the command line).
        file: Option<PathBuf>,
        /// Which setting.
        error: SettingError,
    },
    /// The output folder holds a dataset made with another configuration.
    #[error(
        "{} holds a dataset made with another configuration (hash {existing}, this run {this}); use the same arguments to resume, or another --out",
        out.display()
    )]
    OtherConfiguration {
        /// The output folder.
        out: PathBuf,
        /// The hash in its `simgen.json` (`?` when unreadable).
        existing: String,
        /// This run's hash.
        this: String,
    },
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] rgbd::Error),
    /// An object could not be loaded.
    #[error(transparent)]
    Object(#[from] crate::objects::LoadError),
    /// The ray caster could not be built.
    #[error(transparent)]
    Accel(#[from] accel::AccelError),
    /// Another process is writing the scene.
    #[error(
        "scene {scene} is being written by {holder} (it holds {}); skipped here, rerun when it is done",
        lock.display()
    )]
    Busy {
        /// Scene index.
        scene: u32,
        /// Who holds the lock.
        holder: rgbd::io::HeldBy,
        /// The lock file.
        lock: PathBuf,
    },
    /// No acceptable pair was found.
    #[error(
        "scene {scene}, pair {pair}: no candidate reached overlap > {min_overlap} in {tries} tries (best {best:.3}); lower --min-overlap or check the scene"
    )]
    NoPair {
        /// Scene index.
        scene: u32,
        /// Pair index.
        pair: u32,
        /// The threshold.
        min_overlap: f64,
        /// Tries spent.
        tries: u32,
        /// Best overlap seen.
        best: f64,
    },
}

/// The provenance of a run with `config`: this program, [`GenerateConfig::hash`], the
/// seed and the toolkit's git revision.
pub fn provenance_of(config: &GenerateConfig) -> Provenance {
    Provenance {
        generator: Some(format!("simgen {}", env!("CARGO_PKG_VERSION"))),
        config_hash: Some(config.hash()),
        seed: Some(config.seed),
        git_revision: Some(rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_load_from_a_claim_or_alone_and_bad_fields_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let c = GenerateConfig {
            scenes: 3,
            spp: 2,
            objects_from: "procedural:chair".parse().unwrap(),
            backend: CasterBackend::Obvhs,
            ..GenerateConfig::default()
        };
        let claim = dir.path().join("simgen.json");
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "config_hash": c.hash(),
            "config": c,
        }))
        .unwrap();
        std::fs::write(&claim, &text).unwrap();
        assert_eq!(GenerateConfig::load(&claim).unwrap(), c);
        let alone = dir.path().join("config.json");
        std::fs::write(&alone, serde_json::to_string_pretty(&c).unwrap()).unwrap();
        assert_eq!(GenerateConfig::load(&alone).unwrap(), c);
        // A misspelt field, a missing one and an out-of-range one are errors naming it.
        let typo = text.replace("\"spp\"", "\"sppp\"");
        std::fs::write(&claim, &typo).unwrap();
        let e = GenerateConfig::load(&claim).unwrap_err().to_string();
        assert!(
            e.contains("sppp") && e.contains("simgen.json") && e.contains("line"),
            "{e}"
        );
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["config"]["recipe"]
            .as_object_mut()
            .unwrap()
            .remove("objects");
        std::fs::write(&claim, v.to_string()).unwrap();
        let e = GenerateConfig::load(&claim).unwrap_err().to_string();
        assert!(e.contains("objects"), "{e}");
        let bad = GenerateConfig {
            min_overlap: 1.5,
            ..c.clone()
        };
        std::fs::write(&alone, serde_json::to_string(&bad).unwrap()).unwrap();
        let e = GenerateConfig::load(&alone).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "{}: min_overlap (--min-overlap) is 1.5; it must be in [0, 1)",
                alone.display()
            )
        );
    }

    #[test]
    fn splits_follow_the_proportions_and_configs_hash_stably() {
        let c = GenerateConfig::default();
        assert_eq!((0..90).filter(|&i| c.split_of(i) == "train").count(), 60);
        let small = GenerateConfig {
            scenes: 2,
            ..GenerateConfig::default()
        };
        assert_eq!((small.split_of(0), small.split_of(1)), ("train", "val"));
        assert_eq!(c.hash(), GenerateConfig::default().hash());
        assert_ne!(c.hash(), small.hash());
        let short = GenerateConfig {
            mode: Mode::Sequence,
            sequence: SequenceConfig {
                frames: 1,
                ..SequenceConfig::default()
            },
            ..GenerateConfig::default()
        };
        assert_eq!(
            short.validate().unwrap_err().to_string(),
            "sequence.frames (--sequence-frames) is 1; it must be at least 2"
        );
    }
}
