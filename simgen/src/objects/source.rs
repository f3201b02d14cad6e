//! Where a run's objects come from ([`ObjectSource`]), as `--objects-from` and the
//! config's `objects_from` name it: `procedural`, `procedural:chair,table,...`,
//! `shapenet:PATH[:SYNSET,...]`, `obj:PATH`, `gltf:PATH`.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::procedural::ProceduralLibrary;
use super::{FileLibrary, LoadError, ObjectLibrary, gltf_files, obj, shapenet};

/// An object source. It is written (config files, `simgen.json`) as the string it was
/// parsed from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ObjectSource {
    /// The built-in procedural library: every category, or the named ones.
    Procedural {
        /// Categories to draw from; empty means all.
        categories: Vec<String>,
    },
    /// ShapeNetCore.v2 under `root`: every synset, or the named ones.
    Shapenet {
        /// The folder holding `taxonomy.json`.
        root: PathBuf,
        /// Synset ids or names; empty means all.
        synsets: Vec<String>,
    },
    /// Every OBJ file under `root`.
    Obj {
        /// The folder searched.
        root: PathBuf,
    },
    /// Every glTF / GLB file under `root`.
    Gltf {
        /// The folder searched.
        root: PathBuf,
    },
}

/// A source that is not one of the forms [`ObjectSource`] knows.
#[derive(Debug, thiserror::Error)]
#[error(
    "objects from {0:?}: expected procedural, procedural:CATEGORY,..., shapenet:PATH[:SYNSET,...], obj:PATH or gltf:PATH"
)]
pub struct UnknownSource(pub String);

impl FromStr for ObjectSource {
    type Err = UnknownSource;

    fn from_str(spec: &str) -> Result<Self, UnknownSource> {
        let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
        let list = |s: &str| s.split(',').map(str::to_string).collect::<Vec<_>>();
        Ok(match kind {
            "procedural" if rest.is_empty() => ObjectSource::Procedural {
                categories: Vec::new(),
            },
            "procedural" => ObjectSource::Procedural {
                categories: list(rest),
            },
            "shapenet" => {
                // shapenet:PATH or shapenet:PATH:SYNSET,SYNSET (a PATH that exists wins).
                let (root, synsets) = match rest.rsplit_once(':') {
                    Some((p, s)) if !s.contains('/') && !Path::new(rest).exists() => (p, list(s)),
                    _ => (rest, Vec::new()),
                };
                ObjectSource::Shapenet {
                    root: root.into(),
                    synsets,
                }
            }
            "obj" => ObjectSource::Obj { root: rest.into() },
            "gltf" => ObjectSource::Gltf { root: rest.into() },
            _ => return Err(UnknownSource(spec.to_string())),
        })
    }
}

impl fmt::Display for ObjectSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObjectSource::Procedural { categories } if categories.is_empty() => {
                write!(f, "procedural")
            }
            ObjectSource::Procedural { categories } => {
                write!(f, "procedural:{}", categories.join(","))
            }
            ObjectSource::Shapenet { root, synsets } if synsets.is_empty() => {
                write!(f, "shapenet:{}", root.display())
            }
            ObjectSource::Shapenet { root, synsets } => {
                write!(f, "shapenet:{}:{}", root.display(), synsets.join(","))
            }
            ObjectSource::Obj { root } => write!(f, "obj:{}", root.display()),
            ObjectSource::Gltf { root } => write!(f, "gltf:{}", root.display()),
        }
    }
}

impl Serialize for ObjectSource {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ObjectSource {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let spec = String::deserialize(d)?;
        spec.parse().map_err(serde::de::Error::custom)
    }
}

impl ObjectSource {
    /// The library this source names: the procedural one, or the files found under its
    /// root (an error names the root when there are none).
    pub fn open(&self) -> Result<Box<dyn ObjectLibrary>, LoadError> {
        Ok(match self {
            ObjectSource::Procedural { categories } if categories.is_empty() => {
                Box::new(ProceduralLibrary::new())
            }
            ObjectSource::Procedural { categories } => Box::new(
                ProceduralLibrary::with_categories(categories)
                    .map_err(|m| LoadError::new(Path::new("procedural"), m.to_string()))?,
            ),
            ObjectSource::Shapenet { root, synsets } => Box::new(shapenet::library(root, synsets)?),
            ObjectSource::Obj { root } => Box::new(FileLibrary::new(
                &format!("obj {}", root.display()),
                root,
                obj::find_obj_files(root)?,
                obj::load_plain,
            )?),
            ObjectSource::Gltf { root } => Box::new(FileLibrary::new(
                &format!("gltf {}", root.display()),
                root,
                gltf_files::find_files(root)?,
                gltf_files::load,
            )?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_and_write_back_as_given() {
        for spec in [
            "procedural",
            "procedural:chair,table",
            "shapenet:/no/such/ShapeNetCore.v2",
            "shapenet:/no/such/ShapeNetCore.v2:03001627,04379243",
            "obj:/data/objects",
            "gltf:models",
        ] {
            let s: ObjectSource = spec.parse().unwrap();
            assert_eq!(s.to_string(), spec);
            let json = serde_json::to_string(&s).unwrap();
            assert_eq!(json, format!("\"{spec}\""));
            assert_eq!(serde_json::from_str::<ObjectSource>(&json).unwrap(), s);
        }
        assert_eq!(
            "shapenet:/x:03001627".parse::<ObjectSource>().unwrap(),
            ObjectSource::Shapenet {
                root: "/x".into(),
                synsets: vec!["03001627".into()]
            }
        );
        let e = "blender:scene.blend".parse::<ObjectSource>().unwrap_err();
        assert!(e.to_string().contains("\"blender:scene.blend\""), "{e}");
        assert!(serde_json::from_str::<ObjectSource>("\"teapots\"").is_err());
    }

    #[test]
    fn unknown_categories_and_empty_folders_are_errors_naming_them() {
        let bad = ObjectSource::Procedural {
            categories: vec!["teapot".into()],
        };
        let e = bad.open().err().unwrap().to_string();
        assert!(e.contains("teapot"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = ObjectSource::Obj {
            root: dir.path().into(),
        }
        .open()
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains(&dir.path().display().to_string()), "{e}");
    }
}
