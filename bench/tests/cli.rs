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
    std::fs::write(
        data.join("intrinsics.txt"),
        format!("{} {} {} {} 32 24 1000\n", k.fx, k.fy, k.cx, k.cy),
    )
    .unwrap();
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
