//! Path containment: a file that a dataset or a model *names* (a TUM `rgb.txt` line, an
//! MTL `map_Kd`, a glTF `uri`) must resolve inside the folder it belongs to. Files from
//! other people are read unattended, and a name such as `../../home/x/.ssh/id_rsa`, an
//! absolute path or a symlink that points out of the folder is refused, naming the file
//! and the root.
//!
//! The check is twofold: the name is resolved lexically (`.` and `..` folded, against
//! the current directory when relative), which catches names that leave the root
//! whether or not the target exists; and when the target exists its canonical path
//! (every symlink followed) must lie inside the root's canonical path.

use std::path::{Component, Path, PathBuf};

/// A file outside its allowed root.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {}", path.display(), self.reason())]
pub struct Escape {
    /// The path as named (joined to its base).
    pub path: PathBuf,
    /// The root it had to stay in.
    pub root: PathBuf,
    /// Where a symlink took it, when the name itself stays inside.
    pub target: Option<PathBuf>,
}

impl Escape {
    /// What is wrong, without the path: the root, and the symlink's target if any.
    pub fn reason(&self) -> String {
        let via = self
            .target
            .as_ref()
            .map(|t| format!(" (it resolves to {})", t.display()))
            .unwrap_or_default();
        format!("outside its allowed root {}{via}", self.root.display())
    }
}

impl From<Escape> for crate::Error {
    fn from(e: Escape) -> Self {
        crate::Error::Invalid {
            message: e.reason(),
            path: e.path,
        }
    }
}

/// The folder that named files must stay inside.
#[derive(Debug, Clone)]
pub struct AllowedRoot {
    /// The root as given, made absolute and lexically normalised.
    lexical: PathBuf,
    /// The root with every symlink followed (`None` when it does not exist).
    canonical: Option<PathBuf>,
}

/// `path` made absolute against the current directory, with `.` and `..` folded
/// without touching the file system (`..` at the file-system root stays there).
pub fn lexically_normalized(path: &Path) -> PathBuf {
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut out = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

impl AllowedRoot {
    /// The root at `root` (which need not exist yet).
    pub fn new(root: &Path) -> Self {
        AllowedRoot {
            lexical: lexically_normalized(root),
            canonical: std::fs::canonicalize(root).ok(),
        }
    }

    /// The root, absolute and normalised.
    pub fn path(&self) -> &Path {
        &self.lexical
    }

    /// Ok when `path` lies inside the root, by name and, when it exists, after every
    /// symlink is followed.
    pub fn check(&self, path: &Path) -> Result<(), Escape> {
        let escape = |target: Option<PathBuf>| Escape {
            path: path.to_path_buf(),
            root: self.lexical.clone(),
            target,
        };
        if !lexically_normalized(path).starts_with(&self.lexical) {
            return Err(escape(None));
        }
        if let (Some(root), Ok(real)) = (&self.canonical, std::fs::canonicalize(path))
            && !real.starts_with(root)
        {
            return Err(escape(Some(real)));
        }
        Ok(())
    }

    /// `base.join(name)`, checked. Backslashes in `name` are read as separators
    /// (files written by Windows tools).
    pub fn join(&self, base: &Path, name: &str) -> Result<PathBuf, Escape> {
        let p = base.join(name.trim().replace('\\', "/"));
        self.check(&p)?;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_leave_the_root_are_refused_and_names_inside_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("model");
        std::fs::create_dir_all(root.join("models")).unwrap();
        std::fs::create_dir_all(root.join("images")).unwrap();
        std::fs::write(root.join("images/t.png"), b"x").unwrap();
        std::fs::write(dir.path().join("secret"), b"x").unwrap();
        let allowed = AllowedRoot::new(&root);
        let models = root.join("models");
        // ShapeNet's own `../images/` stays inside the model root.
        assert_eq!(
            allowed.join(&models, "../images/t.png").unwrap(),
            models.join("../images/t.png")
        );
        assert!(allowed.join(&models, "..\\images\\t.png").is_ok());
        // Missing files inside are fine (the caller decides); outside they are not.
        assert!(allowed.join(&models, "gone.png").is_ok());
        for name in [
            "../../secret",
            "../../gone",
            "/etc/passwd",
            "../images/../../x",
        ] {
            let e = allowed.join(&models, name).unwrap_err();
            assert!(e.target.is_none(), "{name}");
            let text = e.to_string();
            assert!(
                text.contains("outside its allowed root") && text.contains("model"),
                "{text}"
            );
        }
    }

    #[test]
    fn a_symlink_out_of_the_root_is_refused_naming_its_target() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("data");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(dir.path().join("outside.png"), b"x").unwrap();
        std::os::unix::fs::symlink(dir.path().join("outside.png"), root.join("link.png")).unwrap();
        std::fs::write(root.join("inside.png"), b"x").unwrap();
        std::os::unix::fs::symlink(root.join("inside.png"), root.join("ok.png")).unwrap();
        let allowed = AllowedRoot::new(&root);
        let e = allowed.check(&root.join("link.png")).unwrap_err();
        assert!(e.target.as_ref().unwrap().ends_with("outside.png"), "{e}");
        assert!(e.to_string().contains("resolves to"), "{e}");
        assert!(allowed.check(&root.join("ok.png")).is_ok());
        // A root reached through a symlink is its own root: files under it are inside.
        let alias = dir.path().join("alias");
        std::os::unix::fs::symlink(&root, &alias).unwrap();
        assert!(
            AllowedRoot::new(&alias)
                .check(&alias.join("inside.png"))
                .is_ok()
        );
        // The rgbd error names the file.
        let err: crate::Error = e.into();
        assert!(
            err.to_string()
                .starts_with(&root.join("link.png").display().to_string())
        );
    }
}
