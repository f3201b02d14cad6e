//! The dependency direction of ARCHITECTURE.md, read from `cargo metadata`: each crate
//! reaches only the siblings it may, libtorch (tch, torch-sys) stays out of `rgbd`,
//! `render` and `simgen`, so the main README command never needs it, and burn, the
//! framework the learning crates left for libtorch, is reached by no crate.

use std::collections::{BTreeSet, HashMap};
use std::process::Command;

/// Every package each workspace member reaches through normal and build dependencies
/// (dev-dependencies left out: they do not ship), by name.
fn closures() -> HashMap<String, BTreeSet<String>> {
    let out = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let name_of: HashMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    let mut edges: HashMap<&str, Vec<&str>> = HashMap::new();
    for node in meta["resolve"]["nodes"].as_array().unwrap() {
        let shipped = node["deps"].as_array().unwrap().iter().filter(|d| {
            d["dep_kinds"]
                .as_array()
                .unwrap()
                .iter()
                .any(|k| k["kind"].as_str() != Some("dev"))
        });
        edges.insert(
            node["id"].as_str().unwrap(),
            shipped.map(|d| d["pkg"].as_str().unwrap()).collect(),
        );
    }
    let mut result = HashMap::new();
    for member in meta["workspace_members"].as_array().unwrap() {
        let member = member.as_str().unwrap();
        let (mut seen, mut stack) = (BTreeSet::new(), vec![member]);
        while let Some(id) = stack.pop() {
            for &dep in edges.get(id).into_iter().flatten() {
                if seen.insert(name_of[dep].to_string()) {
                    stack.push(dep);
                }
            }
        }
        result.insert(name_of[member].to_string(), seen);
    }
    result
}

#[test]
fn crates_depend_one_way_and_libtorch_stays_in_the_learning_crates() {
    let closures = closures();
    let siblings = ["rgbd", "render", "simgen", "field", "registration", "bench"];
    let allowed: [(&str, &[&str]); 6] = [
        ("rgbd", &[]),
        ("render", &["rgbd"]),
        ("simgen", &["render", "rgbd"]),
        ("field", &["rgbd"]),
        ("registration", &["field", "rgbd"]),
        ("bench", &["registration", "field", "rgbd"]),
    ];
    for (krate, may) in allowed {
        let reached = &closures[krate];
        for sibling in siblings.iter().filter(|s| reached.contains(**s)) {
            assert!(may.contains(sibling), "{krate} reaches {sibling}");
        }
    }
    for krate in ["rgbd", "render", "simgen"] {
        for tensor in ["tch", "torch-sys", "burn"] {
            assert!(
                !closures[krate].contains(tensor),
                "{krate} reaches {tensor}"
            );
        }
    }
    // And the other side of the check: the learning crates do reach libtorch.
    for krate in ["field", "registration", "bench"] {
        assert!(closures[krate].contains("torch-sys"), "{krate}");
    }
    for (krate, reached) in &closures {
        let burn: Vec<&String> = reached.iter().filter(|p| p.starts_with("burn")).collect();
        assert!(burn.is_empty(), "{krate} reaches {burn:?}");
    }
}
