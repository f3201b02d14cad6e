//! `simgen export` read back the way each peer's own loader or evaluator reads it,
//! written from their documented conventions (../shared/design/METHOD-SOURCES.md §1.2-1.3
//! for UR&R / BYOC / LLT / PointMBF; the 3DMatch benchmark's evaluators for the
//! fragments), not from the toolkit's readers:
//!
//! - which files and names they open, which split folders or tags they look for;
//! - which pairs their default samplers form (UR&R's VideoDataset rule: strided
//!   `frames[::S]` for valid/test, every `(f[i], f[i+S])` for train, the last possible
//!   pair dropped, S = 20) or which pairs an evaluator counts (fragment indices more
//!   than 1 apart);
//! - that the frames of those pairs align under the poses as the loader composes them
//!   (median nearest-neighbour distance far below identity's).

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Matrix4, Point3};
use rgbd::geometry::knn::NearestNeighbors;

fn simgen() -> Command {
    Command::new(env!("CARGO_BIN_EXE_simgen"))
}

fn run(mut c: Command) -> (bool, String) {
    let o = c.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.success(), text)
}

fn run_ok(c: Command) -> String {
    let (ok, text) = run(c);
    assert!(ok, "simgen failed:\n{text}");
    text
}

/// Two sequence-mode scenes (one train, one val) of 61 frames at 128x96.
fn sequences(out: &Path) -> Command {
    let mut c = simgen();
    c.args(["--mode", "sequence", "--scenes", "2", "--split", "1,1"])
        .args(["--sequence-frames", "61", "--objects", "20"])
        .args([
            "--width", "128", "--height", "96", "--spp", "1", "--seed", "3",
        ])
        .args(["--backend", "obvhs", "--out"])
        .arg(out);
    c
}

fn export(from: &Path, format: &str, out: &Path) -> Command {
    let mut c = simgen();
    c.args(["export", "--format", format, "--from"])
        .arg(from)
        .arg("--out")
        .arg(out);
    c
}

fn loadtxt(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect()
}

fn matrix4(rows: &[Vec<f64>]) -> Matrix4<f64> {
    assert_eq!(rows.len(), 4);
    Matrix4::from_fn(|r, c| rows[r][c])
}

/// A 16-bit PNG in millimetres, as metres (PIL / cv2 IMREAD_UNCHANGED, / 1000).
fn depth_m(path: &Path) -> (u32, u32, Vec<f64>) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let img = img.as_luma16().expect("16-bit depth PNG").clone();
    let (w, h) = img.dimensions();
    (
        w,
        h,
        img.into_raw()
            .iter()
            .map(|&d| f64::from(d) / 1000.0)
            .collect(),
    )
}

/// Back-projection as UR&R's loader does it (METHOD-SOURCES §1.4): pixel (u, v) at
/// (u + 0.5, v + 0.5) through the stored K, valid depth only, camera frame. The export
/// writes K as simgen (and ScanNet) state it, pixel centres at integer coordinates, so
/// the peers see it half a pixel off, as they see ScanNet.
fn points(depth: &(u32, u32, Vec<f64>), k: &Matrix3<f64>) -> Vec<Point3<f64>> {
    let (w, _, d) = depth;
    d.iter()
        .enumerate()
        .filter(|(_, z)| **z > 0.0)
        .map(|(i, &z)| {
            let (u, v) = ((i as u32 % w) as f64 + 0.5, (i as u32 / w) as f64 + 0.5);
            Point3::new(
                (u - k[(0, 2)]) * z / k[(0, 0)],
                (v - k[(1, 2)]) * z / k[(1, 1)],
                z,
            )
        })
        .collect()
}

/// Median nearest-neighbour distance of `a` moved by `b_from_a` to `b`.
fn median_nn(a: &[Point3<f64>], b: &[Point3<f64>], b_from_a: &Matrix4<f64>) -> f64 {
    let index = NearestNeighbors::new(&b.iter().map(|p| p.cast::<f32>()).collect::<Vec<_>>());
    let mut d: Vec<f64> = a
        .iter()
        .map(|p| {
            let q = b_from_a.transform_point(p).cast::<f32>();
            f64::from(index.nearest(&q).unwrap().distance)
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// `a` and `b` align under `b_from_a`: better than under the identity by half, and no
/// worse (within 2 mm) than under `b_from_a` moved by 5 cm along any axis, so the pose
/// is where the clouds meet (the median of point-to-point distances hardly changes when
/// a shift slides walls along themselves; absolute distances depend on the test's
/// small images).
fn assert_aligned(a: &[Point3<f64>], b: &[Point3<f64>], b_from_a: &Matrix4<f64>, what: &str) {
    let at = median_nn(a, b, b_from_a);
    let identity = median_nn(a, b, &Matrix4::identity());
    assert!(
        at * 2.0 < identity,
        "{what}: median NN {at:.4} m under the poses, {identity:.4} m under identity"
    );
    for axis in 0..3 {
        for step in [-0.05, 0.05] {
            let mut moved = *b_from_a;
            moved[(axis, 3)] += step;
            let off = median_nn(a, b, &moved);
            assert!(
                at < off + 0.002,
                "{what}: median NN {at:.4} m under the poses, {off:.4} m 5 cm off along axis {axis}"
            );
        }
    }
}

/// UR&R's VideoDataset pairs of one sequence's sorted frame ids (METHOD-SOURCES §1.3):
/// (view 0, view 1) with view 0 the later frame.
fn video_pairs(ids: &[u64], strided: bool, spacing: usize) -> Vec<(u64, u64)> {
    let (frames, stride): (Vec<u64>, usize) = if strided {
        (ids.iter().copied().step_by(spacing).collect(), 1)
    } else {
        (ids.to_vec(), spacing)
    };
    let n = frames.len();
    (0..n.saturating_sub(2 * stride))
        .map(|i| (frames[i + stride], frames[i]))
        .collect()
}

/// One loaded instance: paths, camera-to-world and intrinsics per frame id.
struct Frame {
    depth: PathBuf,
    extrinsic: Matrix4<f64>,
    intrinsic: Matrix3<f64>,
}

/// Checks the pairs of one sequence align under `Rt = inv(P_1) P_0` (view 0 into
/// view 1, UR&R's relative pose) far better than under the identity.
fn assert_pairs_align(frames: &std::collections::BTreeMap<u64, Frame>, pairs: &[(u64, u64)]) {
    assert!(!pairs.is_empty());
    for &(v0, v1) in pairs {
        let (a, b) = (&frames[&v0], &frames[&v1]);
        let pa = points(&depth_m(&a.depth), &a.intrinsic);
        let pb = points(&depth_m(&b.depth), &b.intrinsic);
        let rt = b.extrinsic.try_inverse().unwrap() * a.extrinsic;
        assert_aligned(&pa, &pb, &rt, &format!("pair ({v0}, {v1})"));
    }
}

#[test]
fn scannet_and_3dmatch_rgbd_exports_load_as_the_peers_load_them() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("seq");
    run_ok(sequences(&data));
    let scannet = dir.path().join("scannet");
    scannet_loads_as_the_peers_load_it(&data, &scannet);
    threedmatch_rgbd_loads_as_the_peers_load_it(&data, &dir.path().join("3dmatch-rgbd"));
    // --- Bad input: a second export into a folder holding something else is refused;
    // the same export again is a no-op; an interrupted one never looks complete.
    let (ok, text) = run(export(&data, "threedmatch-rgbd", &scannet));
    assert!(!ok && text.contains("another export"), "{text}");
    let again = run_ok(export(&data, "scannet", &scannet));
    assert!(again.contains("nothing written"), "{again}");
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let (ok, text) = run(export(&data, "scannet", &other));
    assert!(!ok && text.contains("not a simgen export"), "{text}");
    assert_eq!(
        std::fs::read_to_string(other.join("notes.txt")).unwrap(),
        "mine"
    );
}

/// Exports `data` to `scannet` and reads it back as the peers do.
fn scannet_loads_as_the_peers_load_it(data: &Path, scannet: &Path) {
    // ScanNet, as create_scannet_dict.py + VideoDataset read it (UR&R, BYOC, LLT;
    // PointMBF adds depth/<id>_complete.png).
    let text = run_ok(export(data, "scannet", scannet));
    assert!(text.contains("export.json"), "{text}");
    for (split, strided, expected_scene) in [
        ("train", false, "scene_0000"),
        ("valid", true, "scene_0001"),
        ("test", true, "scene_0001"),
    ] {
        let scans = scannet.join(split).join("scans");
        let scenes: Vec<String> = std::fs::read_dir(&scans)
            .unwrap_or_else(|e| panic!("{}: {e}", scans.display()))
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("scene"))
            .collect();
        assert_eq!(scenes, vec![expected_scene.to_string()], "{split}");
        let root = scans.join(expected_scene);
        let intrinsic = matrix4(&loadtxt(&root.join("intrinsic/intrinsic_color.txt")));
        let k = intrinsic.fixed_view::<3, 3>(0, 0).into_owned();
        let mut frames = std::collections::BTreeMap::new();
        for e in std::fs::read_dir(root.join("color")).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            let id: u64 = name.strip_suffix(".jpg").unwrap().parse().unwrap();
            let extrinsic = matrix4(&loadtxt(&root.join(format!("pose/{id}.txt"))));
            assert!(
                extrinsic.iter().all(|x| x.is_finite()),
                "frame {id} would be dropped"
            );
            let depth = root.join(format!("depth/{id}.png"));
            let complete = root.join(format!("depth/{id}_complete.png"));
            assert_eq!(
                std::fs::read(&complete).unwrap(),
                std::fs::read(&depth).unwrap(),
                "PointMBF's {}",
                complete.display()
            );
            frames.insert(
                id,
                Frame {
                    depth,
                    extrinsic,
                    intrinsic: k,
                },
            );
        }
        assert_eq!(frames.len(), 61);
        let ids: Vec<u64> = frames.keys().copied().collect();
        let pairs = video_pairs(&ids, strided, 20);
        // 61 frames: strided gives frames 0, 20, 40, 60 and 2 pairs; train 61 - 40.
        assert_eq!(pairs.len(), if strided { 2 } else { 21 }, "{split}");
        let pairs: Vec<_> = if strided {
            pairs
        } else {
            pairs.into_iter().step_by(10).collect()
        };
        assert_pairs_align(&frames, &pairs);
    }
    // The second split folder of the same scenes is the same files.
    assert_eq!(
        std::fs::read(scannet.join("valid/scans/scene_0001/depth/7.png")).unwrap(),
        std::fs::read(scannet.join("test/scans/scene_0001/depth/7.png")).unwrap()
    );
}

/// Exports `data` to `rgbd` and reads it back as the peers do.
fn threedmatch_rgbd_loads_as_the_peers_load_it(data: &Path, rgbd: &Path) {
    // 3DMatch RGB-D, as create_3dmatch_rgbd_dict.py + VideoDataset read it.
    run_ok(export(data, "threedmatch-rgbd", rgbd));
    let split_file = std::fs::read_to_string(rgbd.join("3dmatch_splits.txt")).unwrap();
    let splits: Vec<(String, String)> = split_file
        .lines()
        .map(|l| {
            let parts: Vec<&str> = l.trim().split(", ").collect();
            (parts[0].to_string(), parts[1].to_string())
        })
        .collect();
    let of = |tag: &str| -> Vec<String> {
        splits
            .iter()
            .filter(|(t, _)| t == tag)
            .map(|(_, s)| s.clone())
            .collect()
    };
    assert_eq!(of("TRAIN"), vec!["scene_0000"]);
    assert_eq!(of("VALID"), vec!["scene_0001"]);
    assert_eq!(of("TEST"), vec!["scene_0001"]);
    for (tag, strided) in [("TRAIN", false), ("TEST", true)] {
        let scene = &of(tag)[0];
        let root = rgbd.join(scene);
        let k_rows = loadtxt(&root.join("camera-intrinsics.txt"));
        let k = Matrix3::from_fn(|r, c| k_rows[r][c]);
        let seqs: Vec<String> = std::fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("seq-"))
            .collect();
        assert_eq!(seqs, vec!["seq-01".to_string()]);
        let seq = root.join("seq-01");
        let mut stems: Vec<String> = std::fs::read_dir(&seq)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".color.png"))
            .map(|n| n.split(".color").next().unwrap().to_string())
            .collect();
        stems.sort();
        let mut frames = std::collections::BTreeMap::new();
        for stem in &stems {
            let depth = seq.join(format!("{stem}.depth.png"));
            let pose = seq.join(format!("{stem}.pose.txt"));
            assert!(depth.exists() && pose.exists(), "{stem} would be skipped");
            let extrinsic = matrix4(&loadtxt(&pose));
            assert!(extrinsic.iter().all(|x| x.is_finite()));
            let id: u64 = stem.split('-').nth(1).unwrap().parse().unwrap();
            frames.insert(
                id,
                Frame {
                    depth,
                    extrinsic,
                    intrinsic: k,
                },
            );
        }
        assert_eq!(frames.len(), 61, "{tag}");
        let ids: Vec<u64> = frames.keys().copied().collect();
        let pairs = video_pairs(&ids, strided, 20);
        let pairs: Vec<_> = if strided {
            pairs
        } else {
            pairs.into_iter().step_by(10).collect()
        };
        assert_pairs_align(&frames, &pairs);
    }
}

/// Reads a binary little-endian PLY of `x y z` floats (and optional colours), as
/// Open3D's reader would give its points.
fn read_ply(path: &Path) -> Vec<Point3<f64>> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let end = b"end_header\n";
    let at = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..at]).unwrap();
    assert!(header.contains("format binary_little_endian 1.0"));
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    let stride = 12
        + if header.contains("property uchar red") {
            3
        } else {
            0
        };
    assert_eq!(bytes.len() - at, n * stride, "{}", path.display());
    (0..n)
        .map(|i| {
            let f = |k: usize| {
                let o = at + i * stride + 4 * k;
                f64::from(f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()))
            };
            Point3::new(f(0), f(1), f(2))
        })
        .collect()
}

/// The evaluators' reading of `gt.log` (lines split on tabs; items of 5 lines).
fn read_gt_log_as_evaluators(path: &Path) -> Vec<([usize; 3], Matrix4<f64>)> {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() % 5, 0);
    lines
        .chunks(5)
        .map(|item| {
            let meta: Vec<usize> = item[0]
                .split('\t')
                .map(|x| x.trim().parse().unwrap())
                .collect();
            let rows: Vec<Vec<f64>> = item[1..]
                .iter()
                .map(|l| l.split('\t').map(|x| x.trim().parse().unwrap()).collect())
                .collect();
            ([meta[0], meta[1], meta[2]], matrix4(&rows))
        })
        .collect()
}

/// The benchmark's score of `est` for a pair (METHOD: translation and quaternion
/// vector part of `inv(gt) est` against `gt.info`, over its [0][0]).
fn benchmark_error(gt: &Matrix4<f64>, est: &Matrix4<f64>, info: &[f64]) -> f64 {
    let d = gt.try_inverse().unwrap() * est;
    let r = d.fixed_view::<3, 3>(0, 0).into_owned();
    let q = nalgebra::UnitQuaternion::from_matrix(&r);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let e = [d[(0, 3)], d[(1, 3)], d[(2, 3)], s * q.i, s * q.j, s * q.k];
    let mut p = 0.0;
    for r in 0..6 {
        for c in 0..6 {
            p += e[r] * info[r * 6 + c] * e[c];
        }
    }
    p / info[0]
}

fn check_fragment_benchmark(root: &Path, scene: &str) -> usize {
    let eval = root.join(format!("{scene}-evaluation"));
    let log = read_gt_log_as_evaluators(&eval.join("gt.log"));
    let info = rgbd::formats::log::read_gt_info(&eval.join("gt.info")).unwrap();
    assert_eq!(log.len(), info.len());
    let n = log[0].0[2];
    let mut counted = 0;
    let mut recalled = 0;
    for ((meta, gt), inf) in log.iter().zip(&info) {
        assert_eq!(
            [meta[0], meta[1], meta[2]],
            [
                inf.ref_index as usize,
                inf.src_index as usize,
                inf.fragment_count as usize
            ]
        );
        assert!(meta[0] < meta[1] && meta[1] < n && meta[2] == n);
        if meta[1] - meta[0] <= 1 {
            continue;
        }
        counted += 1;
        let i = read_ply(&root.join(scene).join(format!("cloud_bin_{}.ply", meta[0])));
        let j = read_ply(&root.join(scene).join(format!("cloud_bin_{}.ply", meta[1])));
        assert_aligned(&j, &i, gt, &format!("{scene} {meta:?}"));
        assert!(inf.information[0] > 0.0, "{meta:?}: no overlapping points");
        // A perfect estimate scores 0 (recalled at the benchmark's 0.04); one 30 cm off
        // along x scores 0.3^2 = 0.09 (translation comes first and [0][0] counts the
        // points), a number, not NaN.
        let p = benchmark_error(gt, gt, &inf.information);
        recalled += usize::from(p < 0.04);
        let mut off = *gt;
        off[(0, 3)] += 0.3;
        let q = benchmark_error(gt, &off, &inf.information);
        assert!(
            (q - 0.09).abs() < 1e-6,
            "{meta:?}: 30 cm along x scores {q}"
        );
    }
    assert!(counted > 0, "{scene}: the evaluators count no pair");
    assert_eq!(recalled, counted);
    counted
}

#[test]
fn the_fragment_benchmark_export_is_counted_by_the_evaluators_in_both_modes() {
    let dir = tempfile::tempdir().unwrap();
    // Pairs mode: 3 pairs per scene.
    let pairs = dir.path().join("pairs");
    let mut c = simgen();
    c.args(["--scenes", "1", "--pairs-per-scene", "3", "--objects", "20"])
        .args([
            "--width", "128", "--height", "96", "--spp", "1", "--seed", "5",
        ])
        .args(["--backend", "obvhs", "--out"])
        .arg(&pairs);
    run_ok(c);
    // The RGB-D layouts refuse pairs mode, naming why and what to do.
    for format in ["scannet", "threedmatch-rgbd"] {
        let (ok, text) = run(export(&pairs, format, &dir.path().join(format)));
        assert!(!ok, "{format} accepted pairs mode");
        assert!(
            text.contains("--mode sequence") && text.contains("view_spacing"),
            "{text}"
        );
        assert!(!dir.path().join(format).exists());
    }
    let frag = dir.path().join("frag-pairs");
    let text = run_ok(export(&pairs, "threedmatch", &frag));
    assert!(text.contains("3 pairs"), "{text}");
    assert_eq!(check_fragment_benchmark(&frag, "scene_0000"), 3);
    let log = read_gt_log_as_evaluators(&frag.join("scene_0000-evaluation/gt.log"));
    let numbering: Vec<[usize; 3]> = log.iter().map(|(m, _)| *m).collect();
    assert_eq!(numbering, vec![[0, 3, 6], [1, 4, 6], [2, 5, 6]]);

    // Killed mid-export: only DIR.partial exists, never a DIR that looks complete;
    // the rerun replaces the partial folder and gives the same files.
    let killed = dir.path().join("frag-killed");
    let partial = dir.path().join("frag-killed.partial");
    let mut child = export(&pairs, "threedmatch", &killed)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !partial.join("scene_0000/cloud_bin_0.ply").exists()
        && t0.elapsed() < std::time::Duration::from_secs(60)
        && child.try_wait().unwrap().is_none()
    {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let _ = child.kill();
    child.wait().unwrap();
    assert!(killed.exists() == killed.join("export.json").exists());
    run_ok(export(&pairs, "threedmatch", &killed));
    assert!(!partial.exists());
    for name in [
        "scene_0000-evaluation/gt.log",
        "scene_0000-evaluation/gt.info",
        "scene_0000/cloud_bin_5.ply",
    ] {
        assert_eq!(
            std::fs::read(killed.join(name)).unwrap(),
            std::fs::read(frag.join(name)).unwrap(),
            "{name}"
        );
    }
    // A stale partial folder of an earlier export is replaced; a folder of that name
    // that the exporter did not start is refused and left alone.
    let stale = dir.path().join("frag-stale");
    let stale_partial = dir.path().join("frag-stale.partial");
    std::fs::create_dir_all(stale_partial.join("scene_0000")).unwrap();
    std::fs::write(stale_partial.join(".simgen-export-partial"), "").unwrap();
    std::fs::write(stale_partial.join("scene_0000/cloud_bin_9.ply"), "junk").unwrap();
    run_ok(export(&pairs, "threedmatch", &stale));
    assert!(!stale_partial.exists() && !stale.join("scene_0000/cloud_bin_9.ply").exists());
    let mine = dir.path().join("frag-mine");
    std::fs::create_dir_all(dir.path().join("frag-mine.partial")).unwrap();
    std::fs::write(dir.path().join("frag-mine.partial/notes.txt"), "mine").unwrap();
    let (ok, text) = run(export(&pairs, "threedmatch", &mine));
    assert!(
        !ok && text.contains("not an interrupted simgen export"),
        "{text}"
    );
    assert!(dir.path().join("frag-mine.partial/notes.txt").exists());
    // A corrupt scene record is an error that names it.
    let scene_json = pairs.join("scenes/scene_0000/scene.json");
    let good = std::fs::read(&scene_json).unwrap();
    std::fs::write(&scene_json, &good[..good.len() / 2]).unwrap();
    let (ok, text) = run(export(&pairs, "threedmatch", &dir.path().join("frag-bad")));
    assert!(!ok && text.contains("scene.json"), "{text}");
    std::fs::write(&scene_json, &good).unwrap();

    // Sequence mode: fragments every 10 frames, pairs over 0.3 overlap.
    let seq = dir.path().join("seq");
    let mut c = sequences(&seq);
    c.args(["--shard", "1/2"]); // scene_0000 only: the rest of the run is not needed
    run_ok(c);
    let frag = dir.path().join("frag-seq");
    let (ok, text) = run(export(&seq, "threedmatch", &frag));
    assert!(
        !ok && text.contains("not complete") && text.contains("--allow-incomplete"),
        "{text}"
    );
    let mut c = export(&seq, "threedmatch", &frag);
    c.args(["--fragment-every", "10", "--allow-incomplete"]);
    run_ok(c);
    let counted = check_fragment_benchmark(&frag, "scene_0000");
    assert!(counted >= 2, "{counted}");
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(frag.join("export.json")).unwrap()).unwrap();
    assert_eq!(record["missing_scenes"][0], "scene_0001");
}
