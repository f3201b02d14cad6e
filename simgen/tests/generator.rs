//! The generator's reliability promises, each checked on tiny datasets through the
//! `simgen` binary: byte-identical reruns, SIGKILL-and-resume, shards, broken objects,
//! and scenes where no pair can reach the overlap threshold.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn simgen() -> Command {
    Command::new(env!("CARGO_BIN_EXE_simgen"))
}

/// A small dataset: 2 scenes x 2 pairs at 64x48, 4 spp, 30 objects, on obvhs (so the
/// test needs no Embree).
fn tiny(out: &Path) -> Command {
    let mut c = simgen();
    c.args([
        "--scenes",
        "2",
        "--pairs-per-scene",
        "2",
        "--objects",
        "30",
        "--width",
        "64",
        "--height",
        "48",
    ])
    .args(["--spp", "4", "--seed", "5", "--backend", "obvhs", "--out"])
    .arg(out);
    c
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

fn assert_same(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    let names_a: Vec<_> = fa.keys().collect();
    let names_b: Vec<_> = fb.keys().collect();
    assert_eq!(names_a, names_b, "the two datasets hold different files");
    for (k, v) in &fa {
        assert!(v == &fb[k], "{} differs", k.display());
    }
}

fn run_ok(mut c: Command) -> String {
    let o = c.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "simgen failed:\n{text}");
    text
}

#[test]
fn same_seed_same_bytes_and_shards_merge_into_the_same_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, s) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("s"),
    );
    let text = run_ok(tiny(&a));
    assert!(text.contains("registry entry"), "{text}");
    run_ok(tiny(&b));
    assert_same(&a, &b);
    // The dataset's own simgen.json makes it again, and refuses a flag beside it.
    let c = dir.path().join("c");
    let mut again = simgen();
    again
        .arg("--config")
        .arg(a.join("simgen.json"))
        .arg("--out")
        .arg(&c);
    run_ok(again);
    assert_same(&a, &c);
    let o = simgen()
        .arg("--config")
        .arg(a.join("simgen.json"))
        .args(["--spp", "8", "--out"])
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--spp"), "{err}");
    assert!(!dir.path().join("d").exists());
    let mut s2 = tiny(&s);
    s2.args(["--shard", "2/2"]);
    let t = run_ok(s2);
    assert!(t.contains("not complete"), "{t}");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(s.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["complete"], false);
    assert_eq!(m["missing_scenes"][0], "scene_0000");
    let mut s1 = tiny(&s);
    s1.args(["--shard", "1/2"]);
    run_ok(s1);
    assert_same(&a, &s);
    // A complete dataset holds no lock file: the shards' locks are gone, as a single
    // run's (so the cluster path adds nothing to the bytes of a single machine's).
    let locks: Vec<_> = files(&s)
        .into_keys()
        .filter(|p| p.to_string_lossy().contains(".lock"))
        .collect();
    assert!(locks.is_empty(), "{locks:?}");
    // The layout is what the toolkit's readers expect: each scene is a simple sequence
    // whose defined pairs reproduce the manifest's ground truth.
    let seq = rgbd::formats::simple::open("s0", &a.join("scenes/scene_0000"), &Default::default())
        .unwrap();
    assert_eq!(seq.len(), 4);
    let pairs = seq.defined_pairs.clone().unwrap();
    assert_eq!(pairs, vec![(0, 1), (2, 3)]);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["complete"], true);
    let gt: Vec<f64> =
        serde_json::from_value(m["scenes"][0]["pairs"][0]["gt_ref_from_src"].clone()).unwrap();
    let (r, src) = (
        seq.records[0].world_from_camera.unwrap(),
        seq.records[1].world_from_camera.unwrap(),
    );
    let rel = rgbd::pair::relative_pose(&r, &src).row_major();
    assert!(
        gt.iter().zip(rel).all(|(a, b)| (a - b).abs() < 1e-9),
        "{gt:?} vs {rel:?}"
    );
    let overlap = m["scenes"][0]["pairs"][0]["overlap"].as_f64().unwrap();
    assert!(overlap > 0.3, "kept pairs exceed the threshold: {overlap}");
    // A different config in the same folder is refused, naming the hashes.
    let mut other = tiny(&a);
    other.args(["--min-overlap", "0.35"]);
    let o = other.output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("another configuration"));
    // Exporters (what their peers read: simgen/tests/export_peers.rs). Pairs mode goes
    // to the fragment benchmark; the RGB-D layouts need sequence mode and say so.
    let scannet = dir.path().join("scannet");
    let mut e = simgen();
    e.args(["export", "--format", "scannet", "--from"])
        .arg(&a)
        .arg("--out")
        .arg(&scannet);
    let o = e.output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--mode sequence"));
    let frag = dir.path().join("3dmatch");
    let mut e = simgen();
    e.args(["export", "--format", "threedmatch", "--from"])
        .arg(&a)
        .arg("--out")
        .arg(&frag);
    run_ok(e);
    let log = rgbd::formats::log::read_gt_log(&frag.join("scene_0000-evaluation/gt.log")).unwrap();
    assert_eq!(log.len(), 2);
    assert_eq!((log[0].ref_index, log[0].src_index), (0, 2));
    assert!(frag.join("scene_0000/cloud_bin_3.ply").exists());
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (full, killed) = (dir.path().join("full"), dir.path().join("killed"));
    run_ok(tiny(&full));
    // Kill at several points: after the first frame, and after the first scene.
    let marks = [
        killed.join("scenes/scene_0000/color/000000.png"),
        killed.join("scenes/scene_0000/scene.json"),
    ];
    for mark in &marks {
        let mut child = tiny(&killed)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while !mark.exists() && t0.elapsed() < Duration::from_secs(120) {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = child.kill(); // SIGKILL on Unix
        child.wait().unwrap();
        // Whatever was left, nothing incomplete is listed as complete.
        if let Ok(bytes) = std::fs::read(killed.join("manifest.json")) {
            let m: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            if m["complete"] == true {
                break; // The run finished before the kill landed.
            }
        }
        for entry in std::fs::read_dir(killed.join("scenes"))
            .into_iter()
            .flatten()
        {
            let d = entry.unwrap().path();
            assert!(
                !std::fs::read_dir(&d).unwrap().any(|e| e
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp"))
                    || !d.join("scene.json").exists(),
                "a finished scene holds temporary files"
            );
        }
    }
    run_ok(tiny(&killed));
    // Temporary files of the killed runs may remain only if they are ignored; none are.
    assert_same(&full, &killed);
}

#[test]
fn broken_objects_are_skipped_or_fatal_and_impossible_overlaps_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let objs = dir.path().join("objs");
    std::fs::create_dir_all(objs.join("good")).unwrap();
    std::fs::create_dir_all(objs.join("bad")).unwrap();
    for name in ["a", "b", "c"] {
        std::fs::write(
            objs.join(format!("good/{name}.obj")),
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 5\n",
        )
        .unwrap();
    }
    std::fs::write(
        objs.join("bad/broken.obj"),
        "mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    )
    .unwrap();
    let from = format!("obj:{}", objs.display());
    let out = dir.path().join("skip");
    let mut c = tiny(&out);
    c.args(["--objects-from", &from]);
    let text = run_ok(c);
    assert!(text.contains("skipped"), "{text}");
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("scenes/scene_0000/scene.json")).unwrap())
            .unwrap();
    let skipped = rec["skipped_objects"].as_array().unwrap();
    assert!(!skipped.is_empty() && skipped[0].as_str().unwrap().contains("broken.obj"));
    assert_eq!(
        rec["objects"].as_array().unwrap().len(),
        30,
        "skipped objects are replaced, never an empty scene"
    );
    let mut c = tiny(&dir.path().join("fatal"));
    c.args(["--objects-from", &from, "--fail-on-bad-object"]);
    let o = c.output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("broken.obj"));
    let mut c = tiny(&dir.path().join("impossible"));
    c.args(["--min-overlap", "0.999"]);
    let o = c.output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no candidate reached overlap"), "{err}");
    let m = dir.path().join("impossible/manifest.json");
    assert!(
        !m.exists(),
        "a failed run never writes a manifest that looks complete"
    );
}

#[test]
fn sequence_mode_writes_readable_trajectories_and_registers_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq_set");
    let registry = dir.path().join("datasets.toml");
    std::fs::write(&registry, "# test registry\n").unwrap();
    let mut c = simgen();
    c.args([
        "--scenes",
        "2",
        "--mode",
        "sequence",
        "--sequence-frames",
        "6",
        "--objects",
        "20",
    ])
    .args([
        "--width",
        "48",
        "--height",
        "36",
        "--spp",
        "2",
        "--backend",
        "obvhs",
        "--register",
        "--datasets",
    ])
    .arg(&registry)
    .arg("--out")
    .arg(&out);
    let text = run_ok(c);
    assert!(text.contains("registered as seq_set"), "{text}");
    let reg = rgbd::Registry::load(&registry).unwrap();
    let entry = reg.get("seq_set").unwrap();
    let train = entry.sequences(Some("train")).unwrap();
    assert_eq!(train.len(), 1);
    assert_eq!(train[0].len(), 6);
    assert!(train[0].defined_pairs.is_none());
    let frame = train[0].load(5).unwrap();
    assert!(frame.depth.data.iter().any(|d| *d > 0.0));
    let traj = rgbd::formats::tum::read_trajectory(&out.join("scenes/scene_0000/groundtruth.txt"))
        .unwrap();
    assert_eq!(traj.len(), 6);
    let gt = train[0].records[3].world_from_camera.unwrap();
    assert!((traj[3].1.translation() - gt.translation()).norm() < 1e-6);
    // Consecutive frames move smoothly (0.3 m/s at 30 fps: about 1 cm).
    let step = rgbd::pair::relative_pose(&traj[0].1, &traj[1].1)
        .translation()
        .norm();
    assert!(step < 0.03, "{step}");
}

#[test]
fn a_scene_another_process_is_writing_is_skipped_never_interleaved() {
    let dir = tempfile::tempdir().unwrap();
    let (full, shared) = (dir.path().join("full"), dir.path().join("shared"));
    run_ok(tiny(&full));
    // Another writer holds scene 0 (as a second Slurm task given the same scene would).
    let lock_path = shared.join("scenes/scene_0000/.simgen.lock");
    let lock = rgbd::io::FileLock::try_acquire(&lock_path)
        .unwrap()
        .expect("the lock is free");
    let o = tiny(&shared).output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let holder = format!("pid {}", std::process::id());
    assert!(
        text.contains("scene 0 is being written by")
            && text.contains(&holder)
            && text.contains("1 being written by another process"),
        "{text}"
    );
    // It did not do all its work, so it does not exit as if it had.
    assert!(
        !o.status.success() && text.contains("1 scenes of this run were being written"),
        "{text}"
    );
    assert!(!shared.join("scenes/scene_0000/scene.json").exists());
    assert!(shared.join("scenes/scene_0001/scene.json").exists());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(shared.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["complete"], false);
    // The holder goes (its lock with it, whatever its file says); a rerun finishes the
    // scene and removes the lock file: the same bytes as one uninterrupted run.
    drop(lock);
    run_ok(tiny(&shared));
    assert_same(&full, &shared);
}

#[test]
fn logs_that_are_not_a_terminal_get_progress_lines() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = tiny(&dir.path().join("out"));
    c.env("F2M_PROGRESS_EVERY_S", "0.05");
    let text = run_ok(c);
    let line = text
        .lines()
        .find(|l| l.contains(" simgen: ") && l.contains(" frames ("))
        .unwrap_or_else(|| panic!("no progress line in\n{text}"));
    // `<UTC time> simgen: done/total frames (share), rate, ...`
    let (time, rest) = line.split_once(' ').unwrap();
    assert!(time.ends_with('Z') && time.contains('T'), "{line}");
    let done_total = rest
        .strip_prefix("simgen: ")
        .and_then(|r| r.split(' ').next())
        .unwrap();
    let (done, total) = done_total.split_once('/').unwrap();
    assert!(done.parse::<u64>().unwrap() <= total.parse::<u64>().unwrap());
    assert_eq!(total, "8", "2 scenes x 2 pairs x 2 frames: {line}");
}

/// The object-file rows of the bad-input corpus, through the real binary: an MTL
/// colour with two numbers (tobj panics on it), a glTF node that is its own child,
/// and a glTF buffer outside the library. Each stops the run with an error naming
/// the file, and no dataset (no manifest) is left behind.
#[test]
fn bad_object_files_stop_the_run_naming_the_file_and_leave_no_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let quad = r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
      "nodes": [{"mesh": 0CHILDREN}], "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
      "buffers": [{"uri": "URI", "byteLength": 36}],
      "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}],
      "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                     "min": [0, 0, 0], "max": [1, 1, 0]}]}"#;
    let bin: Vec<u8> = [0.0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
        .iter()
        .flat_map(|c| c.to_le_bytes())
        .collect();
    std::fs::write(dir.path().join("outside.bin"), &bin).unwrap();
    /// Library kind, case, files of the library, what the error names.
    type Case<'a> = (&'a str, &'a str, Vec<(&'a str, String)>, &'a str);
    let cases: [Case; 3] = [
        (
            "obj",
            "kd",
            vec![
                (
                    "m.obj",
                    "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n".into(),
                ),
                ("m.mtl", "newmtl a\nKd 0.1 0.1\n".into()),
            ],
            "m.obj",
        ),
        (
            "gltf",
            "cycle",
            vec![(
                "q.gltf",
                quad.replace("CHILDREN", r#", "children": [0]"#)
                    .replace("URI", "q.bin"),
            )],
            "node 0 is reached twice",
        ),
        (
            "gltf",
            "outside",
            vec![(
                "q.gltf",
                quad.replace("CHILDREN", "")
                    .replace("URI", "../../outside.bin"),
            )],
            "outside its allowed root",
        ),
    ];
    for (kind, case, files, named) in cases {
        let lib = dir.path().join(case).join("lib/thing");
        std::fs::create_dir_all(&lib).unwrap();
        std::fs::write(lib.join("q.bin"), &bin).unwrap();
        for (name, text) in &files {
            std::fs::write(lib.join(name), text).unwrap();
        }
        let out = dir.path().join(case).join("out");
        let o = simgen()
            .env("RUST_BACKTRACE", "0")
            .args(["--scenes", "1", "--pairs-per-scene", "1", "--objects", "3"])
            .args([
                "--width",
                "16",
                "--height",
                "12",
                "--spp",
                "1",
                "--backend",
                "obvhs",
            ])
            .arg("--fail-on-bad-object")
            .arg("--objects-from")
            .arg(format!("{kind}:{}", lib.parent().unwrap().display()))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        let code = o.status.code();
        assert!(
            code.is_some_and(|c| c != 0 && c != 101),
            "{case}: {code:?} {err}"
        );
        let last = err.lines().rfind(|l| l.starts_with("Error")).unwrap_or("");
        assert!(
            last.contains(named) && last.contains(lib.to_str().unwrap()),
            "{case}: {err}"
        );
        assert!(!out.join("manifest.json").exists(), "{case}");
    }
}
