//! The `bench` binary as a user runs it.

mod common;
use common::{bench, checkout_registry, files_under, text};

use std::path::Path;
use std::process::{Command, Output};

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
