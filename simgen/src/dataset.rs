//! The dataset folder every shard of a run writes into: its claim (`simgen.json`: one
//! configuration per folder), the locks that serialise writers, the temporary files
//! killed writers leave, the manifest and split files rebuilt from the finished
//! scenes, and the dataset's registry entry.

use std::path::Path;

use crate::config::{GenerateConfig, GenerateError, Mode, provenance_of};
use crate::manifest::{Manifest, SceneRecord, scene_name};

/// The lock file of a scene being written (`scenes/<name>/.simgen.lock`, removed when
/// the scene is complete).
pub const SCENE_LOCK: &str = ".simgen.lock";

/// The lock file that serialises the dataset's shared files (`simgen.json`,
/// `manifest.json`, `splits/`) between shards; empty, and removed once the dataset is
/// complete.
pub const DATASET_LOCK: &str = ".simgen-dataset.lock";

/// Whether a temporary file of `rgbd::io::atomic_write` (`NAME.<pid>.tmp`) is another
/// process's: any other process's when `others_are_dead` (the caller holds the lock of
/// everything written there), else one that is gone from this machine's `/proc`
/// (unknown when `/proc` is not there: then it is kept).
fn is_stale_temporary(path: &Path, others_are_dead: bool) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let Some(stem) = name.strip_suffix(".tmp") else {
        return false;
    };
    let Some(pid) = stem.rsplit('.').next().and_then(|p| p.parse::<u32>().ok()) else {
        return false;
    };
    pid != std::process::id()
        && (others_are_dead
            || (Path::new("/proc").is_dir() && !Path::new(&format!("/proc/{pid}")).exists()))
}

/// Removes the temporary files killed runs left under `dir` (recursively when `deep`;
/// `others_are_dead` as for [`is_stale_temporary`]).
pub(crate) fn remove_stale_temporaries(dir: &Path, deep: bool, others_are_dead: bool) {
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                if deep {
                    stack.push(p);
                }
            } else if is_stale_temporary(&p, others_are_dead) {
                let _ = std::fs::remove_file(&p);
            }
        }
    }
}

/// The top-level `simgen.json`: refuses to mix configs in one folder.
pub fn claim_output(out: &Path, config: &GenerateConfig) -> Result<(), GenerateError> {
    // Shards claim the folder and write its manifest one at a time; under that lock,
    // the temporaries of the shared files are killed writers'.
    let _lock = rgbd::io::FileLock::acquire(&out.join(DATASET_LOCK))?;
    remove_stale_temporaries(out, false, true);
    remove_stale_temporaries(&out.join("splits"), false, true);
    let path = out.join("simgen.json");
    let json = serde_json::json!({
        "config_hash": config.hash(),
        "config": config,
    });
    let text = serde_json::to_string_pretty(&json).expect("serialisable") + "\n";
    if path.exists() {
        let existing = std::fs::read_to_string(&path).map_err(|e| rgbd::Error::io(&path, e))?;
        if existing != text {
            let old: serde_json::Value = serde_json::from_str(&existing).unwrap_or_default();
            return Err(GenerateError::OtherConfiguration {
                out: out.to_path_buf(),
                existing: old["config_hash"].as_str().unwrap_or("?").to_string(),
                this: config.hash(),
            });
        }
        return Ok(());
    }
    rgbd::io::atomic_write_bytes(&path, text.as_bytes())?;
    Ok(())
}

/// Rebuilds `manifest.json` and the split files from the finished scenes found in
/// `out`; returns whether every scene is there.
pub fn write_manifest(out: &Path, config: &GenerateConfig) -> Result<bool, GenerateError> {
    // The last shard to write reads every other shard's finished scenes.
    let lock = rgbd::io::FileLock::acquire(&out.join(DATASET_LOCK))?;
    let mut scenes = Vec::new();
    let mut missing = Vec::new();
    for i in 0..config.scenes {
        let path = out.join("scenes").join(scene_name(i)).join("scene.json");
        if path.exists() {
            scenes.push(SceneRecord::read(&path)?);
        } else {
            missing.push(scene_name(i));
        }
    }
    let manifest = Manifest::new(config, &scenes, missing);
    for split in ["train", "val"] {
        let names: String = scenes
            .iter()
            .filter(|s| s.split == split)
            .map(|s| format!("scenes/{}\n", s.name))
            .collect();
        rgbd::io::atomic_write_bytes(&out.join(format!("splits/{split}.txt")), names.as_bytes())?;
    }
    rgbd::io::atomic_write_bytes(&out.join("manifest.json"), manifest.to_json().as_bytes())?;
    if manifest.complete {
        // A complete dataset is never written again (every later run, and a writer that
        // waited on this lock, finds the same scenes): it holds no lock file, as a run
        // on one machine never did.
        lock.remove()?;
    }
    Ok(manifest.complete)
}

/// `s` as a TOML string (quoted and escaped as TOML needs it).
fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// `name` as a TOML key: bare when TOML allows it, else quoted.
fn toml_key(name: &str) -> String {
    let bare = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        name.to_string()
    } else {
        toml_string(name)
    }
}

/// The `datasets.toml` entry of a finished dataset.
pub fn registry_entry(name: &str, out: &Path, config: &GenerateConfig) -> String {
    let p = provenance_of(config);
    let text = |v: Option<String>| toml_string(&v.unwrap_or_default());
    let list = |split: &str| {
        (0..config.scenes)
            .filter(|&i| config.split_of(i) == split)
            .map(|i| format!("\"scenes/{}\"", scene_name(i)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    // The registry rejects a split without scenes (`--split 100,0` has no val scenes).
    let splits = ["train", "val"]
        .iter()
        .map(|s| (s, list(s)))
        .filter(|(_, l)| !l.is_empty())
        .map(|(s, l)| format!("{s} = [{l}]"))
        .collect::<Vec<_>>()
        .join(", ");
    let root = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let name = toml_key(name);
    format!(
        "[datasets.{name}]\nformat = \"simple\"\nroot = {}\ndescription = \"Sim-RGBD by simgen: {} scenes, {} {} per scene, {}x{} at {} spp\"\nsplits = {{ {splits} }}\n\n[datasets.{name}.provenance]\ngenerator = {}\nconfig_hash = {}\nseed = {}\ngit_revision = {}\n",
        toml_string(&root.to_string_lossy()),
        config.scenes,
        match config.mode {
            Mode::Pairs => config.pairs_per_scene,
            Mode::Sequence => config.sequence.frames,
        },
        match config.mode {
            Mode::Pairs => "pairs",
            Mode::Sequence => "frames",
        },
        config.width,
        config.height,
        config.spp,
        text(p.generator),
        text(p.config_hash),
        p.seed.unwrap_or(config.seed),
        text(p.git_revision)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_temporaries_of_dead_processes_are_stale() {
        let dir = tempfile::tempdir().unwrap();
        let dead = dir.path().join("a.png.4000000000.tmp");
        let mine = dir.path().join(format!("b.png.{}.tmp", std::process::id()));
        let plain = dir.path().join("c.png");
        // Process 1 is alive: its file is stale only to a holder of the folder's lock.
        let alive = dir.path().join("d.png.1.tmp");
        for p in [&dead, &mine, &plain, &alive] {
            std::fs::write(p, b"x").unwrap();
        }
        if Path::new("/proc").is_dir() {
            assert!(is_stale_temporary(&dead, false));
            assert!(!is_stale_temporary(&alive, false));
        }
        assert!(is_stale_temporary(&alive, true));
        for others_are_dead in [false, true] {
            assert!(!is_stale_temporary(&mine, others_are_dead));
            assert!(!is_stale_temporary(&plain, others_are_dead));
        }
        remove_stale_temporaries(dir.path(), false, false);
        assert!(mine.exists() && plain.exists() && alive.exists());
        remove_stale_temporaries(dir.path(), false, true);
        assert!(mine.exists() && plain.exists() && !alive.exists());
    }

    #[test]
    fn registry_entries_quote_roots_and_names_that_toml_would_misread() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a \"quoted\" \\ folder");
        let c = GenerateConfig {
            scenes: 2,
            ..GenerateConfig::default()
        };
        let text = registry_entry("sim rgbd", &out, &c);
        let registry = rgbd::Registry::parse(&dir.path().join("datasets.toml"), &text, &|_| None)
            .unwrap_or_else(|e| panic!("{e}\n{text}"));
        let entry = registry.get("sim rgbd").unwrap();
        assert_eq!(entry.root, out, "{text}");
        // A plain root and name are written as before: bare key, basic string.
        let plain = registry_entry("sim", Path::new("/data/sim"), &c);
        assert!(
            plain.starts_with("[datasets.sim]\nformat = \"simple\"\nroot = \"/data/sim\"\n"),
            "{plain}"
        );
    }

    #[test]
    fn registry_entries_parse_even_with_an_empty_split() {
        let dir = tempfile::tempdir().unwrap();
        for split in [[60, 30], [1, 0]] {
            let c = GenerateConfig {
                scenes: 2,
                split,
                ..GenerateConfig::default()
            };
            let text = registry_entry("sim", dir.path(), &c);
            let registry =
                rgbd::Registry::parse(&dir.path().join("datasets.toml"), &text, &|_| None)
                    .unwrap_or_else(|e| panic!("{split:?}: {e}\n{text}"));
            let entry = registry.get("sim").unwrap();
            assert_eq!(
                entry.scenes(Some("train")).unwrap().len(),
                2 * split[0] as usize / (split[0] + split[1]) as usize
            );
        }
    }
}
