//! Objects for Sim-RGBD scenes and where they come from: the built-in procedural
//! library of ShapeNet-style objects ([`procedural`]), ShapeNetCore.v2 ([`shapenet`]),
//! any folder of OBJ+MTL ([`obj`]) and glTF/GLB files ([`gltf_files`]), chosen by an
//! [`source::ObjectSource`].
//!
//! An [`Object`] is in object space with z up, metres, its bounding box centred on the
//! origin; the scene recipe scales it to a sampled size and places it. Loaders turn
//! other conventions into this one (ShapeNet and OBJ are y-up, glTF is y-up).

pub mod gltf_files;
pub mod materials;
pub mod obj;
pub mod procedural;
pub mod shapenet;
pub mod shapes;
pub mod source;

use std::path::{Path, PathBuf};

use render::scene::{Material, ShadedMesh};
use render::texture::Texture;

/// One mesh of an object with its material.
#[derive(Clone, Debug)]
pub struct Part {
    /// Geometry in object space.
    pub mesh: ShadedMesh,
    /// Material; texture indices refer to [`Object::textures`].
    pub material: Material,
}

/// A renderable object.
#[derive(Clone, Debug)]
pub struct Object {
    /// Category (ShapeNet synset name, or the procedural category).
    pub category: String,
    /// Where it came from: a file path or `procedural:<category>#<seed>`.
    pub source: String,
    /// Its parts.
    pub parts: Vec<Part>,
    /// Textures its materials refer to.
    pub textures: Vec<Texture>,
}

impl Object {
    /// Triangle count.
    pub fn triangles(&self) -> usize {
        self.parts.iter().map(|p| p.mesh.mesh.triangles.len()).sum()
    }

    /// The bounds over all parts.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let mut out: Option<([f64; 3], [f64; 3])> = None;
        for p in &self.parts {
            if let Some((lo, hi)) = shapes::bounds(&p.mesh.mesh) {
                out = Some(match out {
                    None => (lo, hi),
                    Some((a, b)) => (
                        std::array::from_fn(|k| a[k].min(lo[k])),
                        std::array::from_fn(|k| b[k].max(hi[k])),
                    ),
                });
            }
        }
        out
    }

    /// Re-centres the bounding box on the origin and scales the longest side to 1;
    /// errors when the object is empty, not finite, or absurdly sized (longest side
    /// outside [1e-4, 1e4] in its file's units).
    pub fn normalize(&mut self) -> Result<(), ShapeError> {
        let (lo, hi) = self.bounds().ok_or_else(|| ShapeError::Empty {
            object: self.source.clone(),
        })?;
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f64, f64::max);
        if !extent.is_finite() || !(1e-4..=1e4).contains(&extent) {
            return Err(ShapeError::AbsurdSize {
                object: self.source.clone(),
                extent,
            });
        }
        let c: [f64; 3] = std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0);
        let m = shapes::place([0.0; 3], [1.0 / extent; 3])
            * nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(-c[0], -c[1], -c[2]));
        for p in &mut self.parts {
            let mut out = ShadedMesh::default();
            shapes::append(&mut out, &p.mesh, &m);
            p.mesh = out;
        }
        Ok(())
    }
}

/// Why an object cannot be normalised ([`Object::normalize`]); `object` is its
/// [`Object::source`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// No triangles.
    #[error("{object}: no geometry")]
    Empty {
        /// The object.
        object: String,
    },
    /// A longest side outside [1e-4, 1e4] units, or not finite.
    #[error("{object}: absurd size (longest side {extent} units)")]
    AbsurdSize {
        /// The object.
        object: String,
        /// Its longest side, in its file's units.
        extent: f64,
    },
}

/// Why an object could not be loaded.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct LoadError {
    /// The offending file.
    pub path: PathBuf,
    /// What went wrong.
    pub message: String,
}

impl LoadError {
    /// An error about `path`.
    pub fn new(path: &Path, message: impl Into<String>) -> Self {
        LoadError {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// Runs a reader of outside files, turning a panic inside it (in a third-party parser)
/// into an error naming the file. tests/fuzz/ found two: tobj 4.0.5 panics on an
/// MTL colour with fewer than three numbers (`Kd 0.1 0.1`), and gltf-json 1.4.1 on a
/// POSITION attribute whose accessor index is past the accessors.
pub(crate) fn without_panics<T>(
    path: &Path,
    reader: &str,
    read: impl FnOnce() -> Result<T, LoadError>,
) -> Result<T, LoadError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).unwrap_or_else(|payload| {
        let why = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(LoadError::new(
            path,
            format!("{reader} failed on this file (it panicked: {why})"),
        ))
    })
}

/// Every file under `root` (recursively, sorted by path) whose extension is one of
/// `extensions` (case-insensitive), with its parent folder's name as the category. An
/// entry that a symlink takes out of `root` is an error naming it and the root; a
/// folder reached twice (a symlink loop) is walked once.
pub fn find_files(root: &Path, extensions: &[&str]) -> Result<Vec<(String, PathBuf)>, LoadError> {
    let allowed = rgbd::containment::AllowedRoot::new(root);
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        if let Ok(real) = std::fs::canonicalize(&dir)
            && !seen.insert(real)
        {
            continue;
        }
        let entries = std::fs::read_dir(&dir).map_err(|e| LoadError::new(&dir, e.to_string()))?;
        for e in entries {
            let p = e.map_err(|e| LoadError::new(&dir, e.to_string()))?.path();
            allowed
                .check(&p)
                .map_err(|e| LoadError::new(&p, e.reason()))?;
            if p.is_dir() {
                stack.push(p);
            } else if p
                .extension()
                .is_some_and(|x| extensions.iter().any(|want| x.eq_ignore_ascii_case(want)))
            {
                let category = p
                    .parent()
                    .and_then(|d| d.file_name())
                    .map_or("object".into(), |n| n.to_string_lossy().into_owned());
                out.push((category, p));
            }
        }
    }
    out.sort_by(|a, b| a.1.cmp(&b.1));
    Ok(out)
}

/// Where a scene's objects come from.
pub trait ObjectLibrary: Send + Sync {
    /// A short description (`procedural (12 categories)`, `shapenet: 3 synsets, 120 models`).
    fn describe(&self) -> String;
    /// The object for draw `index` of scene `scene` (deterministic: the same arguments
    /// give the same object); `seed` is the dataset seed.
    fn object(&self, seed: u64, scene: u32, index: u32) -> Result<Object, LoadError>;
}

/// Loads one object file; every file it names must lie inside the library's root.
pub type LoadFn = fn(path: &Path, category: &str, root: &Path) -> Result<Object, LoadError>;

/// A library of files chosen from uniformly (OBJ, glTF, ShapeNet models).
pub struct FileLibrary {
    name: String,
    root: PathBuf,
    files: Vec<(String, PathBuf)>,
    load: LoadFn,
}

impl FileLibrary {
    /// A library over `(category, file)` entries under `root`, each loaded by `load`.
    pub fn new(
        name: &str,
        root: &Path,
        files: Vec<(String, PathBuf)>,
        load: LoadFn,
    ) -> Result<Self, LoadError> {
        if files.is_empty() {
            return Err(LoadError::new(
                root,
                format!("{name}: no object files found"),
            ));
        }
        Ok(FileLibrary {
            name: name.into(),
            root: root.to_path_buf(),
            files,
            load,
        })
    }

    /// The files.
    pub fn files(&self) -> &[(String, PathBuf)] {
        &self.files
    }
}

impl ObjectLibrary for FileLibrary {
    fn describe(&self) -> String {
        format!("{} ({} files)", self.name, self.files.len())
    }

    fn object(&self, seed: u64, scene: u32, index: u32) -> Result<Object, LoadError> {
        let k = (render::sampler::hash64(&[seed, 0x6f626a, u64::from(scene), u64::from(index)])
            % self.files.len() as u64) as usize;
        let (category, path) = &self.files[k];
        let mut o = (self.load)(path, category, &self.root)?;
        o.normalize()
            .map_err(|m| LoadError::new(path, m.to_string()))?;
        Ok(o)
    }
}
