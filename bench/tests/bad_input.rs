//! The bad-input corpus through the `bench` binary: one broken dataset, checkpoint or
//! registry per row of issue 25, each run through `bench datasets check` and
//! `bench run`. Each must fail with a message that names the file (and its line or
//! key where there is one), and `bench run` must leave no file under its `--out`.

mod common;
use common::{bench, files_under, text};

use std::path::Path;

use rgbd::image::{write_color, write_depth_png};
use rgbd::{Intrinsics, RgbdFrame};

/// The camera of every fixture: 32 x 24.
fn camera() -> Intrinsics {
    Intrinsics::PRIMESENSE_640X480.resized(32, 24)
}

/// Three frames of the synthetic room.
fn frames() -> Vec<RgbdFrame> {
    (0..3)
        .map(|i| rgbd::synthetic::room_frame(i, &camera(), 3.0))
        .collect()
}

/// The registry lines of a layout that stores no intrinsics.
fn intrinsics_line() -> String {
    let k = camera();
    format!(
        "intrinsics = {{ fx = {}, fy = {}, cx = {}, cy = {}, width = 32, height = 24 }}\n",
        k.fx, k.fy, k.cx, k.cy
    )
}

/// A TUM RGB-D sequence of `frames` under `d`.
fn write_tum(d: &Path, frames: &[RgbdFrame]) {
    let (mut rgb, mut depth, mut gt) = (String::new(), String::new(), Vec::new());
    for (i, f) in frames.iter().enumerate() {
        let t = 10.0 + i as f64;
        write_color(&d.join(format!("rgb/{t:.6}.png")), &f.color).unwrap();
        write_depth_png(&d.join(format!("depth/{t:.6}.png")), &f.depth, 5000.0).unwrap();
        rgb.push_str(&format!("{t:.6} rgb/{t:.6}.png\n"));
        depth.push_str(&format!("{t:.6} depth/{t:.6}.png\n"));
        gt.push((t, f.world_from_camera.unwrap()));
    }
    std::fs::write(d.join("rgb.txt"), rgb).unwrap();
    std::fs::write(d.join("depth.txt"), depth).unwrap();
    rgbd::formats::tum::write_trajectory(&d.join("groundtruth.txt"), &gt).unwrap();
}

/// A ScanNet scene of `frames` under `d`.
fn write_scannet(d: &Path, frames: &[RgbdFrame]) {
    rgbd::formats::scannet::write_scene(d, frames.iter()).unwrap();
}

/// A 7-Scenes sequence `seq-01` of `frames` under `d`.
fn write_seven_scenes(d: &Path, frames: &[RgbdFrame]) {
    rgbd::formats::seven_scenes::write_sequence(&d.join("seq-01"), frames).unwrap();
}

/// A ScanNet++ iPhone capture of `frames` under `d`.
fn write_scannetpp(d: &Path, frames: &[RgbdFrame]) {
    rgbd::formats::scannetpp::write_scene(d, frames).unwrap();
}

/// One broken dataset: its name, format, writer, extra registry lines, how it is
/// broken, and what the error must name.
struct Case {
    name: &'static str,
    format: &'static str,
    write: fn(&Path, &[RgbdFrame]),
    registry_lines: String,
    breakage: fn(&Path),
    named: &'static [&'static str],
}

/// The broken datasets, one per row of issue 25.
fn cases() -> Vec<Case> {
    let case = |name, format, write, with_intrinsics: bool, breakage, named| Case {
        name,
        format,
        write,
        registry_lines: if with_intrinsics {
            intrinsics_line()
        } else {
            String::new()
        },
        breakage,
        named,
    };
    vec![
        case(
            "tum-nan-groundtruth",
            "tum",
            write_tum,
            true,
            |d| {
                let t = std::fs::read_to_string(d.join("groundtruth.txt")).unwrap();
                let mut lines: Vec<String> = t.lines().map(str::to_string).collect();
                lines[1] = "11.0000 nan 0 0 0 0 0 1".into();
                std::fs::write(d.join("groundtruth.txt"), lines.join("\n")).unwrap();
            },
            &["groundtruth.txt:2"],
        ),
        case(
            "tum-malformed-rgb-list",
            "tum",
            write_tum,
            true,
            |d| {
                std::fs::write(d.join("rgb.txt"), "10.000000 rgb/10.000000.png\n11.0 \n").unwrap();
            },
            &["rgb.txt:2"],
        ),
        case(
            "tum-listed-file-outside",
            "tum",
            write_tum,
            true,
            |d| {
                std::fs::copy(d.join("rgb/10.000000.png"), d.join("../outside.png")).unwrap();
                std::fs::write(d.join("rgb.txt"), "10.000000 ../outside.png\n").unwrap();
            },
            &["outside.png", "outside its allowed root"],
        ),
        case(
            "scannet-missing-intrinsic",
            "scannet",
            write_scannet,
            false,
            |d| std::fs::remove_dir_all(d.join("intrinsic")).unwrap(),
            &["intrinsic"],
        ),
        case(
            "seven-scenes-missing-depth",
            "seven-scenes",
            write_seven_scenes,
            true,
            |d| std::fs::remove_file(d.join("seq-01/frame-000001.depth.png")).unwrap(),
            &["frame-000001"],
        ),
        case(
            "seven-scenes-missing-pose",
            "seven-scenes",
            write_seven_scenes,
            true,
            |d| std::fs::remove_file(d.join("seq-01/frame-000002.pose.txt")).unwrap(),
            &["frame-000002.pose.txt"],
        ),
        case(
            "scannetpp-malformed-json",
            "scannetpp-iphone",
            write_scannetpp,
            false,
            |d| {
                let p = d.join("iphone/pose_intrinsic_imu.json");
                let t = std::fs::read_to_string(&p).unwrap();
                std::fs::write(
                    &p,
                    t.replacen("\"aligned_pose\":[", "\"aligned_pose\":[,", 1),
                )
                .unwrap();
            },
            &["pose_intrinsic_imu.json", "line 2"],
        ),
        case(
            "truncated-16-bit-depth",
            "tum",
            write_tum,
            true,
            |d| {
                let p = d.join("depth/11.000000.png");
                let b = std::fs::read(&p).unwrap();
                std::fs::write(&p, &b[..b.len() / 2]).unwrap();
            },
            &["11.000000.png"],
        ),
    ]
}

/// `bench datasets check` and `bench run` on a registry of one dataset `bad`.
fn check_and_run(registry: &Path, out: &Path) -> [std::process::Output; 2] {
    let reg = registry.to_str().unwrap();
    [
        bench(&["--datasets", reg, "datasets", "check", "bad"]),
        bench(&[
            "--datasets",
            reg,
            "run",
            "--dataset",
            "bad",
            "--setting",
            "1",
            "--methods",
            "identity",
            "--out",
            out.to_str().unwrap(),
        ]),
    ]
}

#[test]
fn every_broken_dataset_fails_by_name_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let frames = frames();
    let cases = cases();
    assert_eq!(cases.len(), 8);
    for c in cases {
        let root = dir.path().join(c.name);
        let data = root.join("data");
        (c.write)(&data, &frames);
        (c.breakage)(&data);
        let reg = root.join("datasets.toml");
        std::fs::write(
            &reg,
            format!(
                "[datasets.bad]\nformat = \"{}\"\nroot = \"{}\"\n{}",
                c.format,
                data.display(),
                c.registry_lines
            ),
        )
        .unwrap();
        let out = root.join("out");
        for o in &check_and_run(&reg, &out) {
            let msg = text(o);
            let case = c.name;
            assert!(!o.status.success(), "{case}: {msg}");
            assert!(o.status.code().is_some_and(|c| c != 101), "{case}: {msg}");
            for n in c.named {
                assert!(
                    msg.contains(n),
                    "{case}: the message does not name {n:?}: {msg}"
                );
            }
        }
        assert!(
            files_under(&out).is_empty(),
            "{}: {:?}",
            c.name,
            files_under(&out)
        );
    }
}

#[test]
fn a_truncated_checkpoint_is_named_by_the_method_that_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let data = root.join("data");
    write_tum(&data, &frames());
    let ckpt = root.join("model");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("config.json"), "{\"model\": {\"kind\": ").unwrap();
    let reg = root.join("datasets.toml");
    std::fs::write(
        &reg,
        format!(
            "[datasets.ok]\nformat = \"tum\"\nroot = \"{}\"\n{}",
            data.display(),
            intrinsics_line()
        ),
    )
    .unwrap();
    let out = root.join("out");
    let method = format!("f2m:{}", ckpt.display());
    let o = bench(&[
        "--datasets",
        reg.to_str().unwrap(),
        "run",
        "--dataset",
        "ok",
        "--setting",
        "1",
        "--methods",
        &method,
        "--out",
        out.to_str().unwrap(),
    ]);
    let msg = text(&o);
    assert!(!o.status.success() && msg.contains("config.json"), "{msg}");
    assert!(files_under(&out).is_empty(), "{:?}", files_under(&out));
}

#[test]
fn a_broken_registry_is_named_by_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    for (case, text_of, named) in [
        (
            "toml-syntax",
            "[datasets.x\nformat = \"tum\"\n",
            &["datasets.toml:1:"][..],
        ),
        (
            "unset-variable",
            "[datasets.x]\nformat = \"tum\"\nroot = \"${F2M_NO_SUCH_VARIABLE}/x\"\n",
            &["datasets.toml:3:", "F2M_NO_SUCH_VARIABLE"][..],
        ),
    ] {
        let reg = dir.path().join(case).join("datasets.toml");
        std::fs::create_dir_all(reg.parent().unwrap()).unwrap();
        std::fs::write(&reg, text_of).unwrap();
        let o = bench(&["--datasets", reg.to_str().unwrap(), "datasets", "list"]);
        let msg = text(&o);
        assert!(!o.status.success(), "{case}: {msg}");
        for n in named {
            assert!(
                msg.contains(n),
                "{case}: the message does not name {n:?}: {msg}"
            );
        }
    }
}
