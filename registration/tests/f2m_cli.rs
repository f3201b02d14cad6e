//! `f2m optimize-poses` as a user runs it, on three ICL-NUIM keyframes from
//! `../shared/data` (through the checkout's registry), with tiny iteration counts.

use std::path::Path;
use std::process::Output;

mod common;
use common::{f2m, text};

fn registry() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets.toml")
        .display()
        .to_string()
}

const SMALL: [&str; 14] = [
    "--frames",
    "41",
    "--keyframe-every",
    "20",
    "--rays",
    "128",
    "--tracking-iters",
    "4",
    "--mapping-iters",
    "4",
    "--first-mapping-iters",
    "8",
    "--log2-table",
    "14",
];

/// `f2m --datasets CHECKOUT optimize-poses` on the ICL sample with `init`, tiny settings.
fn optimize_icl(init: &str, out: &Path) -> Output {
    let registry = registry();
    let mut args = vec![
        "--datasets",
        registry.as_str(),
        "optimize-poses",
        "--dataset",
        "iclnuim_livingroom1_clean_211",
        "--init",
        init,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(SMALL);
    f2m(&args)
}

#[test]
fn optimize_poses_writes_a_tum_trajectory_a_table_and_a_record() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("poses.txt");
    let o = optimize_icl("icp", &out);
    assert!(o.status.success(), "{}", text(&o));
    let trajectory = rgbd::formats::tum::read_trajectory(&out).expect("a TUM trajectory");
    assert_eq!(trajectory.len(), 3, "keyframes 0, 20, 40");
    let report = std::fs::read_to_string(out.with_extension("md")).unwrap();
    assert!(
        report.contains("| frame-to-frame ICP, chained |"),
        "{report}"
    );
    assert!(report.contains("| frame-to-model (refined) |"), "{report}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
            .unwrap();
    assert_eq!(record["keyframe_indices"], serde_json::json!([0, 20, 40]));
    assert_eq!(
        record["refinement"]["keyframes"].as_array().unwrap().len(),
        2
    );
    assert!(record["errors"]["refined"]["rre_deg"].is_array());
    // ICL's entry declares no auto-exposure: none is modelled.
    assert_eq!(record["config"]["exposure"], serde_json::json!(false));
    assert_eq!(record["refine"]["init"], serde_json::json!("icp"));
    assert_eq!(record["refine"]["field"], record["config"]);
    // The record runs the same job again, to the same poses.
    let again = dir.path().join("again.txt");
    let registry = registry();
    let o = f2m(&[
        "--datasets",
        registry.as_str(),
        "optimize-poses",
        "--config",
        out.with_extension("json").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(&out).unwrap(),
        "the rerun from the record gives the same trajectory"
    );
    // A job flag beside --config is refused, naming both.
    let o = f2m(&[
        "--datasets",
        registry.as_str(),
        "optimize-poses",
        "--config",
        out.with_extension("json").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
        "--seed",
        "3",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("--config") && text(&o).contains("--seed"),
        "{}",
        text(&o)
    );
}

#[test]
fn a_missing_initial_trajectory_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("poses.txt");
    let o = optimize_icl("/nonexistent/trajectory.txt", &out);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("/nonexistent/trajectory.txt"),
        "{}",
        text(&o)
    );
    assert!(!out.exists(), "no output on failure");
}

/// `--settings co-slam` starts from Co-SLAM's rules and the ablation flags override
/// single settings; the record holds what ran and how the colour was registered.
#[test]
fn settings_and_ablation_flags_reach_the_record() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("poses.txt");
    let registry = registry();
    let mut args = vec![
        "--datasets",
        registry.as_str(),
        "optimize-poses",
        "--dataset",
        "iclnuim_livingroom1_clean_211",
        "--init",
        "identity",
        "--out",
        out.to_str().unwrap(),
        "--settings",
        "co-slam",
        "--exposure",
        "true",
        "--tracking-lr-start",
        "3",
        "--tracking-min-depth-agreement",
        "0.25",
    ];
    args.extend(SMALL);
    let o = f2m(&args);
    assert!(o.status.success(), "{}", text(&o));
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
            .unwrap();
    let config = &record["config"];
    // Overridden by the flags.
    assert_eq!(config["exposure"], serde_json::json!(true));
    assert_eq!(config["tracking_lr_start_factor"], serde_json::json!(3.0));
    assert_eq!(
        config["tracking_min_depth_agreement"],
        serde_json::json!(0.25)
    );
    // From `co-slam`, where the library default differs.
    assert_eq!(config["tracking_fixed_samples"], serde_json::json!(false));
    assert_eq!(config["tracking_lr_end_factor"], serde_json::json!(1.0));
    assert_eq!(config["mapping_pose_every"], serde_json::json!(1));
    assert_eq!(config["color_mask"]["edge_px"], serde_json::json!(0));
    assert_eq!(record["color_registration"], serde_json::json!("SameSize"));
    let report = std::fs::read_to_string(out.with_extension("md")).unwrap();
    assert!(report.contains("Command: `"), "{report}");
    assert!(report.contains("--settings co-slam"), "{report}");
}

#[test]
fn train_values_that_cannot_be_right_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ckpt");
    let registry = registry();
    for (flag, value) in [
        ("--rays", "0"),
        ("--subsequences", "0"),
        ("--subsequence-frames", "1"),
        ("--keyframe-every", "0"),
        ("--batch-keyframes", "1"),
        ("--steps-per-batch", "0"),
        ("--stop-after", "0"),
        ("--log2-table", "0"),
        ("--log2-table", "40"),
        ("--epochs", "0"),
        ("--lr", "0"),
        ("--lr", "nan"),
        ("--lr", "-1e-4"),
        ("--lr-decay", "inf"),
    ] {
        let arg = format!("{flag}={value}");
        let o = f2m(&[
            "--datasets",
            &registry,
            "train",
            "--stage",
            "f2m",
            "--dataset",
            "iclnuim_livingroom1_clean_211",
            "--out",
            out.to_str().unwrap(),
            &arg,
        ]);
        // clap's usage error (2) naming the flag: never a run that does nothing, and never
        // a panic (101).
        assert_eq!(o.status.code(), Some(2), "{arg}: {}", text(&o));
        assert!(text(&o).contains(flag), "{arg}: {}", text(&o));
    }
    assert!(!out.exists(), "nothing was written");
}

#[test]
fn field_settings_that_cannot_be_right_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("traj.txt");
    let registry = registry();
    // Refused when the command line is parsed (the field's own check of its
    // configuration is tested in `field`).
    for (flag, value) in [
        ("--far-m", "-1"),
        ("--far-m", "nan"),
        ("--rgb-weight", "-1"),
        ("--tracking-min-depth-agreement", "1.5"),
        ("--log2-table", "0"),
        ("--noise-deg", "nan"),
        ("--noise-cm", "-5"),
    ] {
        let arg = format!("{flag}={value}");
        let o = f2m(&[
            "--datasets",
            registry.as_str(),
            "optimize-poses",
            "--dataset",
            "iclnuim_livingroom1_clean_211",
            "--out",
            out.to_str().unwrap(),
            &arg,
        ]);
        assert_eq!(o.status.code(), Some(2), "{arg}: {}", text(&o));
        assert!(text(&o).contains(flag), "{arg}: {}", text(&o));
    }
    assert!(!out.exists(), "nothing was written");
}
