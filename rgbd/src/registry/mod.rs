//! The dataset registry (`datasets.toml`): every tool resolves datasets by name here.
//!
//! ```toml
//! [datasets.iclnuim_livingroom1_clean_211]
//! format = "simple"  # simple | tum | seven-scenes | threedmatch-rgbd | scannet | redwood | scannetpp-iphone
//! root = "${F2M_SHARED_DATA}/iclnuim_livingroom1_clean_211"
//! depth_scale = 1000.0         # raw units per metre (else the layout's own)
//! invalid_depth = [0]          # raw values meaning "no depth" (0 always does)
//! max_depth_m = 8.0            # optional clamp (farther = invalid)
//! intrinsics = { fx = 525.0, fy = 525.0, cx = 319.5, cy = 239.5, width = 640, height = 480 }
//! # or: intrinsics = { file = "camera-intrinsics.txt", width = 640, height = 480 }
//! # colour stored as a separate colour camera saw it (7-Scenes): reprojected onto the
//! # depth grid on load (crate::color_camera; `bench datasets calibrate-color` fits it)
//! color_camera = { fx = 528.0, fy = 528.0, cx = 318.0, cy = 240.0, color_from_depth_translation_m = [-0.015, 0.0, 0.0] }
//! auto_exposure = true         # the colour camera changed exposure while recording
//! trajectory = "original/trajectory_open3d_estimated.log"   # redwood: the pose file
//! splits = { test = ["."] }    # scene folders under root ("." = root); or { file = "test.txt" }
//! description = "..."
//! [datasets.NAME.provenance]   # generated sets
//! generator = "simgen 0.1.0"; config_hash = "..."; seed = 7
//! ```
//!
//! Roots expand `${VAR}` and `${VAR:-default}`; `F2M_SHARED_DATA` defaults to
//! `../shared/data` beside the registry's folder. Relative roots are relative to the
//! registry's folder. Unknown keys and bad values are errors naming the file, line,
//! column and key.
//!
//! The file as serde reads it is `schema`; `variables` expands roots; `errors` turns a
//! span into the file, line, column and key; this module validates and resolves.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::color_camera::ColorCamera;
use crate::error::{Error, Result, read_text};
use crate::formats::{self, ReadOptions};
use crate::image::DepthEncoding;
use crate::intrinsics::Intrinsics;
use crate::sequence::{ColorRegistration, Sequence};

/// The environment variable naming the registry file, when `--datasets` is not given.
pub const REGISTRY_VAR: &str = "F2M_DATASETS";

/// The environment variable naming the folder of the shared samples.
pub const SHARED_DATA_VAR: &str = "F2M_SHARED_DATA";

mod errors;
mod schema;
mod variables;

pub use crate::formats::Format;

use errors::{line_col, registry_error};
use schema::{RawIntrinsics, RawRegistry, RawSplit};
use variables::expand_vars;

pub use crate::provenance::Provenance;

/// Where an intrinsics entry points.
#[derive(Clone, Debug, PartialEq)]
pub enum IntrinsicsSource {
    /// Given inline.
    Values(Intrinsics),
    /// A file relative to each sequence root (the simple one-line form, or a 3x3/4x4
    /// matrix with the given size).
    File {
        /// Path relative to the sequence root.
        file: PathBuf,
        /// Image size for matrix files.
        size: Option<(u32, u32)>,
    },
}

/// A split: its scenes, relative to the dataset root.
#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    /// Scene folders relative to the root (`.` is the root itself).
    pub scenes: Vec<String>,
}

/// One validated registry entry.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetEntry {
    /// The dataset's name (its key in the registry).
    pub name: String,
    /// Its layout.
    pub format: Format,
    /// The expanded, absolute root folder.
    pub root: PathBuf,
    /// The root as written in the registry.
    pub root_spec: String,
    /// Free text.
    pub description: Option<String>,
    /// Depth decoding override (scale, invalid values, clamp), if any key set it.
    pub depth_scale: Option<f64>,
    /// Extra invalid raw depth values.
    pub invalid_depth: Option<Vec<u16>>,
    /// Depth clamp in metres.
    pub max_depth_m: Option<f64>,
    /// Intrinsics override.
    pub intrinsics: Option<IntrinsicsSource>,
    /// The colour camera, when colour is not stored registered to depth.
    pub color_camera: Option<ColorCamera>,
    /// Whether the colour camera changed its exposure during capture (a real sensor's
    /// auto-exposure): photometric methods then model a per-frame brightness. Unset
    /// means not declared (false).
    pub auto_exposure: Option<bool>,
    /// Pose file override (Redwood's trajectory).
    pub trajectory: Option<PathBuf>,
    /// Splits by name; empty means "every scene, as split `all`".
    pub splits: BTreeMap<String, Split>,
    /// Provenance of generated sets.
    pub provenance: Option<Provenance>,
    /// Registry file and line of the entry, for messages.
    pub defined_at: (PathBuf, usize),
}

/// The parsed registry.
#[derive(Clone, Debug)]
pub struct Registry {
    /// The file it was read from.
    pub path: PathBuf,
    /// Entries by name.
    pub datasets: BTreeMap<String, DatasetEntry>,
}

impl Registry {
    /// Reads and validates a registry file.
    pub fn load(path: &Path) -> Result<Registry> {
        let text = read_text(path)?;
        Registry::parse(path, &text, &|var| std::env::var(var).ok())
    }

    /// Parses registry text; `env` looks variables up (so tests need not touch the
    /// process environment).
    pub fn parse(
        path: &Path,
        text: &str,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Registry> {
        let raw: RawRegistry = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            registry_error(path, text, span, e.message())
        })?;
        let base = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let base = std::path::absolute(base).unwrap_or_else(|_| base.to_path_buf());
        let mut datasets = BTreeMap::new();
        for (name, entry) in raw.datasets {
            let span = entry.span();
            let entry = entry.into_inner();
            let defined_at = (path.to_path_buf(), line_col(text, span.start).0);
            let err = |span: Range<usize>, msg: String| registry_error(path, text, span, &msg);
            let root_spec = entry.root.get_ref().clone();
            let expanded = expand_vars(&root_spec, &base, env)
                .map_err(|m| err(entry.root.span(), m.to_string()))?;
            let root = normalize(&base.join(expanded));
            if let Some(s) = &entry.depth_scale
                && (!s.get_ref().is_finite() || *s.get_ref() <= 0.0)
            {
                return Err(err(
                    s.span(),
                    format!("must be a positive number, got {}", s.get_ref()),
                ));
            }
            if let Some(s) = &entry.max_depth_m
                && (s.get_ref().is_nan() || *s.get_ref() <= 0.0)
            {
                return Err(err(
                    s.span(),
                    format!("must be positive, got {}", s.get_ref()),
                ));
            }
            let intrinsics = match entry.intrinsics {
                None => None,
                Some(k) => {
                    let span = k.span();
                    Some(match k.into_inner() {
                        RawIntrinsics::Values(v) => {
                            v.validate().map_err(|m| err(span, m.to_string()))?;
                            IntrinsicsSource::Values(v)
                        }
                        RawIntrinsics::File(f) => IntrinsicsSource::File {
                            file: f.file.into(),
                            size: match (f.width, f.height) {
                                (Some(w), Some(h)) => Some((w, h)),
                                (None, None) => None,
                                _ => {
                                    return Err(err(
                                        span,
                                        "give both width and height, or neither".into(),
                                    ));
                                }
                            },
                        },
                    })
                }
            };
            let color_camera = match entry.color_camera {
                None => None,
                Some(c) => {
                    let span = c.span();
                    let c = c.into_inner();
                    c.validate().map_err(|m| err(span, m.to_string()))?;
                    Some(c)
                }
            };
            let mut splits = BTreeMap::new();
            for (split, s) in entry.splits.unwrap_or_default() {
                let span = s.span();
                let scenes = match s.into_inner() {
                    RawSplit::Scenes(v) => v,
                    RawSplit::File { file } => {
                        let p = base.join(&file);
                        let t = read_text(&p)?;
                        t.lines()
                            .map(str::trim)
                            .filter(|l| !l.is_empty() && !l.starts_with('#'))
                            .map(String::from)
                            .collect()
                    }
                };
                if scenes.is_empty() {
                    return Err(err(span, format!("split {split:?} lists no scenes")));
                }
                splits.insert(split, Split { scenes });
            }
            datasets.insert(
                name.clone(),
                DatasetEntry {
                    name,
                    format: entry.format,
                    root,
                    root_spec,
                    description: entry.description,
                    depth_scale: entry.depth_scale.map(|s| s.into_inner()),
                    invalid_depth: entry.invalid_depth,
                    max_depth_m: entry.max_depth_m.map(|s| s.into_inner()),
                    intrinsics,
                    color_camera,
                    auto_exposure: entry.auto_exposure,
                    trajectory: entry.trajectory.map(PathBuf::from),
                    splits,
                    provenance: entry.provenance,
                    defined_at,
                },
            );
        }
        Ok(Registry {
            path: path.to_path_buf(),
            datasets,
        })
    }

    /// Finds the registry every tool uses: `explicit` (a `--datasets FILE`), else
    /// `$F2M_DATASETS`, else the first `datasets.toml` in the current folder or above
    /// it, else the toolkit checkout's own `datasets.toml`.
    pub fn locate(explicit: Option<&Path>) -> Result<PathBuf> {
        if let Some(p) = explicit {
            return Ok(p.to_path_buf());
        }
        if let Some(p) = std::env::var_os(REGISTRY_VAR).filter(|p| !p.is_empty()) {
            return Ok(PathBuf::from(p));
        }
        if let Ok(cwd) = std::env::current_dir() {
            for dir in cwd.ancestors() {
                let candidate = dir.join("datasets.toml");
                if candidate.is_file() {
                    return Ok(candidate);
                }
            }
        }
        let checkout = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets.toml");
        if checkout.is_file() {
            return Ok(checkout);
        }
        Err(Error::Lookup(format!(
            "no dataset registry: pass --datasets FILE, set {REGISTRY_VAR}, or run inside the toolkit checkout"
        )))
    }

    /// [`Registry::locate`] then [`Registry::load`].
    pub fn open(explicit: Option<&Path>) -> Result<Registry> {
        Registry::load(&Registry::locate(explicit)?)
    }

    /// The entry called `name`, or an error listing the known names.
    pub fn get(&self, name: &str) -> Result<&DatasetEntry> {
        self.datasets.get(name).ok_or_else(|| {
            Error::Lookup(format!(
                "{}: no dataset named {name:?} (known: {})",
                self.path.display(),
                self.datasets.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

impl DatasetEntry {
    /// The split names; `["all"]` when the entry defines none.
    pub fn split_names(&self) -> Vec<String> {
        if self.splits.is_empty() {
            vec!["all".into()]
        } else {
            self.splits.keys().cloned().collect()
        }
    }

    /// Scene folders of `split` (every split when `None`), relative to the root.
    pub fn scenes(&self, split: Option<&str>) -> Result<Vec<String>> {
        if self.splits.is_empty() {
            return match split {
                None | Some("all") => Ok(vec![".".into()]),
                Some(s) => Err(Error::Lookup(format!(
                    "dataset {}: no split {s:?} (it defines none; use \"all\")",
                    self.name
                ))),
            };
        }
        match split {
            None => Ok(self
                .splits
                .values()
                .flat_map(|s| s.scenes.iter().cloned())
                .collect()),
            Some(name) => self
                .splits
                .get(name)
                .map(|s| s.scenes.clone())
                .ok_or_else(|| {
                    Error::Lookup(format!(
                        "dataset {}: no split {name:?} (splits: {})",
                        self.name,
                        self.split_names().join(", ")
                    ))
                }),
        }
    }

    /// Opens every sequence of `split` (every split when `None`), in order. A
    /// 7-Scenes / 3DMatch scene expands to its `seq-XX` sequences.
    pub fn sequences(&self, split: Option<&str>) -> Result<Vec<Sequence>> {
        self.open_sequences(split, false)
    }

    /// [`DatasetEntry::sequences`] as training without poses must see them: every frame
    /// with colour and depth, whatever its pose (`ReadOptions::keep_unposed`), and every
    /// pose dropped. Which frames a sequence has never depends on its ground truth.
    pub fn unposed_sequences(&self, split: Option<&str>) -> Result<Vec<Sequence>> {
        let mut sequences = self.open_sequences(split, true)?;
        for seq in &mut sequences {
            for record in &mut seq.records {
                record.world_from_camera = None;
            }
        }
        Ok(sequences)
    }

    fn open_sequences(&self, split: Option<&str>, unposed: bool) -> Result<Vec<Sequence>> {
        let mut out = Vec::new();
        for scene in self.scenes(split)? {
            let scene_root = normalize(&self.root.join(&scene));
            if !scene_root.is_dir() {
                return Err(Error::invalid(
                    &scene_root,
                    format!(
                        "dataset {} (defined at {}:{}): folder not found",
                        self.name,
                        self.defined_at.0.display(),
                        self.defined_at.1
                    ),
                ));
            }
            let base_name = if scene == "." {
                self.name.clone()
            } else {
                scene.clone()
            };
            if self.format.has_subsequences() && !is_seq_folder(&scene_root) {
                let seqs = formats::seven_scenes::sequence_names(&scene_root)?;
                if seqs.is_empty() {
                    return Err(Error::invalid(&scene_root, "no seq-XX folders"));
                }
                for seq in seqs {
                    let name = format!("{base_name}/{seq}");
                    out.push(self.open_one(&name, &scene_root.join(&seq), unposed)?);
                }
            } else {
                out.push(self.open_one(&base_name, &scene_root, unposed)?);
            }
        }
        Ok(out)
    }

    fn open_one(&self, name: &str, root: &Path, unposed: bool) -> Result<Sequence> {
        let options = ReadOptions {
            keep_unposed: unposed,
            ..self.read_options(root)?
        };
        let mut sequence = self.format.open(name, root, &options)?;
        if let Some(camera) = self.color_camera {
            sequence.color_registration = ColorRegistration::Reproject(camera);
        }
        Ok(sequence)
    }

    fn read_options(&self, root: &Path) -> Result<ReadOptions> {
        let intrinsics = match &self.intrinsics {
            None => None,
            Some(IntrinsicsSource::Values(k)) => Some(*k),
            Some(IntrinsicsSource::File { file, size }) => {
                let p = root.join(file);
                Some(match size {
                    Some((w, h)) => Intrinsics::read_matrix(&p, *w, *h)?,
                    None => Intrinsics::read_simple(&p)?.0,
                })
            }
        };
        let depth = if self.depth_scale.is_some()
            || self.invalid_depth.is_some()
            || self.max_depth_m.is_some()
        {
            let default = self.format.default_depth(root)?;
            Some(DepthEncoding {
                scale: self.depth_scale.unwrap_or(default.scale),
                invalid: self.invalid_depth.clone().unwrap_or(default.invalid),
                max_depth_m: self.max_depth_m.or(default.max_depth_m),
            })
        } else {
            None
        };
        Ok(ReadOptions {
            intrinsics,
            depth,
            pose_file: self.trajectory.clone(),
            keep_unposed: false,
        })
    }
}

/// Removes `.` and resolves `..` lexically (no file-system access), so messages show
/// clean paths.
fn normalize(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other),
        }
    }
    out
}

fn is_seq_folder(p: &Path) -> bool {
    p.file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with("seq-"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Registry> {
        Registry::parse(Path::new("/reg/datasets.toml"), text, &|v| {
            (v == "DATA").then(|| "/data".to_string())
        })
    }

    #[test]
    fn valid_entry_expands_variables_and_defaults() {
        let r = parse(
            r#"
[datasets.a]
format = "simple"
root = "${F2M_SHARED_DATA}/a"

[datasets.b]
format = "tum"
root = "${DATA}/b"
depth_scale = 5000.0
intrinsics = { fx = 1.0, fy = 1.0, cx = 0.5, cy = 0.5, width = 2, height = 2 }
splits = { test = ["s1", "s2"] }

[datasets.c]
format = "redwood"
root = "${NOPE:-rel}/c"
"#,
        )
        .unwrap();
        assert_eq!(r.datasets["a"].root, Path::new("/shared/data/a"));
        assert_eq!(r.datasets["b"].root, Path::new("/data/b"));
        assert_eq!(r.datasets["c"].root, Path::new("/reg/rel/c"));
        assert_eq!(
            r.datasets["b"].scenes(Some("test")).unwrap(),
            vec!["s1", "s2"]
        );
        assert!(r.datasets["b"].scenes(Some("train")).is_err());
        assert_eq!(r.datasets["a"].scenes(None).unwrap(), vec!["."]);
    }

    fn error_of(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let msg =
            error_of("[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ndepht_scale = 1000.0\n");
        assert!(msg.starts_with("/reg/datasets.toml:4:"), "{msg}");
        assert!(msg.contains("datasets.a.depht_scale"), "{msg}");
        assert!(msg.contains("unknown field"), "{msg}");
    }

    #[test]
    fn mistyped_values_name_their_line() {
        let msg =
            error_of("[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ndepth_scale = \"mm\"\n");
        assert!(
            msg.contains(":4:") && msg.contains("datasets.a.depth_scale"),
            "{msg}"
        );
        let msg = error_of("[datasets.a]\nformat = \"png\"\nroot = \"x\"\n");
        assert!(
            msg.contains(":2:") && msg.contains("datasets.a.format"),
            "{msg}"
        );
        let msg = error_of("[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ndepth_scale = -3.0\n");
        assert!(msg.contains(":4:") && msg.contains("positive"), "{msg}");
        let msg = error_of("[datasets.a]\nformat = \"simple\"\nroot = \"${UNSET_VAR}/x\"\n");
        assert!(msg.contains(":3:") && msg.contains("UNSET_VAR"), "{msg}");
        let msg = error_of("[datasets.a]\nformat = \"simple\"\n");
        assert!(msg.contains("root"), "{msg}");
        let msg = error_of(
            "[datasets.a]\nformat = \"simple\"\nroot = \"x\"\nintrinsics = { fx = -1.0, fy = 1.0, cx = 0.0, cy = 0.0, width = 2, height = 2 }\n",
        );
        assert!(msg.contains(":4:") && msg.contains("positive"), "{msg}");
        let msg = error_of("[dataset.a]\nformat = \"simple\"\n");
        assert!(
            msg.contains(":1:") && msg.contains("unknown field"),
            "{msg}"
        );
    }

    #[test]
    fn a_colour_camera_is_parsed_validated_and_named_in_errors() {
        let r = parse(
            "[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ncolor_camera = { fx = 528.0, fy = 527.0, cx = 318.0, cy = 240.0, color_from_depth_translation_m = [-0.015, 0.0, 0.0] }\n",
        )
        .unwrap();
        let c = r.datasets["a"].color_camera.unwrap();
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (528.0, 527.0, 318.0, 240.0));
        assert_eq!(c.color_from_depth_translation_m, [-0.015, 0.0, 0.0]);
        let msg = error_of(
            "[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ncolor_camera = { fx = 0.0, fy = 527.0, cx = 318.0, cy = 240.0 }\n",
        );
        assert!(msg.contains(":4:") && msg.contains("positive"), "{msg}");
        let msg = error_of(
            "[datasets.a]\nformat = \"simple\"\nroot = \"x\"\ncolor_camera = { fx = 1.0, fy = 1.0, cx = 0.0, cy = 0.0, baseline = 2.0 }\n",
        );
        assert!(
            msg.contains(":4:") && msg.contains("unknown field") && msg.contains("baseline"),
            "{msg}"
        );
    }

    #[test]
    fn auto_exposure_is_declared_per_dataset_and_typed() {
        let r = parse(
            "[datasets.a]\nformat = \"simple\"\nroot = \"x\"\nauto_exposure = true\n[datasets.b]\nformat = \"simple\"\nroot = \"y\"\n",
        )
        .unwrap();
        assert_eq!(r.datasets["a"].auto_exposure, Some(true));
        assert_eq!(r.datasets["b"].auto_exposure, None);
        let msg = error_of("[datasets.a]\nformat = \"simple\"\nroot = \"x\"\nauto_exposure = 1\n");
        assert!(msg.contains(":4:") && msg.contains("bool"), "{msg}");
    }
}
