//! The harness on real pairs: sanity methods score what they must, failures of an
//! external method (per-pair or worker) are recorded on exactly the pairs it failed,
//! runs resume.

use std::path::Path;

use bench::eval::evaluate;
use bench::external::Invocation;
use bench::methods::MethodSpec;
use bench::metrics::Metric;
use bench::metrics::psnr3d::PsnrParams;
use bench::pairs::{PAIR_LIST_VERSION, PairList, PairListKey, PairSource, build_pair_list};
use bench::protocol::Protocol;
use bench::runner::{Status, estimates_path, read_estimates, run};
use registration::methods::Method;
use rgbd::Registry;
use rgbd::geometry::overlap::OverlapParams;

/// `run` with the default timeout and no progress.
fn run_all(
    list: &PairList,
    source: &PairSource,
    specs: &[MethodSpec],
    dir: &Path,
) -> bench::runner::RunSummary {
    run(
        list,
        source,
        specs,
        dir,
        std::time::Duration::from_secs(120),
        &|_| {},
    )
    .unwrap()
}

fn icl(protocol: Protocol) -> (PairSource, PairList) {
    let registry =
        Registry::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets.toml")).unwrap();
    let entry = registry.get("iclnuim_livingroom1_clean_211").unwrap();
    assert!(
        entry.root.is_dir(),
        "the ICL-NUIM sample is needed at {} (../shared/data)",
        entry.root.display()
    );
    let source = PairSource::open(entry, None).unwrap();
    let key = PairListKey {
        version: PAIR_LIST_VERSION,
        dataset: entry.name.clone(),
        split: None,
        protocol,
        preprocessing: "urr-128".into(),
        overlap: OverlapParams::default(),
        psnr: PsnrParams::default(),
    };
    let list = build_pair_list(&source, key, &|| {}).unwrap();
    (source, list)
}

#[test]
fn oracle_is_perfect_and_identity_scores_the_motion() {
    let (source, list) = icl(Protocol::Strided { spacing: 20 });
    assert_eq!(list.pairs.len(), 9, "UR&R strided: ceil(211/20) - 2 pairs");
    let dir = tempfile::tempdir().unwrap();
    let specs = [MethodSpec::Identity, MethodSpec::Oracle];
    run_all(&list, &source, &specs, dir.path());
    let names: Vec<String> = specs.iter().map(|s| s.name().to_string()).collect();
    let eval = evaluate(&list, &source, &names, dir.path(), &|| {}).unwrap();
    let all = &eval.splits["all"][0];
    let oracle = &all.methods[1].1;
    for m in Metric::ALL {
        assert_eq!(oracle.get(m).accuracy_pct, [100.0; 3], "{m:?}");
        assert!(oracle.get(m).mean.abs() < 1e-6);
    }
    // The identity's rotation error is the pair's rotation angle, its translation error
    // the translation norm: the motion statistics of the protocol's pairs.
    let identity = &all.methods[0].1;
    let n = list.pairs.len() as f64;
    let mean_angle = list
        .pairs
        .iter()
        .map(|p| p.gt_ref_from_src.angle_deg())
        .sum::<f64>()
        / n;
    let mean_t_cm = list
        .pairs
        .iter()
        .map(|p| 100.0 * p.gt_ref_from_src.translation().norm())
        .sum::<f64>()
        / n;
    assert!((identity.get(Metric::RotationDeg).mean - mean_angle).abs() < 1e-9);
    assert!((identity.get(Metric::TranslationCm).mean - mean_t_cm).abs() < 1e-9);
    // ICL-NUIM moves about 12 degrees and 33 cm per 20 frames (its SOURCE.md).
    assert!(
        (8.0..16.0).contains(&mean_angle) && (20.0..45.0).contains(&mean_t_cm),
        "{mean_angle} {mean_t_cm}"
    );
}

#[test]
fn external_failures_are_recorded_on_exactly_those_pairs() {
    let (source, list) = icl(Protocol::AllPairs {
        spacing: 20,
        every: 40,
    });
    assert!(list.pairs.len() >= 4);
    let dir = tempfile::tempdir().unwrap();
    // A method that crashes on one pair, hangs on another, prints garbage on a third,
    // and answers the identity on the rest.
    let script = dir.path().join("flaky.sh");
    let (crash, hang, garbage) = (
        &list.pairs[0].src_id,
        &list.pairs[1].src_id,
        &list.pairs[2].src_id,
    );
    std::fs::write(
        &script,
        format!(
            r#"#!/bin/sh
pairs="$1"; out="$2"
id=$(sed 's/.*"pair_id":"\([^"]*\)".*/\1/' "$pairs")
case "$id" in
  *:{crash}) echo "boom" >&2; exit 3 ;;
  *:{hang}) sleep 30 ;;
  *:{garbage}) echo "this is not json" > "$out" ;;
  *) echo "{{\"pair_id\": \"$id\", \"est_ref_from_src\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}" > "$out" ;;
esac
"#
        ),
    )
    .unwrap();
    let spec = MethodSpec::external(
        &format!("flaky=sh {}", script.display()),
        Invocation::PerPair,
        2.0,
    )
    .unwrap();
    run_all(&list, &source, std::slice::from_ref(&spec), dir.path());
    let records = read_estimates(&estimates_path(dir.path(), "flaky")).unwrap();
    assert_eq!(records.len(), list.pairs.len(), "nothing is dropped");
    for (i, r) in records.iter().enumerate() {
        let expect_fail = i < 3;
        assert_eq!(r.status == Status::Failed, expect_fail, "pair {i}: {r:?}");
    }
    assert!(records[0].error.as_deref().unwrap().contains("exit status"));
    assert!(records[1].error.as_deref().unwrap().contains("timed out"));
    assert!(
        records[2]
            .error
            .as_deref()
            .unwrap()
            .contains("no parseable output")
    );
    // The report still completes, with the failures counted.
    let eval = evaluate(&list, &source, &["flaky".to_string()], dir.path(), &|| {}).unwrap();
    assert_eq!(eval.splits["all"][0].methods[0].1.failures, 3);
    let warnings = bench::report::write_tables_and_plots(
        &eval,
        &bench::splits::SplitKind::ALL,
        dir.path(),
        "t",
    )
    .unwrap();
    assert!(dir.path().join("table_all.tex").is_file(), "{warnings:?}");
}

/// A worker program is started once per bench thread, not per pair: it answers pair
/// after pair over its pipes, and a crash, a hang, garbage or an answer for another pair
/// fails exactly that pair, with its reason, and restarts the program for the next one.
/// A program that quits after answering a pair fails no pair.
#[test]
fn a_worker_program_serves_many_pairs_and_fails_only_the_bad_ones() {
    let (source, list) = icl(Protocol::AllPairs {
        spacing: 20,
        every: 20,
    });
    assert!(list.pairs.len() >= 10, "{}", list.pairs.len());
    let dir = tempfile::tempdir().unwrap();
    let starts = dir.path().join("starts.txt");
    let script = dir.path().join("worker.sh");
    let bad: Vec<&String> = list.pairs[..5].iter().map(|p| &p.src_id).collect();
    std::fs::write(
        &script,
        format!(
            r#"#!/bin/sh
echo started >> "{starts}"
[ "$F2M_PROTOCOL" = worker ] || exit 9
while IFS= read -r line; do
  id=$(printf '%s\n' "$line" | sed 's/.*"pair_id":"\([^"]*\)".*/\1/')
  case "$id" in
    *:{crash}) echo "boom on $id" >&2; exit 3 ;;
    *:{hang}) exec sleep 30 ;;
    *:{garbage}) echo "this is not json" ;;
    *:{other}) echo '{{"pair_id": "someone else", "error": "x"}}' ;;
    *:{quit}) printf '{{"pair_id": "%s", "est_ref_from_src": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}\n' "$id"; exit 0 ;;
    *) echo ""; printf '{{"pair_id": "%s", "est_ref_from_src": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "seconds": 0.5}}\n' "$id" ;;
  esac
done
"#,
            starts = starts.display(),
            crash = bad[0],
            hang = bad[1],
            garbage = bad[2],
            other = bad[3],
            quit = bad[4],
        ),
    )
    .unwrap();
    let spec = MethodSpec::external(
        &format!("served=sh {}", script.display()),
        Invocation::Worker,
        2.0,
    )
    .unwrap();
    let threads = 2;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| run_all(&list, &source, std::slice::from_ref(&spec), dir.path()));
    let records = read_estimates(&estimates_path(dir.path(), "served")).unwrap();
    assert_eq!(records.len(), list.pairs.len(), "nothing is dropped");
    for (i, r) in records.iter().enumerate() {
        assert_eq!(r.status == Status::Failed, i < 4, "pair {i}: {r:?}");
        if i >= 4 {
            assert_eq!(r.est_ref_from_src, Some(rgbd::Pose::identity()), "pair {i}");
        }
    }
    let error = |i: usize| records[i].error.clone().unwrap();
    assert!(
        error(0).contains("the worker exited before answering") && error(0).contains("boom on"),
        "{}",
        error(0)
    );
    assert!(error(1).contains("timed out"), "{}", error(1));
    assert!(
        error(2).contains("no parseable output line"),
        "{}",
        error(2)
    );
    assert!(
        error(3).contains("answered for pair someone else"),
        "{}",
        error(3)
    );
    // One start per thread, and at most one more after each failure, one more for the
    // crash's retry and one after the quit.
    let started = std::fs::read_to_string(&starts).unwrap().lines().count();
    assert!(
        (1..=threads + 6).contains(&started) && started < list.pairs.len(),
        "{started} starts for {} pairs",
        list.pairs.len()
    );
    // The timings name the exchange and the program's own time.
    let timings = std::fs::read_to_string(dir.path().join("served.timings.csv")).unwrap();
    assert!(
        timings.contains("exchange=") && timings.contains("method=0.5"),
        "{timings}"
    );
}

#[test]
fn an_interrupted_run_resumes_without_recomputing() {
    let (source, list) = icl(Protocol::AllPairs {
        spacing: 20,
        every: 30,
    });
    let dir = tempfile::tempdir().unwrap();
    let specs = [MethodSpec::Registration(Method::Icp)];
    let first = run_all(&list, &source, &specs, dir.path());
    assert_eq!(first.computed["icp"], list.pairs.len());
    let path = estimates_path(dir.path(), "icp");
    let complete = std::fs::read(&path).unwrap();
    // Simulate a kill mid-write: drop the last two lines and tear the one before.
    let text = String::from_utf8(complete.clone()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let keep = lines.len() - 2;
    let mut torn = lines[..keep - 1].join("\n");
    torn.push('\n');
    torn.push_str(&lines[keep - 1][..lines[keep - 1].len() / 2]);
    std::fs::write(&path, torn).unwrap();
    let second = run_all(&list, &source, &specs, dir.path());
    assert_eq!(second.computed["icp"], 3);
    assert_eq!(second.resumed["icp"], list.pairs.len() - 3);
    let resumed = std::fs::read(&path).unwrap();
    assert!(
        resumed == complete,
        "a resumed run must give the same bytes as an uninterrupted one"
    );
}

#[test]
fn shards_merge_into_the_bytes_of_one_run() {
    use bench::runner::{merge_shards, run_shard};
    use rgbd::shard::Shard;
    let (source, list) = icl(Protocol::AllPairs {
        spacing: 20,
        every: 30,
    });
    let specs = [MethodSpec::Registration(Method::Icp), MethodSpec::Identity];
    let names: Vec<String> = specs.iter().map(|s| s.name().to_string()).collect();
    let whole = tempfile::tempdir().unwrap();
    run_all(&list, &source, &specs, whole.path());
    let sharded = tempfile::tempdir().unwrap();
    let timeout = std::time::Duration::from_secs(120);
    // Shard `index` of 3 of the run, into `sharded`.
    let run_part = |index| {
        let shard = Shard { index, count: 3 };
        run_shard(
            &list,
            &source,
            &specs,
            sharded.path(),
            timeout,
            shard,
            &|_| {},
        )
        .unwrap()
    };
    let mut ran = 0;
    for index in [3, 1] {
        let s = run_part(index);
        ran += s.computed["icp"];
    }
    // Shard 2 has not run: the merge names it and the command that runs it.
    let err = merge_shards(&list, &names, sharded.path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("icp.shard-02-of-03.jsonl") && err.contains("--shard 2/3"),
        "{err}"
    );
    let s = run_part(2);
    ran += s.computed["icp"];
    assert_eq!(ran, list.pairs.len(), "the shards cover every pair once");
    // A shard killed mid-run (its last line lost) is refused until it is rerun.
    let part = sharded.path().join("icp.shard-02-of-03.jsonl");
    let complete_part = std::fs::read_to_string(&part).unwrap();
    let lines: Vec<&str> = complete_part.lines().collect();
    assert!(lines.len() >= 2, "a fixture where the loss shows");
    std::fs::write(&part, format!("{}\n", lines[..lines.len() - 1].join("\n"))).unwrap();
    let err = merge_shards(&list, &names, sharded.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("did not finish"), "{err}");
    let s = run_part(2);
    assert_eq!(s.computed["icp"], 1, "the rerun resumes");
    let merged = merge_shards(&list, &names, sharded.path()).unwrap();
    assert_eq!(merged.len(), 2);
    assert!(
        merged
            .iter()
            .all(|m| m.shards == 3 && m.pairs == list.pairs.len())
    );
    for m in &names {
        let a = std::fs::read(estimates_path(whole.path(), m)).unwrap();
        let b = std::fs::read(estimates_path(sharded.path(), m)).unwrap();
        assert!(a == b, "{m}: merged shards differ from one run");
    }
    let a = evaluate(&list, &source, &names, whole.path(), &|| {}).unwrap();
    let b = evaluate(&list, &source, &names, sharded.path(), &|| {}).unwrap();
    // (As JSON: empty bins hold NaN means, which no `==` equals.)
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    // Merging again changes nothing; parts of another shard count are refused.
    merge_shards(&list, &names, sharded.path()).unwrap();
    std::fs::write(sharded.path().join("icp.shard-01-of-02.jsonl"), "").unwrap();
    let err = merge_shards(&list, &names, sharded.path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("of 2 and of 3 shards") || err.contains("of 3 and of 2 shards"),
        "{err}"
    );
}
