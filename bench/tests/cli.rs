//! The `bench` binary as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(args)
        .output()
        .expect("bench runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn checkout_registry() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets.toml")
        .display()
        .to_string()
}

#[test]
fn lists_the_registered_samples() {
    let o = bench(&["--datasets", &checkout_registry(), "datasets", "list"]);
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    for name in [
        "iclnuim_livingroom1_clean_211",
        "redwood_livingroom1_noisy_5",
        "tum_fr1_pairs_2",
    ] {
        assert!(out.contains(name), "{out}");
    }
}

#[test]
fn every_registered_sample_checks_clean() {
    for (name, frames) in [
        ("iclnuim_livingroom1_clean_211", 211),
        ("redwood_livingroom1_noisy_5", 5),
        ("tum_fr1_pairs_2", 4),
    ] {
        let o = bench(&[
            "--datasets",
            &checkout_registry(),
            "datasets",
            "check",
            name,
        ]);
        let out = text(&o);
        assert!(o.status.success(), "{out}");
        assert!(
            out.contains(&format!("all {frames} frames passed")),
            "{out}"
        );
        assert!(out.contains("| sequence | frames |"), "{out}");
    }
}

#[test]
fn a_mistyped_registry_key_names_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let reg = dir.path().join("datasets.toml");
    std::fs::write(
        &reg,
        "[datasets.x]\nformat = \"simple\"\nroot = \"x\"\ndepth_sacle = 1000.0\n",
    )
    .unwrap();
    let o = bench(&["--datasets", reg.to_str().unwrap(), "datasets", "list"]);
    assert!(!o.status.success());
    let out = text(&o);
    assert!(
        out.contains("datasets.toml:4:") && out.contains("datasets.x.depth_sacle"),
        "{out}"
    );
}

#[test]
fn a_broken_frame_is_reported_by_name_and_fails_the_check() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    // Two frames in the simple layout; the second depth is 8-bit.
    let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(32, 24);
    for i in 0..2 {
        let f = rgbd::synthetic::room_frame(i, &k, 3.0);
        rgbd::image::write_color(&data.join(format!("color/{i:06}.png")), &f.color).unwrap();
        rgbd::image::write_depth_png(&data.join(format!("depth/{i:06}.png")), &f.depth, 1000.0)
            .unwrap();
    }
    image::GrayImage::new(32, 24)
        .save(data.join("depth/000001.png"))
        .unwrap();
    rgbd::formats::simple::write_intrinsics(&data, &k, 1000.0).unwrap();
    let reg = dir.path().join("datasets.toml");
    std::fs::write(&reg, "[datasets.d]\nformat = \"simple\"\nroot = \"d\"\n").unwrap();
    let o = bench(&[
        "--datasets",
        reg.to_str().unwrap(),
        "datasets",
        "check",
        "d",
    ]);
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("000001.png") && out.contains("16-bit"),
        "{out}"
    );
    assert!(out.contains("1 of 2 frames failed"), "{out}");
}

#[test]
fn shard_arguments_that_cannot_be_right_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let registry = checkout_registry();
    let job = |extra: &[&str], env: &[(&str, &str)]| {
        let mut args = vec![
            "--datasets",
            &registry,
            "run",
            "--dataset",
            "iclnuim_livingroom1_clean_211",
            "--methods",
            "identity",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let mut c = Command::new(env!("CARGO_BIN_EXE_bench"));
        c.args(&args);
        for v in [
            "SLURM_ARRAY_TASK_ID",
            "SLURM_ARRAY_TASK_MIN",
            "SLURM_ARRAY_TASK_MAX",
            "SLURM_ARRAY_TASK_COUNT",
            "JOB_COMPLETION_INDEX",
        ] {
            c.env_remove(v);
        }
        c.envs(env.iter().copied());
        c.output().expect("bench runs")
    };
    let refused = |o: &Output, needle: &str| {
        assert!(
            !o.status.success() && text(o).contains(needle),
            "expected a refusal naming {needle:?}:\n{}",
            text(o)
        );
    };
    refused(&job(&["--shard", "5/4"], &[]), "shard 5/4 is out of range");
    refused(
        &job(&["--shard", "auto"], &[]),
        "neither SLURM_ARRAY_TASK_ID",
    );
    let task_2_of_4 = [
        ("SLURM_ARRAY_TASK_ID", "2"),
        ("SLURM_ARRAY_TASK_MIN", "0"),
        ("SLURM_ARRAY_TASK_MAX", "3"),
        ("SLURM_ARRAY_TASK_COUNT", "4"),
    ];
    refused(
        &job(&["--shard", "1/4"], &task_2_of_4),
        "--shard 1/4 disagrees with this Slurm array task's shard 3/4",
    );
    refused(
        &job(&["--shard", "auto/4"], &[("JOB_COMPLETION_INDEX", "4")]),
        "out of range",
    );
    // Shards are for the run stage; eval merges them.
    let mut eval = vec!["--datasets", &registry, "eval"];
    eval.extend(["--dataset", "iclnuim_livingroom1_clean_211"]);
    eval.extend(["--out", out.to_str().unwrap(), "--shard", "1/2"]);
    refused(&bench(&eval), "--shard is for `bench run` only");
    assert!(!out.exists(), "nothing was written");
}

#[test]
fn zero_spacings_and_strides_are_usage_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let registry = checkout_registry();
    let cases: [&[&str]; 4] = [
        &["--setting", "0"],
        &["--setting", "20,0"],
        &["--every", "0"],
        &["--setting=-3"],
    ];
    for bad in cases {
        let mut args = vec!["--datasets", &registry, "run"];
        args.extend([
            "--dataset",
            "iclnuim_livingroom1_clean_211",
            "--protocol",
            "all",
        ]);
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(bad);
        let o = bench(&args);
        // clap's usage error (2), naming the flag; a panic would exit with 101.
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
        let flag = bad[0].split('=').next().unwrap();
        assert!(text(&o).contains(flag), "{bad:?}: {}", text(&o));
    }
    assert!(!out.exists(), "nothing was written");
}

#[test]
fn no_flag_value_reaches_a_panic_in_the_real_binary() {
    let probe = rgbd::cli::probe_binary(Path::new(env!("CARGO_BIN_EXE_bench"))).unwrap();
    assert!(probe.problems.is_empty(), "{}", probe.problems.join("\n"));
    assert!(probe.commands.len() >= 5, "{:?}", probe.commands);
    eprintln!(
        "bench: {} commands, {} runs",
        probe.commands.len(),
        probe.runs
    );
}

/// Every file under `root` (none when it does not exist).
fn files_under(root: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// The bad-input corpus: one broken dataset or registry per row of issue 25, each run
/// through `bench datasets check` and `bench run`. Each must fail with a message that
/// names the file (and its line or key where there is one), and `bench run` must
/// leave no file under its `--out`.
#[test]
fn the_bad_input_corpus_fails_by_name_and_writes_nothing() {
    use rgbd::image::{write_color, write_depth_png};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(32, 24);
    let frames: Vec<_> = (0..3)
        .map(|i| rgbd::synthetic::room_frame(i, &k, 3.0))
        .collect();
    // Builders of one valid sequence per layout.
    let tum = |d: &Path| {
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
    };
    let scannet = |d: &Path| {
        rgbd::formats::scannet::write_scene(d, frames.iter()).unwrap();
    };
    let seven = |d: &Path| {
        let seq = d.join("seq-01");
        let enc = rgbd::formats::seven_scenes::depth_encoding();
        for (i, f) in frames.iter().enumerate() {
            write_color(&seq.join(format!("frame-{i:06}.color.png")), &f.color).unwrap();
            write_depth_png(
                &seq.join(format!("frame-{i:06}.depth.png")),
                &f.depth,
                enc.scale,
            )
            .unwrap();
            let m = f.world_from_camera.unwrap().matrix();
            let rows: Vec<String> = (0..4)
                .map(|r| {
                    (0..4)
                        .map(|c| m[(r, c)].to_string())
                        .collect::<Vec<_>>()
                        .join("\t")
                })
                .collect();
            std::fs::write(seq.join(format!("frame-{i:06}.pose.txt")), rows.join("\n")).unwrap();
        }
    };
    let scannetpp = |d: &Path| {
        let mut entries = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            let id = format!("frame_{i:06}");
            write_color(&d.join(format!("iphone/rgb/{id}.jpg")), &f.color).unwrap();
            write_depth_png(&d.join(format!("iphone/depth/{id}.png")), &f.depth, 1000.0).unwrap();
            let m = f.world_from_camera.unwrap().matrix();
            let rows: Vec<String> = (0..4)
                .map(|r| {
                    format!(
                        "[{}, {}, {}, {}]",
                        m[(r, 0)],
                        m[(r, 1)],
                        m[(r, 2)],
                        m[(r, 3)]
                    )
                })
                .collect();
            entries.push(format!(
                "\"{id}\": {{\"aligned_pose\": [{}], \"intrinsic\": [[{}, 0, {}], [0, {}, {}], [0, 0, 1]]}}",
                rows.join(", "),
                k.fx,
                k.cx,
                k.fy,
                k.cy
            ));
        }
        std::fs::write(
            d.join("iphone/pose_intrinsic_imu.json"),
            format!("{{\n{}\n}}\n", entries.join(",\n")),
        )
        .unwrap();
    };
    let intrinsics = format!(
        "intrinsics = {{ fx = {}, fy = {}, cx = {}, cy = {}, width = 32, height = 24 }}\n",
        k.fx, k.fy, k.cx, k.cy
    );
    type Build<'a> = &'a dyn Fn(&Path);
    type Break = fn(&Path);
    /// Case name, format, builder, extra registry lines, breakage, what the message names.
    type Case<'a> = (&'a str, &'a str, Build<'a>, String, Break, &'a [&'a str]);
    let cases: Vec<Case> = vec![
        (
            "tum-nan-groundtruth",
            "tum",
            &tum,
            intrinsics.clone(),
            |d| {
                let t = std::fs::read_to_string(d.join("groundtruth.txt")).unwrap();
                let mut lines: Vec<String> = t.lines().map(str::to_string).collect();
                lines[1] = "11.0000 nan 0 0 0 0 0 1".into();
                std::fs::write(d.join("groundtruth.txt"), lines.join("\n")).unwrap();
            },
            &["groundtruth.txt:2"],
        ),
        (
            "tum-malformed-rgb-list",
            "tum",
            &tum,
            intrinsics.clone(),
            |d| {
                std::fs::write(d.join("rgb.txt"), "10.000000 rgb/10.000000.png\n11.0 \n").unwrap();
            },
            &["rgb.txt:2"],
        ),
        (
            "tum-listed-file-outside",
            "tum",
            &tum,
            intrinsics.clone(),
            |d| {
                std::fs::copy(d.join("rgb/10.000000.png"), d.join("../outside.png")).unwrap();
                std::fs::write(d.join("rgb.txt"), "10.000000 ../outside.png\n").unwrap();
            },
            &["outside.png", "outside its allowed root"],
        ),
        (
            "scannet-missing-intrinsic",
            "scannet",
            &scannet,
            String::new(),
            |d| {
                std::fs::remove_dir_all(d.join("intrinsic")).unwrap();
            },
            &["intrinsic"],
        ),
        (
            "seven-scenes-missing-depth",
            "seven-scenes",
            &seven,
            intrinsics.clone(),
            |d| {
                std::fs::remove_file(d.join("seq-01/frame-000001.depth.png")).unwrap();
            },
            &["frame-000001"],
        ),
        (
            "seven-scenes-missing-pose",
            "seven-scenes",
            &seven,
            intrinsics.clone(),
            |d| {
                std::fs::remove_file(d.join("seq-01/frame-000002.pose.txt")).unwrap();
            },
            &["frame-000002.pose.txt"],
        ),
        (
            "scannetpp-malformed-json",
            "scannetpp-iphone",
            &scannetpp,
            String::new(),
            |d| {
                let p = d.join("iphone/pose_intrinsic_imu.json");
                let t = std::fs::read_to_string(&p).unwrap();
                std::fs::write(
                    &p,
                    t.replacen("\"aligned_pose\": [", "\"aligned_pose\": [,", 1),
                )
                .unwrap();
            },
            &["pose_intrinsic_imu.json", "line 2"],
        ),
        (
            "truncated-16-bit-depth",
            "tum",
            &tum,
            intrinsics.clone(),
            |d| {
                let p = d.join("depth/11.000000.png");
                let b = std::fs::read(&p).unwrap();
                std::fs::write(&p, &b[..b.len() / 2]).unwrap();
            },
            &["11.000000.png"],
        ),
    ];
    for (case, format, build, extra, breakage, named) in cases {
        let data = root.join(case).join("data");
        build(&data);
        breakage(&data);
        let reg = root.join(case).join("datasets.toml");
        std::fs::write(
            &reg,
            format!(
                "[datasets.bad]\nformat = \"{format}\"\nroot = \"{}\"\n{extra}",
                data.display()
            ),
        )
        .unwrap();
        let out = root.join(case).join("out");
        let runs = [
            bench(&[
                "--datasets",
                reg.to_str().unwrap(),
                "datasets",
                "check",
                "bad",
            ]),
            bench(&[
                "--datasets",
                reg.to_str().unwrap(),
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
        ];
        for o in &runs {
            let msg = text(o);
            assert!(!o.status.success(), "{case}: {msg}");
            assert!(o.status.code().is_some_and(|c| c != 101), "{case}: {msg}");
            for n in named {
                assert!(
                    msg.contains(n),
                    "{case}: the message does not name {n:?}: {msg}"
                );
            }
        }
        assert!(
            files_under(&out).is_empty(),
            "{case}: {:?}",
            files_under(&out)
        );
    }
    // A truncated checkpoint, named by the method that reads it.
    let data = root.join("ckpt").join("data");
    tum(&data);
    let ckpt = root.join("ckpt").join("model");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("config.json"), "{\"model\": {\"kind\": ").unwrap();
    let reg = root.join("ckpt").join("datasets.toml");
    std::fs::write(
        &reg,
        format!(
            "[datasets.ok]\nformat = \"tum\"\nroot = \"{}\"\n{intrinsics}",
            data.display()
        ),
    )
    .unwrap();
    let out = root.join("ckpt").join("out");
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
    // The registry itself: a TOML syntax error and an unset variable.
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
        let reg = root.join(case).join("datasets.toml");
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

/// `bench run` SIGKILLed at five points and rerun after each ends with the bytes of an
/// uninterrupted run: the pair list and every method's estimates (the timings CSV,
/// which records each attempt, excepted).
#[test]
fn bench_run_killed_five_times_ends_with_the_bytes_of_one_run() {
    let registry = checkout_registry();
    let dir = tempfile::tempdir().unwrap();
    let run = |out: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_bench"));
        c.args([
            "--datasets",
            &registry,
            "run",
            "--dataset",
            "iclnuim_livingroom1_clean_211",
            "--setting",
            "20",
            "--protocol",
            "all",
            "--every",
            "15",
            "--methods",
            "icp,identity",
            "--out",
        ])
        .arg(out);
        c
    };
    let whole = dir.path().join("whole");
    let t0 = std::time::Instant::now();
    let o = run(&whole).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let wall = t0.elapsed();
    let killed_dir = dir.path().join("killed");
    // Estimates on disk so far: each run is killed once it has added one, after a delay
    // of a few estimates' time, so that the kills interrupt different stages of the run.
    let estimates = |out: &Path| -> usize {
        ["icp", "identity"]
            .iter()
            .map(|m| {
                std::fs::read_to_string(out.join(format!("all-20-every-15/runs/{m}.jsonl")))
                    .map(|t| t.lines().count())
                    .unwrap_or(0)
            })
            .sum()
    };
    let per_estimate = wall / estimates(&whole).max(1) as u32;
    let mut kills = 0;
    for delay in [0.0, 1.5, 0.5, 2.5, 1.0] {
        let start = estimates(&killed_dir);
        let killed = rgbd::cli::kill_when(
            run(&killed_dir),
            || estimates(&killed_dir) > start,
            per_estimate.mul_f64(delay),
        );
        kills += usize::from(killed.unwrap());
    }
    assert!(
        kills >= 4,
        "only {kills} of 5 runs were still running when killed"
    );
    let o = run(&killed_dir).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let kept = |root: &Path| -> std::collections::BTreeMap<std::path::PathBuf, Vec<u8>> {
        files_under(root)
            .into_iter()
            .filter(|p| !p.to_string_lossy().ends_with(".timings.csv"))
            .map(|p| {
                (
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect()
    };
    let (a, b) = (kept(&whole), kept(&killed_dir));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(a.len() >= 5, "{:?}", a.keys());
    for (k, v) in &a {
        assert!(b[k] == *v, "{} differs after the kills", k.display());
    }
}

#[test]
fn a_jobs_own_bench_json_runs_it_again_and_refuses_flags_beside_it() {
    let registry = checkout_registry();
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let o = bench(&[
        "--datasets",
        &registry,
        "--dataset",
        "iclnuim_livingroom1_clean_211",
        "--setting",
        "20",
        "--protocol",
        "all",
        "--every",
        "60",
        "--split",
        "all",
        "--methods",
        "identity",
        "--out",
        &a.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // The same job into another folder, from the first one's configuration.
    let b = dir.path().join("b");
    let own = a.join("bench.json");
    let mut config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&own).unwrap()).unwrap();
    assert_eq!(config["methods"][0], "identity");
    let o = bench(&[
        "--datasets",
        &registry,
        "--config",
        &own.display().to_string(),
        "--out",
        &b.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["pairs.json", "errors.csv", "summary.json", "table_all.md"] {
        assert_eq!(
            std::fs::read(a.join("all-20-every-60").join(f)).unwrap(),
            std::fs::read(b.join("all-20-every-60").join(f)).unwrap(),
            "{f}"
        );
    }
    // A flag beside --config, and a misspelt field in the file, are refused by name.
    let file = dir.path().join("job.json");
    let path = file.display().to_string();
    let c = dir.path().join("c").display().to_string();
    let o = bench(&[
        "--datasets",
        &registry,
        "--config",
        &path,
        "--methods",
        "icp",
        "--out",
        &c,
    ]);
    assert!(
        !o.status.success() && text(&o).contains("--methods"),
        "{}",
        text(&o)
    );
    config["methodz"] = config["methods"].clone();
    std::fs::write(&file, config.to_string()).unwrap();
    let o = bench(&["--datasets", &registry, "--config", &path, "--out", &c]);
    assert!(
        !o.status.success() && text(&o).contains("methodz"),
        "{}",
        text(&o)
    );
}
