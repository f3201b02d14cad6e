//! The registration model and its warm-up trainer: determinism, an overfitting run on
//! two pairs of the analytic room, and `f2m train` / `f2m register` / `f2m serve` end to
//! end on a tiny Sim-RGBD-style dataset written to a temporary folder.

use std::path::Path;

use registration::model::input::ModelInput;
use registration::model::{ModelConfig, RegistrationModel};
use registration::train::objective::{ObjectiveConfig, PairTargets, objective};
use rgbd::image::{write_color, write_depth_png};
use rgbd::synthetic::room_frame;
use rgbd::{FramePair, Intrinsics};
use tch::Device;

mod common;
use common::{f2m, text};

fn tiny_intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 28.0,
        fy: 28.0,
        cx: 15.5,
        cy: 15.5,
        width: 32,
        height: 32,
    }
}

fn tiny_model() -> ModelConfig {
    ModelConfig {
        image_size: 32,
        voxel_m: 0.1,
        ..ModelConfig::compact()
    }
}

fn features(model: &RegistrationModel, input: &ModelInput) -> Vec<f32> {
    field::tensor::to_host(&model.describe(input))
}

#[test]
fn the_model_gives_unit_descriptors_determined_by_its_seed() {
    let k = tiny_intrinsics();
    let (a, b) = (room_frame(0, &k, 4.0), room_frame(1, &k, 4.0));
    let config = tiny_model();
    let input = ModelInput::new(&[&a, &b], &config).unwrap();
    let device = Device::Cpu;
    let f = features(&RegistrationModel::new(&config, device), &input);
    assert_eq!(f.len(), 2 * 32 * 32 * 32);
    for row in f.chunks(32) {
        let n: f32 = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-4, "descriptor norm {n}");
    }
    assert_eq!(
        f,
        features(&RegistrationModel::new(&config, device), &input)
    );
    let other = ModelConfig { seed: 1, ..config };
    assert_ne!(f, features(&RegistrationModel::new(&other, device), &input));
    // A frame of another size is an error naming the view, not a panic.
    let big = room_frame(0, &Intrinsics::PRIMESENSE_640X480.resized(64, 48), 4.0);
    let err = ModelInput::new(&[&a, &big], &config)
        .unwrap_err()
        .to_string();
    assert!(err.contains("view 1") && err.contains("64x48"), "{err}");
}

/// Two pairs, the same batch every step: the correspondence loss (ground-truth
/// residuals of the model's own matches) falls by more than an order of magnitude and
/// the circle loss approaches its floor (all weights zero: ln(1 + m^2) / gamma per
/// anchor, from the published form's constant terms).
#[test]
fn warmup_overfits_two_pairs() {
    let k = tiny_intrinsics();
    let pairs: Vec<FramePair> = [(0, 1), (4, 5)]
        .iter()
        .map(|&(r, s)| FramePair::new(room_frame(r, &k, 4.0), room_frame(s, &k, 4.0)))
        .collect();
    let config = tiny_model();
    let frames: Vec<&rgbd::RgbdFrame> = pairs
        .iter()
        .flat_map(|p| [&p.src_frame, &p.ref_frame])
        .collect();
    let input = ModelInput::new(&frames, &config).unwrap();
    let objective_config = ObjectiveConfig {
        circle_points: 64,
        top_k: 64,
        tau_m: 0.1,
        circle: registration::losses::CircleConfig {
            r_pos_m: 0.1,
            r_safe_m: 0.25,
            ..Default::default()
        },
        ..ObjectiveConfig::default()
    };
    let targets: Vec<PairTargets> = pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            PairTargets::new(
                &input,
                2 * i,
                2 * i + 1,
                &p.gt_ref_from_src.unwrap(),
                &objective_config,
                i as u64,
            )
        })
        .collect();
    let m = targets
        .iter()
        .map(PairTargets::correspondences)
        .min()
        .unwrap();
    assert!(m >= 32, "{m} correspondences");
    let mut model = RegistrationModel::new(&config, Device::Cpu);
    let mut optimizer =
        registration::train::optimizer::Optimizer::new(&registration::train::TrainConfig {
            weight_decay: 0.0,
            ..registration::train::TrainConfig::warmup("two-pairs")
        });
    let mut history = Vec::new();
    for _ in 0..60 {
        let f = model.forward(&input);
        let (surrogate, loss) = objective(&f, 32, &targets, &objective_config);
        history.push(loss);
        optimizer.step(3e-3, &mut model, &surrogate);
    }
    let (first, last) = (history[0], history[history.len() - 1]);
    let best_corr = history.iter().map(|l| l.corr).fold(f64::INFINITY, f64::min);
    assert!(
        best_corr < first.corr / 10.0,
        "correspondence loss {} -> best {best_corr}",
        first.corr
    );
    // The floor of each anchor's term with m entries per side.
    let floor = (1.0 + (m * m) as f64).ln() / 24.0;
    assert!(
        last.circle - floor < (first.circle - floor) / 3.0,
        "circle loss {} -> {} (floor about {floor})",
        first.circle,
        last.circle
    );
}

fn write_scene(root: &Path, first: usize) {
    let k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
    let mut poses = String::new();
    for i in 0..4 {
        let f = room_frame(first + i, &k, 4.0);
        write_color(&root.join(format!("color/{i:06}.png")), &f.color).unwrap();
        write_depth_png(&root.join(format!("depth/{i:06}.png")), &f.depth, 1000.0).unwrap();
        let row: Vec<String> = f
            .world_from_camera
            .unwrap()
            .row_major()
            .iter()
            .map(|v| format!("{v:.12}"))
            .collect();
        poses.push_str(&format!("{i:06} {}\n", row.join(" ")));
    }
    std::fs::write(root.join("poses.txt"), poses).unwrap();
    rgbd::formats::simple::write_intrinsics(root, &k, 1000.0).unwrap();
    std::fs::write(root.join("pairs.txt"), "000000 000001\n000002 000003\n").unwrap();
}

#[test]
fn f2m_train_resumes_and_its_checkpoint_registers() {
    let dir = tempfile::tempdir().unwrap();
    write_scene(&dir.path().join("scenes/a"), 0);
    write_scene(&dir.path().join("scenes/b"), 10);
    let registry = dir.path().join("datasets.toml");
    std::fs::write(
        &registry,
        format!(
            "[datasets.tiny]\nformat = \"simple\"\nroot = \"{}\"\nsplits = {{ train = [\"scenes/a\"], val = [\"scenes/b\"] }}\n",
            dir.path().display()
        ),
    )
    .unwrap();
    let ckpt = dir.path().join("ckpt");
    let train = |epochs: &str| {
        f2m(&[
            "--datasets",
            registry.to_str().unwrap(),
            "train",
            "--dataset",
            "tiny",
            "--out",
            ckpt.to_str().unwrap(),
            "--model",
            "compact",
            "--epochs",
            epochs,
            "--batch-size",
            "2",
            "--val-pairs",
            "1",
            "--lr",
            "1e-3",
        ])
    };
    let o = train("1");
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "config.json",
        "provenance.json",
        "steps.csv",
        "epochs.csv",
        "last/model.safetensors",
        "last/optimizer.safetensors",
        "last/state.json",
    ] {
        assert!(ckpt.join(f).is_file(), "{f} missing");
    }
    let o = train("2");
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("1 of 2 epochs done"), "{}", text(&o));
    let steps = std::fs::read_to_string(ckpt.join("steps.csv")).unwrap();
    let epochs: Vec<&str> = steps
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(epochs, ["1", "2"], "{steps}");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("last/state.json")).unwrap())
            .unwrap();
    assert_eq!(state["epochs_completed"], 2);
    assert_eq!(state["finished"], true);
    // Another configuration in the same folder is refused, naming it.
    let o = f2m(&[
        "--datasets",
        registry.to_str().unwrap(),
        "train",
        "--dataset",
        "tiny",
        "--out",
        ckpt.to_str().unwrap(),
        "--model",
        "compact",
        "--epochs",
        "2",
        "--lr",
        "5e-4",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("another configuration"),
        "{}",
        text(&o)
    );
    registers_with(&registry, &ckpt, &dir.path().join("ply"));
    serves_with(&ckpt, &dir.path().join("served"));
}

/// `f2m serve` with checkpoint `ckpt` answers each pair line on its own line, with the
/// very pose the checkpoint gives in process on the same files; a pair whose file is
/// missing gets an error answer and the next pair still runs; a line that is not a pair
/// line ends it with a message naming the line.
fn serves_with(ckpt: &Path, dir: &Path) {
    use rgbd::exchange::{AnswerLine, PairLine};
    use std::io::Write;
    let k = Intrinsics::PRIMESENSE_640X480.resized(64, 48);
    let pair = |a, b| {
        let p = |i| rgbd::preprocess::preprocess_urr(&room_frame(i, &k, 4.0));
        FramePair::new(p(a), p(b))
    };
    let good = PairLine::write(&dir.join("a"), "t:0:1", &pair(0, 1), 5000.0).unwrap();
    let broken = PairLine::write(&dir.join("b"), "t:2:3", &pair(2, 3), 5000.0).unwrap();
    std::fs::remove_file(&broken.src_depth).unwrap();
    let again = PairLine {
        pair_id: "t:0:1-again".into(),
        ..good.clone()
    };
    let input = [
        good.to_json(),
        broken.to_json(),
        again.to_json(),
        "not json".into(),
    ];
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_f2m"))
        .args(["serve", "--checkpoint", ckpt.to_str().unwrap()])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin
        .write_all((input.join("\n") + "\n").as_bytes())
        .unwrap();
    drop(stdin);
    let o = child.wait_with_output().unwrap();
    assert!(!o.status.success(), "the last line is not a pair line");
    assert!(
        text(&o).contains("input line 4: not a pair line"),
        "{}",
        text(&o)
    );
    let answers: Vec<AnswerLine> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(answers.len(), 3, "{}", text(&o));
    let in_process = registration::learned::load("f2m", ckpt, Device::Cpu)
        .unwrap()
        .run(&good.load().unwrap())
        .unwrap()
        .est_ref_from_src;
    // The same pose, up to the 1 ULP that serde_json's number parser may lose.
    for (answer, id) in [(&answers[0], "t:0:1"), (&answers[2], "t:0:1-again")] {
        assert_eq!(answer.pair_id, id);
        let served = rgbd::Pose::try_from(answer.est_ref_from_src.unwrap()).unwrap();
        let gap = (served.matrix() - in_process.matrix()).abs().max();
        assert!(gap < 1e-12, "{id}: {gap}");
    }
    assert_eq!(answers[1].pair_id, "t:2:3");
    let error = answers[1].error.as_deref().unwrap();
    assert!(error.contains("src_depth.png"), "{error}");
}

/// `f2m register` with checkpoint `ckpt` prints a rigid 4x4 and writes the clouds
/// under `ply`; a missing checkpoint is named.
fn registers_with(registry: &Path, ckpt: &Path, ply: &Path) {
    // Registration with the checkpoint prints a rigid 4x4 and writes the clouds.
    let o = f2m(&[
        "--datasets",
        registry.to_str().unwrap(),
        "register",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--dataset",
        "tiny",
        "--sequence",
        "scenes/b",
        "--ref",
        "000000",
        "--src",
        "000001",
        "--ply",
        ply.to_str().unwrap(),
        "--tensors",
        ply.join("pair.safetensors").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let rows: Vec<Vec<f64>> = out
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{out}");
    assert_eq!(rows[3], [0.0, 0.0, 0.0, 1.0]);
    assert!(ply.join("ref.ply").is_file() && ply.join("src_in_ref.ply").is_file());
    loads_in_pytorch(ckpt, &ply.join("pair.safetensors"));
    // A missing checkpoint is named.
    let o = f2m(&[
        "--datasets",
        registry.to_str().unwrap(),
        "register",
        "--checkpoint",
        "/nonexistent/ckpt",
        "--dataset",
        "tiny",
        "--ref",
        "000000",
        "--src",
        "000001",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("/nonexistent/ckpt"),
        "{}",
        text(&o)
    );
}

/// `registration/reference/load_checkpoint.py` loads the checkpoint's safetensors into a
/// plain PyTorch module (by name, strictly) and gets the toolkit's descriptors of the
/// pair `f2m register --tensors` wrote, within 1e-4; a checkpoint of the burn era is
/// refused with a message that says what to do.
fn loads_in_pytorch(ckpt: &Path, pair: &Path) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let venv = std::env::var_os("F2M_TORCH_VENV")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root.join("target/torch-venv"));
    let python = venv.join("bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup-torch (the PyTorch venv with safetensors)",
        python.display()
    );
    let o = std::process::Command::new(&python)
        .arg(root.join("registration/reference/load_checkpoint.py"))
        .arg(ckpt)
        .arg(pair)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("largest difference"), "{}", text(&o));
    eprintln!("{}", text(&o).trim());
    // The same folder with burn-era weights instead.
    let old = ckpt.with_file_name("burn-era");
    std::fs::create_dir_all(old.join("last")).unwrap();
    std::fs::copy(ckpt.join("config.json"), old.join("config.json")).unwrap();
    std::fs::copy(ckpt.join("last/state.json"), old.join("last/state.json")).unwrap();
    std::fs::write(old.join("last/model.bpk"), b"burnpack").unwrap();
    let err = registration::train::checkpoint::load_model(&old, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("burn era") && err.contains("retrain it with `f2m train`"),
        "{err}"
    );
}

/// `f2m train` SIGKILLed at five points and rerun after each ends with the bytes of an
/// uninterrupted run: the weights, the optimiser state, the state and the
/// configuration, and the step and epoch records without their timing columns
/// (provenance, which records when each run started, excepted).
#[test]
fn f2m_train_killed_five_times_ends_with_the_bytes_of_one_run() {
    let dir = tempfile::tempdir().unwrap();
    write_scene(&dir.path().join("scenes/a"), 0);
    write_scene(&dir.path().join("scenes/b"), 10);
    let registry = dir.path().join("datasets.toml");
    std::fs::write(
        &registry,
        format!(
            "[datasets.tiny]\nformat = \"simple\"\nroot = \"{}\"\nsplits = {{ train = [\"scenes/a\"], val = [\"scenes/b\"] }}\n",
            dir.path().display()
        ),
    )
    .unwrap();
    let train = |ckpt: &Path| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_f2m"));
        c.args([
            "--datasets",
            registry.to_str().unwrap(),
            "train",
            "--dataset",
            "tiny",
        ])
        .args(["--model", "compact", "--epochs", "4", "--batch-size", "1"])
        .args(["--val-pairs", "1", "--lr", "1e-3", "--out"])
        .arg(ckpt);
        c
    };
    let whole = dir.path().join("whole");
    let o = train(&whole).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let killed = dir.path().join("killed");
    let steps = |d: &Path| {
        std::fs::read_to_string(d.join("steps.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    // Each run is killed once it has taken an optimiser step, after a delay of under a
    // step's time, so that every kill interrupts an epoch somewhere else. The step time
    // is the uninterrupted run's own (the `seconds` column): a share of the whole wall
    // time would count start-up as steps and let later runs finish before their kill.
    let seconds: Vec<f64> = std::fs::read_to_string(whole.join("steps.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter_map(|l| l.rsplit(',').next()?.parse().ok())
        .collect();
    assert!(seconds.len() >= 8, "{} steps", seconds.len());
    let step =
        std::time::Duration::from_secs_f64(seconds.iter().sum::<f64>() / seconds.len() as f64);
    let mut kills = 0;
    for delay in [0.0, 0.6, 0.2, 0.9, 0.4] {
        let start = steps(&killed);
        kills += usize::from(
            rgbd::cli::kill_when(
                train(&killed),
                || steps(&killed) > start,
                step.mul_f64(delay),
            )
            .unwrap(),
        );
    }
    let o = train(&killed).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let mut differ = Vec::new();
    let mut compared = 0;
    let mut stack = vec![whole.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let rel = p.strip_prefix(&whole).unwrap();
            if rel == Path::new("provenance.json") {
                continue; // When and how each run was started.
            }
            let read = |p: &Path| {
                let bytes = std::fs::read(p).unwrap_or_default();
                if p.extension().is_some_and(|e| e == "csv") {
                    // The last column is the wall time of the step or epoch.
                    String::from_utf8(bytes)
                        .unwrap()
                        .lines()
                        .map(|l| l.rsplit_once(',').map_or(l, |(kept, _)| kept).to_string() + "\n")
                        .collect::<String>()
                        .into_bytes()
                } else {
                    bytes
                }
            };
            let (a, b) = (read(&p), read(&killed.join(rel)));
            compared += 1;
            if a != b {
                differ.push(rel.display().to_string());
            }
        }
    }
    differ.sort();
    assert!(compared >= 6, "{compared}");
    assert!(differ.is_empty(), "{differ:?}");
    assert!(
        kills >= 4,
        "only {kills} of 5 runs were still running when killed"
    );
}
