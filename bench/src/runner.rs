//! The `run` stage: every method on every pair, estimates written as JSON lines,
//! resumable (finished pairs are never recomputed).
//!
//! `runs/<method>.jsonl` holds one line per pair, in pair-list order once the run
//! completes: `{"pair_id", "status": "ok" | "failed", "est_ref_from_src" | "error",
//! "inlier_ratio"}`. The inlier ratio is measured here against the ground truth,
//! because the correspondences themselves are not stored. Timings, which differ from
//! run to run, go to `runs/<method>.timings.csv`, so the estimates file is the same
//! bytes for the same inputs.
//!
//! A shard of a run (`bench run --shard I/N`, one Slurm array task) runs the pairs `k`
//! with `k mod N = I - 1` into its own parts, `runs/<method>.shard-II-of-NN.jsonl` and
//! `.timings.csv`, so that tasks never write one file; [`merge_shards`] (run by
//! `bench eval`) checks that every shard is there and complete and writes the merged
//! `runs/<method>.jsonl`, the same bytes as an unsharded run's.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rgbd::Pose;
use rgbd::shard::Shard;
use serde::{Deserialize, Serialize};

use crate::methods::MethodSpec;
use crate::metrics::inlier_ratio;
use crate::pairs::{PairList, PairRecord, PairSource};
use crate::watchdog::{Factory, Watched};

/// One pair's result for one method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimateRecord {
    /// The pair.
    pub pair_id: String,
    /// `ok` or `failed`.
    pub status: Status,
    /// The estimate, when ok.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub est_ref_from_src: Option<Pose>,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Fraction of the method's correspondences within 0.1 m under the ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inlier_ratio: Option<f64>,
}

/// Outcome kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// An estimate.
    Ok,
    /// A recorded failure.
    Failed,
}

/// Path of a method's estimates.
pub fn estimates_path(run_dir: &Path, method: &str) -> PathBuf {
    run_dir.join(format!("{method}.jsonl"))
}

/// The estimates and timings files of `shard` of a run (the plain files for the whole).
fn shard_paths(run_dir: &Path, method: &str, shard: Shard) -> (PathBuf, PathBuf) {
    if shard == Shard::ALL {
        (
            estimates_path(run_dir, method),
            run_dir.join(format!("{method}.timings.csv")),
        )
    } else {
        let stem = shard.file_stem();
        (
            run_dir.join(format!("{method}.{stem}.jsonl")),
            run_dir.join(format!("{method}.{stem}.timings.csv")),
        )
    }
}

/// Reads the complete lines of an estimates file (a torn last line from an
/// interrupted run is ignored).
pub fn read_estimates(path: &Path) -> rgbd::Result<Vec<EstimateRecord>> {
    Ok(read_lines(path)?.into_iter().map(|(r, _)| r).collect())
}

/// The parsed records with their original text (rewriting the text, not a
/// re-serialisation, keeps a resumed file byte-identical).
fn read_lines(path: &Path) -> rgbd::Result<Vec<(EstimateRecord, String)>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| rgbd::Error::io(path, e))?;
    Ok(text
        .lines()
        .filter_map(|l| {
            serde_json::from_str::<EstimateRecord>(l)
                .ok()
                .map(|r| (r, l.to_string()))
        })
        .collect())
}

/// What a run did, per method.
#[derive(Clone, Debug, Default)]
pub struct RunSummary {
    /// Pairs computed now (not resumed), per method.
    pub computed: BTreeMap<String, usize>,
    /// Pairs found already done.
    pub resumed: BTreeMap<String, usize>,
    /// Wall time per method, seconds.
    pub wall_s: BTreeMap<String, f64>,
}

/// Runs `methods` on the pairs of `list` that `run_dir` does not hold yet, each pair
/// under the [`crate::watchdog`] with `timeout` (a pair past it is recorded as failed).
pub fn run(
    list: &PairList,
    source: &PairSource,
    methods: &[MethodSpec],
    run_dir: &Path,
    timeout: Duration,
    on_done: &(dyn Fn(&str) + Sync),
) -> rgbd::Result<RunSummary> {
    run_shard(list, source, methods, run_dir, timeout, Shard::ALL, on_done)
}

/// [`run`] on the pairs of `shard` only, into that shard's parts (see the module doc).
pub fn run_shard(
    list: &PairList,
    source: &PairSource,
    methods: &[MethodSpec],
    run_dir: &Path,
    timeout: Duration,
    shard: Shard,
    on_done: &(dyn Fn(&str) + Sync),
) -> rgbd::Result<RunSummary> {
    std::fs::create_dir_all(run_dir).map_err(|e| rgbd::Error::io(run_dir, e))?;
    let mut summary = RunSummary::default();
    let mine: Vec<usize> = (0..list.pairs.len())
        .filter(|&k| shard.owns(k as u64))
        .collect();
    for spec in methods {
        let name = spec.name().to_string();
        let (path, timings_path) = shard_paths(run_dir, &name, shard);
        check_fingerprint(
            &run_dir.join(format!("{name}.method.json")),
            &spec.fingerprint(),
        )?;
        let done: HashMap<String, String> = read_lines(&path)?
            .into_iter()
            .map(|(r, line)| (r.pair_id, line))
            .collect();
        // Rewrite without a torn tail, then append.
        write_sorted(&path, list, &done)?;
        let todo: Vec<usize> = mine
            .iter()
            .copied()
            .filter(|&i| !done.contains_key(&list.pairs[i].pair_id))
            .collect();
        summary
            .resumed
            .insert(name.clone(), mine.len() - todo.len());
        for _ in 0..mine.len() - todo.len() {
            on_done(&name);
        }
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| rgbd::Error::io(&path, e))?;
        let writer = Mutex::new((file, Vec::<(String, f64, String)>::new()));
        let started = Instant::now();
        let (spec_, dir) = (spec.clone(), run_dir.to_path_buf());
        let factory: Factory = Arc::new(move || spec_.build(&dir));
        let register_one = |method: &mut Watched, i: usize| -> rgbd::Result<()> {
            let record = &list.pairs[i];
            let (line, stages, elapsed) = estimate(method, source, record);
            let json = serde_json::to_string(&line).expect("serialisable");
            let mut w = writer.lock().expect("writer lock");
            writeln!(w.0, "{json}")
                .and_then(|_| w.0.flush())
                .map_err(|e| rgbd::Error::io(&path, e))?;
            w.1.push((record.pair_id.clone(), elapsed, stages));
            drop(w);
            on_done(&name);
            Ok(())
        };
        // Pair-level workers are plain threads, not rayon's: each blocks while its
        // watchdog waits, and the methods themselves use the rayon pool inside.
        let next = AtomicUsize::new(0);
        let workers = rayon::current_num_threads().clamp(1, todo.len().max(1));
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .map(|_| {
                    scope.spawn(|| -> rgbd::Result<()> {
                        let mut method = Watched::new(
                            &name,
                            Arc::clone(&factory),
                            spec.watchdog_timeout(timeout),
                        );
                        while let Some(&i) = todo.get(next.fetch_add(1, Ordering::Relaxed)) {
                            register_one(&mut method, i)?;
                        }
                        Ok(())
                    })
                })
                .collect();
            handles
                .into_iter()
                .try_for_each(|h| h.join().expect("a bench pair worker panicked"))
        })?;
        summary
            .wall_s
            .insert(name.clone(), started.elapsed().as_secs_f64());
        summary.computed.insert(name.clone(), todo.len());
        let (file, timings) = writer.into_inner().expect("writer lock");
        drop(file);
        let all: HashMap<String, String> = read_lines(&path)?
            .into_iter()
            .map(|(r, line)| (r.pair_id, line))
            .collect();
        write_sorted(&path, list, &all)?;
        append_timings(&timings_path, &timings)?;
    }
    Ok(summary)
}

/// One pair registered by `method`: its record line (a failure, with its reason, when
/// the pair does not load or the method fails), the method's stage timings
/// (`stage=seconds;...`) and the wall time of the registration.
fn estimate(
    method: &mut Watched,
    source: &PairSource,
    record: &PairRecord,
) -> (EstimateRecord, String, f64) {
    let loaded = source.load(record);
    let t0 = Instant::now();
    let result = loaded.map(|pair| method.register(pair));
    let elapsed = t0.elapsed().as_secs_f64();
    let (line, stages) = match result {
        Err(e) => (
            failed(&record.pair_id, format!("loading the pair: {e}")),
            String::new(),
        ),
        Ok(Err(e)) => (failed(&record.pair_id, e.to_string()), String::new()),
        Ok(Ok(est)) => {
            let stages = est
                .timings
                .iter()
                .map(|(k, d)| format!("{k}={:.4}", d.as_secs_f64()))
                .collect::<Vec<_>>()
                .join(";");
            (
                EstimateRecord {
                    pair_id: record.pair_id.clone(),
                    status: Status::Ok,
                    est_ref_from_src: Some(est.est_ref_from_src),
                    error: None,
                    inlier_ratio: est
                        .correspondences
                        .as_deref()
                        .and_then(|c| inlier_ratio(c, &record.gt_ref_from_src)),
                },
                stages,
            )
        }
    };
    (line, stages, elapsed)
}

/// What [`merge_shards`] found for one method.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Merged {
    /// The method.
    pub method: String,
    /// The shard count of its parts.
    pub shards: u32,
    /// Pairs in the merged estimates.
    pub pairs: usize,
}

/// Merges the shard parts of each of `methods` in `run_dir` (see the module doc) into
/// its estimates file, and their timings into its timings file; methods without parts
/// are left as they are. Refuses parts of two shard counts, a missing shard (naming
/// the `--shard` to run), a shard that has not finished its pairs, and a pair whose
/// estimate differs between a part and the estimates file.
pub fn merge_shards(
    list: &PairList,
    methods: &[String],
    run_dir: &Path,
) -> rgbd::Result<Vec<Merged>> {
    let mut out = Vec::new();
    for method in methods {
        let parts = shard_parts(run_dir, method)?;
        let Some(&(first, _)) = parts.first() else {
            continue;
        };
        if let Some((other, path)) = parts.iter().find(|(s, _)| s.count != first.count) {
            return Err(rgbd::Error::invalid(
                path,
                format!(
                    "{method}: shard parts of {} and of {} shards are both in {}; remove the parts of the run you do not want",
                    first.count,
                    other.count,
                    run_dir.display()
                ),
            ));
        }
        let merged_path = estimates_path(run_dir, method);
        let mut lines: HashMap<String, String> = read_lines(&merged_path)?
            .into_iter()
            .map(|(r, l)| (r.pair_id, l))
            .collect();
        let mut timings = String::new();
        for index in 1..=first.count {
            let shard = Shard {
                index,
                count: first.count,
            };
            let (path, timings_path) = shard_paths(run_dir, method, shard);
            if !path.exists() {
                return Err(rgbd::Error::invalid(
                    &path,
                    format!(
                        "{method}: shard {shard} has not run (no such file); run `bench run ... --shard {shard}`"
                    ),
                ));
            }
            let got = read_lines(&path)?;
            let owned = (0..list.pairs.len())
                .filter(|&k| shard.owns(k as u64))
                .count();
            let ids: std::collections::HashSet<&str> =
                got.iter().map(|(r, _)| r.pair_id.as_str()).collect();
            let have = list
                .pairs
                .iter()
                .enumerate()
                .filter(|(k, p)| shard.owns(*k as u64) && ids.contains(p.pair_id.as_str()))
                .count();
            if have < owned {
                return Err(rgbd::Error::invalid(
                    &path,
                    format!(
                        "{method}: shard {shard} holds {have} of its {owned} pairs: it did not finish; run `bench run ... --shard {shard}` again (it resumes)"
                    ),
                ));
            }
            for (r, line) in got {
                match lines.get(&r.pair_id) {
                    Some(old) if *old != line => {
                        return Err(rgbd::Error::invalid(
                            &path,
                            format!(
                                "{method}: pair {} has another estimate in {}; remove one of the two",
                                r.pair_id,
                                merged_path.display()
                            ),
                        ));
                    }
                    _ => {
                        lines.insert(r.pair_id, line);
                    }
                }
            }
            if let Ok(text) = std::fs::read_to_string(&timings_path) {
                for row in text.lines().skip(1) {
                    timings.push_str(row);
                    timings.push('\n');
                }
            }
        }
        write_sorted(&merged_path, list, &lines)?;
        if !timings.is_empty() {
            let path = run_dir.join(format!("{method}.timings.csv"));
            rgbd::io::atomic_write_bytes(
                &path,
                format!("pair_id,seconds,stages\n{timings}").as_bytes(),
            )?;
        }
        out.push(Merged {
            method: method.clone(),
            shards: first.count,
            pairs: list
                .pairs
                .iter()
                .filter(|p| lines.contains_key(&p.pair_id))
                .count(),
        });
    }
    Ok(out)
}

/// The shard parts of `method`'s estimates in `run_dir`, sorted.
fn shard_parts(run_dir: &Path, method: &str) -> rgbd::Result<Vec<(Shard, PathBuf)>> {
    let mut parts = Vec::new();
    let Ok(entries) = std::fs::read_dir(run_dir) else {
        return Ok(parts);
    };
    let prefix = format!("{method}.shard-");
    for entry in entries {
        let entry = entry.map_err(|e| rgbd::Error::io(run_dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(".jsonl"))
        else {
            continue;
        };
        // `II-of-NN`; a method name that itself continues with `.shard-` would not parse.
        let parsed = rest.split_once("-of-").and_then(|(i, n)| {
            let (index, count) = (i.parse::<u32>().ok()?, n.parse::<u32>().ok()?);
            (index >= 1 && index <= count).then_some(Shard { index, count })
        });
        if let Some(shard) = parsed {
            parts.push((shard, entry.path()));
        }
    }
    parts.sort_by_key(|(s, _)| (s.count, s.index));
    Ok(parts)
}

/// Refuses to resume estimates made by a differently configured method; records the
/// fingerprint on a fresh run.
fn check_fingerprint(path: &Path, fingerprint: &serde_json::Value) -> rgbd::Result<()> {
    if path.exists() {
        let text = std::fs::read_to_string(path).map_err(|e| rgbd::Error::io(path, e))?;
        let old: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| rgbd::Error::parse(path, e.line(), e.to_string()))?;
        if &old != fingerprint {
            return Err(rgbd::Error::invalid(
                path,
                format!(
                    "the estimates beside this file were made with another configuration ({old}); \
                     now {fingerprint}. Remove them or use another --out"
                ),
            ));
        }
        return Ok(());
    }
    let text = serde_json::to_string_pretty(fingerprint).expect("serialisable");
    rgbd::io::atomic_write_bytes(path, text.as_bytes())
}

fn failed(pair_id: &str, error: String) -> EstimateRecord {
    EstimateRecord {
        pair_id: pair_id.into(),
        status: Status::Failed,
        est_ref_from_src: None,
        error: Some(error),
        inlier_ratio: None,
    }
}

fn write_sorted(path: &Path, list: &PairList, lines: &HashMap<String, String>) -> rgbd::Result<()> {
    let mut text = String::new();
    for p in &list.pairs {
        if let Some(line) = lines.get(&p.pair_id) {
            text.push_str(line);
            text.push('\n');
        }
    }
    rgbd::io::atomic_write_bytes(path, text.as_bytes())
}

fn append_timings(path: &Path, rows: &[(String, f64, String)]) -> rgbd::Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| rgbd::Error::io(path, e))?;
    let mut text = String::new();
    if new {
        text.push_str("pair_id,seconds,stages\n");
    }
    for (id, s, stages) in rows {
        text.push_str(&format!("{id},{s:.6},{stages}\n"));
    }
    f.write_all(text.as_bytes())
        .map_err(|e| rgbd::Error::io(path, e))
}
