//! `f2m train --stage f2m|f2f` as a user runs it, on tiny synthetic sequences in the
//! simple layout (128x96 room frames), with tiny field and model settings: ground truth
//! is never read, runs resume to the same weights, the frame-to-frame variant and the
//! ablation switches run through the same code, and bad input gives a recorded outcome.

use std::path::{Path, PathBuf};
use std::process::Output;

use rgbd::image::{write_color, write_depth_png};
use rgbd::synthetic::room_frame;
use rgbd::{Intrinsics, Pose};

mod common;
use common::{f2m, text};

/// How a sequence's `poses.txt` is written.
#[derive(Clone, Copy, PartialEq)]
enum Poses {
    True,
    Scrambled,
    Absent,
}

/// A simple-layout sequence of `n` room frames 4 deg apart; `no_depth` frames have
/// their depth zeroed.
fn write_sequence(root: &Path, n: usize, poses: Poses, no_depth: &[usize]) {
    let k = Intrinsics::PRIMESENSE_640X480.resized(128, 96);
    let mut text = String::new();
    for i in 0..n {
        let mut f = room_frame(i, &k, 4.0);
        if no_depth.contains(&i) {
            f.depth.data.iter_mut().for_each(|d| *d = 0.0);
        }
        write_color(&root.join(format!("color/{i:06}.png")), &f.color).unwrap();
        write_depth_png(&root.join(format!("depth/{i:06}.png")), &f.depth, 1000.0).unwrap();
        let pose = match poses {
            Poses::Scrambled => rgbd::synthetic::room_pose(7 * i + 3, 23.0),
            _ => f.world_from_camera.unwrap(),
        };
        let row: Vec<String> = pose
            .row_major()
            .iter()
            .map(|v| format!("{v:.12}"))
            .collect();
        text.push_str(&format!("{i:06} {}\n", row.join(" ")));
    }
    if poses != Poses::Absent {
        std::fs::write(root.join("poses.txt"), text).unwrap();
    }
    rgbd::formats::simple::write_intrinsics(root, &k, 1000.0).unwrap();
}

/// A registry with one dataset `seq` over `root`.
fn registry(dir: &Path, root: &Path) -> PathBuf {
    let path = dir.join("datasets.toml");
    std::fs::write(
        &path,
        format!(
            "[datasets.seq]\nformat = \"simple\"\nroot = \"{}\"\n",
            root.display()
        ),
    )
    .unwrap();
    path
}

/// Two subsequences of 4 keyframes (frames 0-3, 4-7), batches of 3 keyframes: F steps
/// after keyframe 2 and on the rest (2, 3), twice per subsequence.
const TINY: [&str; 20] = [
    "--model",
    "compact",
    "--subsequence-frames",
    "4",
    "--keyframe-every",
    "1",
    "--batch-keyframes",
    "3",
    "--rays",
    "128",
    "--tracking-iters",
    "3",
    "--mapping-iters",
    "4",
    "--first-mapping-iters",
    "30",
    "--log2-table",
    "12",
    "--lr",
    "1e-3",
];

/// `f2m train` with [`TINY`], whose values `extra` overrides (`--flag value` pairs or
/// bare switches).
fn train(registry: &Path, stage: &str, out: &Path, extra: &[&str]) -> Output {
    train_on(registry, "seq", stage, out, extra)
}

/// [`train`] on dataset `dataset` of `registry`.
fn train_on(registry: &Path, dataset: &str, stage: &str, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "--datasets",
        registry.to_str().unwrap(),
        "train",
        "--stage",
        stage,
        "--dataset",
        dataset,
        "--out",
        out.to_str().unwrap(),
    ];
    for pair in TINY.chunks(2) {
        let value = extra
            .iter()
            .position(|a| *a == pair[0])
            .map_or(pair[1], |i| extra[i + 1]);
        args.extend([pair[0], value]);
    }
    let mut i = 0;
    while i < extra.len() {
        let overridden = TINY.iter().step_by(2).any(|f| *f == extra[i]);
        let takes_value = extra.get(i + 1).is_some_and(|v| !v.starts_with("--"));
        if !overridden {
            args.push(extra[i]);
            if takes_value {
                args.push(extra[i + 1]);
            }
        }
        i += if takes_value { 2 } else { 1 };
    }
    f2m(&args)
}

fn bytes(path: PathBuf) -> Vec<u8> {
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn json(path: PathBuf) -> serde_json::Value {
    serde_json::from_slice(&bytes(path)).unwrap()
}

/// The poses a subsequence record holds, by kind.
fn recorded(out: &Path, index: usize, kind: &str) -> Vec<Pose> {
    let r = json(out.join(format!("subsequences/{index:04}.json")));
    serde_json::from_value(r[kind].clone()).unwrap()
}

#[test]
fn frame_to_model_never_reads_ground_truth_and_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let setup = |name: &str, poses: Poses| {
        let root = dir.path().join(name);
        write_sequence(&root.join("data"), 8, poses, &[]);
        (registry(&root, &root.join("data")), root.join("ckpt"))
    };
    // True poses, stopped after one subsequence and rerun.
    let (reg, out) = setup("true", Poses::True);
    let o = train(&reg, "f2m", &out, &["--stop-after", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        json(out.join("last/state.json"))["subsequences_completed"],
        1
    );
    assert!(!out.join("subsequences/0001.json").exists());
    let o = train(&reg, "f2m", &out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("1 done before"), "{}", text(&o));
    for f in [
        "config.json",
        "provenance.json",
        "steps.csv",
        "last/model.safetensors",
        "last/optimizer.safetensors",
        "last/state.json",
        "subsequences/0000.json",
        "subsequences/0001.json",
        "pose_quality.csv",
        "report.md",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let steps = std::fs::read_to_string(out.join("steps.csv")).unwrap();
    assert_eq!(
        steps.lines().count(),
        1 + 4,
        "two steps per subsequence: {steps}"
    );
    let state = json(out.join("last/state.json"));
    assert_eq!(state["subsequences_completed"], 2);
    assert_eq!(state["finished"], true);
    let provenance = json(out.join("provenance.json"));
    assert_eq!(provenance["stage"], "f2m");
    assert_eq!(provenance["config_sha256"].as_str().unwrap().len(), 64);
    // The field moved the poses: tracked and mapped differ from F's untracked chain.
    let (untracked, mapped) = (recorded(&out, 0, "untracked"), recorded(&out, 0, "mapped"));
    assert_eq!(untracked.len(), 4);
    assert_ne!(untracked[1..], mapped[1..]);
    let quality = std::fs::read_to_string(out.join("pose_quality.csv")).unwrap();
    assert!(quality.contains("all,mapped,all,12,"), "{quality}");
    // Scrambled poses, uninterrupted: the same weights, steps and poses as the resumed
    // run with the true ones (ground truth only reaches the report, and a resumed run,
    // whose last two steps used the saved Adam state, ends where an uninterrupted one
    // does; the Adam file itself is not byte-stable, its records come in hash order).
    let (scrambled_reg, scrambled) = setup("scrambled", Poses::Scrambled);
    let o = train(&scrambled_reg, "f2m", &scrambled, &[]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["last/model.safetensors", "steps.csv"] {
        assert!(
            bytes(out.join(f)) == bytes(scrambled.join(f)),
            "{f} differs"
        );
    }
    for i in 0..2 {
        for kind in ["untracked", "tracked", "mapped"] {
            assert_eq!(
                recorded(&out, i, kind),
                recorded(&scrambled, i, kind),
                "{kind}"
            );
        }
    }
    assert_ne!(
        std::fs::read_to_string(scrambled.join("pose_quality.csv")).unwrap(),
        quality,
        "the report does compare with the (scrambled) ground truth"
    );
    // No poses file at all: the same first subsequence, and no pose quality.
    let (absent_reg, absent) = setup("absent", Poses::Absent);
    let o = train(&absent_reg, "f2m", &absent, &["--subsequences", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(recorded(&out, 0, "mapped"), recorded(&absent, 0, "mapped"));
    let report = std::fs::read_to_string(absent.join("report.md")).unwrap();
    assert!(report.contains("No ground truth"), "{report}");
    // Another configuration in the folder is refused, naming what differs.
    let o = train(&reg, "f2m", &out, &["--steps-per-batch", "2"]);
    assert!(
        !o.status.success()
            && text(&o).contains("another configuration")
            && text(&o).contains("unsupervised.steps_per_batch: saved 1, now 2"),
        "{}",
        text(&o)
    );
    // The checkpoint registers like a warm-up one.
    let o = f2m(&[
        "--datasets",
        reg.to_str().unwrap(),
        "register",
        "--checkpoint",
        out.to_str().unwrap(),
        "--dataset",
        "seq",
        "--ref",
        "000000",
        "--src",
        "000001",
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn frame_to_frame_and_the_ablations_share_the_loop_and_bad_input_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    // Frame 5 has no depth: the second subsequence is skipped, with its reason.
    write_sequence(&dir.path().join("data"), 9, Poses::True, &[5]);
    let reg = registry(dir.path(), &dir.path().join("data"));
    let f2f = dir.path().join("f2f");
    let o = train(&reg, "f2f", &f2f, &["--loss", "circle"]);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(
        log.contains("frames 8..9 (1 frames) are shorter than one subsequence"),
        "{log}"
    );
    let skipped = json(f2f.join("subsequences/0001.json"));
    let why = skipped["skipped"].as_str().unwrap();
    assert!(
        why.contains("000005") && why.contains("valid depth"),
        "{why}"
    );
    assert!(skipped["steps"].as_array().unwrap().is_empty());
    let report = std::fs::read_to_string(f2f.join("report.md")).unwrap();
    assert!(
        report.contains("1 trained, 1 skipped") && report.contains("skipped: keyframe 000005"),
        "{report}"
    );
    // Frame-to-frame: no field, the chained poses are the ones trained on.
    let first = json(f2f.join("subsequences/0000.json"));
    assert_eq!(first["stage"], "f2f");
    assert!(first["field"].as_array().unwrap().is_empty());
    assert_eq!(first["untracked"], first["mapped"]);
    assert_eq!(first["steps"].as_array().unwrap().len(), 2);
    assert_eq!(first["steps"][0]["corr"], 0.0, "--loss circle");
    let quality = std::fs::read_to_string(f2f.join("pose_quality.csv")).unwrap();
    assert!(quality.contains("all,chained,all,6,"), "{quality}");
    let config = json(f2f.join("config.json"));
    assert_eq!(config["unsupervised"]["loss"], "circle");
    // Without pose optimisation: nothing is tracked, mapping still moves the poses.
    let no_track = dir.path().join("no-track");
    let o = train(
        &reg,
        "f2m",
        &no_track,
        &["--no-pose-optimisation", "--subsequences", "1"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let r = json(no_track.join("subsequences/0000.json"));
    assert_eq!(r["untracked"], r["tracked"]);
    assert_ne!(r["tracked"], r["mapped"]);
    assert_eq!(r["field"][0]["tracking_start"], "not tracked");
    assert_eq!(
        json(no_track.join("config.json"))["unsupervised"]["pose_optimisation"],
        false
    );
    // F driven to non-finite weights by its first step: the next registration fails,
    // the subsequence is skipped with the reason and its step is not kept.
    let diverged = dir.path().join("diverged");
    let o = train(
        &reg,
        "f2f",
        &diverged,
        &["--lr", "1e30", "--subsequences", "1"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let r = json(diverged.join("subsequences/0000.json"));
    let why = r["skipped"].as_str().unwrap();
    assert!(why.contains("registration of keyframe 3"), "{why}");
    assert!(r["steps"].as_array().unwrap().is_empty());
    assert_eq!(json(diverged.join("last/state.json"))["steps"], 0);
    // The same from a checkpoint: the start is kept as a copy of its own, not a view
    // of the model that stepped (steps write in place), so the weights saved are the
    // start's, bit for bit.
    let diverged_init = dir.path().join("diverged-init");
    let start = f2f.to_str().unwrap();
    let o = train(
        &reg,
        "f2f",
        &diverged_init,
        &[
            "--lr",
            "1e30",
            "--subsequences",
            "1",
            "--init-checkpoint",
            start,
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let r = json(diverged_init.join("subsequences/0000.json"));
    assert!(r["skipped"].is_string(), "{r}");
    assert_eq!(
        bytes(diverged_init.join("last/model.safetensors")),
        bytes(f2f.join("last/model.safetensors"))
    );
    // A checkpoint of another model is refused by name as a start.
    let o = train(
        &reg,
        "f2m",
        &dir.path().join("paper"),
        &[
            "--init-checkpoint",
            f2f.to_str().unwrap(),
            "--model",
            "paper",
        ],
    );
    assert!(
        !o.status.success() && text(&o).contains(f2f.to_str().unwrap()),
        "{}",
        text(&o)
    );
    // A sequence shorter than one subsequence: a clear error, no checkpoint weights.
    let o = train(
        &reg,
        "f2f",
        &dir.path().join("long"),
        &["--subsequence-frames", "400"],
    );
    assert!(
        !o.status.success() && text(&o).contains("shorter than one subsequence"),
        "{}",
        text(&o)
    );
}

#[test]
fn keyframes_that_fail_the_gate_are_tracked_again_from_the_fpfh_recovery() {
    // ICL-NUIM (../shared/data), keyframes 0, 20, 40, 60: F untrained registers them
    // far off, and three tracking iterations from its poses do not pass the
    // depth-agreement gate, so without a recovery keyframes are skipped (the fixture
    // where the recovery shows); FPFH registers this room well.
    let registry = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets.toml");
    let dataset = "iclnuim_livingroom1_clean_211";
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, recovery: &str| {
        let out = dir.path().join(name);
        let o = train_on(
            &registry,
            dataset,
            "f2m",
            &out,
            &[
                "--recovery",
                recovery,
                "--subsequence-frames",
                "61",
                "--keyframe-every",
                "20",
                "--subsequences",
                "1",
            ],
        );
        assert!(o.status.success(), "{}", text(&o));
        assert_eq!(
            json(out.join("config.json"))["unsupervised"]["recovery"],
            recovery
        );
        let r = json(out.join("subsequences/0000.json"));
        let keyframes = r["field"].as_array().unwrap().clone();
        assert_eq!(keyframes.len(), 3, "every keyframe after the anchor");
        (out, keyframes)
    };
    // Per keyframe: where tracking started, the gate's figure, why it was skipped.
    let brief = |ks: &[serde_json::Value]| -> Vec<String> {
        ks.iter()
            .map(|k| {
                format!(
                    "{} from {} agreement {} skipped {}",
                    k["index"], k["tracking_start"], k["tracking_depth_agreement"], k["skipped"]
                )
            })
            .collect()
    };
    let (none_out, without) = run("none", "none");
    let failed: Vec<usize> = (0..without.len())
        .filter(|&k| without[k]["skipped"].is_string())
        .collect();
    assert!(
        !failed.is_empty(),
        "no keyframe failed the gate: {:?}",
        brief(&without)
    );
    let report = std::fs::read_to_string(none_out.join("report.md")).unwrap();
    let row = format!("| {} / 0 / {} |", 3 - failed.len(), failed.len());
    assert!(report.contains(&row), "{row} not in\n{report}");
    if failed.len() == 3 {
        assert!(report.contains("no step: no keyframe pair"), "{report}");
    }
    let (out, with) = run("fpfh", "fpfh");
    let recovered: Vec<usize> = (0..with.len())
        .filter(|&k| with[k]["tracking_start"] == "fpfh recovery" && with[k]["skipped"].is_null())
        .collect();
    assert!(
        !recovered.is_empty(),
        "no keyframe was kept from the fpfh recovery: {:?} (without: {:?})",
        brief(&with),
        brief(&without)
    );
    // The recovery is asked only for keyframes that fail: up to the first failure the
    // runs are the same.
    assert!(recovered[0] >= failed[0]);
    for k in 0..failed[0] {
        assert_eq!(with[k]["tracked"], without[k]["tracked"], "keyframe {k}");
        assert_eq!(with[k]["tracking_start"], without[k]["tracking_start"]);
    }
    // The report counts them.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let skipped = with.iter().filter(|k| k["skipped"].is_string()).count();
    let row = format!(
        "| {} / {} / {skipped} |",
        3 - skipped - recovered.len(),
        recovered.len()
    );
    assert!(report.contains(&row), "{row} not in\n{report}");
}
