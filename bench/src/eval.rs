//! The `eval` stage: estimates to per-pair errors (`errors.csv`) and summaries per
//! split bin (`summary.json`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use rayon::prelude::*;
use rgbd::Pose;
use rgbd::geometry::backproject::backproject_dense;
use serde::{Deserialize, Serialize};

use crate::metrics::aggregate::{Outcome, Summary, failure_penalty, summarize};
use crate::metrics::{PairErrors, PairMetrics};
use crate::pairs::{PairList, PairSource};
use crate::runner::{EstimateRecord, Status, estimates_path, read_estimates};
use crate::splits::SplitKind;

/// One method on one pair, evaluated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairEval {
    /// Method name.
    pub method: String,
    /// Pair id.
    pub pair_id: String,
    /// The errors, when the method produced an estimate.
    pub errors: Option<PairErrors>,
    /// Inlier ratio of the method's correspondences, if it has them.
    pub inlier_ratio: Option<f64>,
    /// Why it failed (or that it never ran on the pair).
    pub error: Option<String>,
}

/// A bin's summaries.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BinSummary {
    /// Label, e.g. `(0.25, 0.5]`.
    pub label: String,
    /// Pairs in the bin.
    pub pairs: usize,
    /// Per method, in the order given.
    pub methods: Vec<(String, Summary)>,
}

/// Everything `eval` produces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Method names, in order.
    pub methods: Vec<String>,
    /// Per pair and method.
    pub per_pair: Vec<PairEval>,
    /// Per split: its bins.
    pub splits: BTreeMap<String, Vec<BinSummary>>,
    /// Pairs without a 3D-PSNR (left out of that split only).
    pub pairs_without_psnr: usize,
}

/// Evaluates the estimates of `methods` in `run_dir` on `list`.
pub fn evaluate(
    list: &PairList,
    source: &PairSource,
    methods: &[String],
    run_dir: &Path,
    on_pair: &(dyn Fn() + Sync),
) -> rgbd::Result<Evaluation> {
    let mut estimates: Vec<BTreeMap<String, EstimateRecord>> = Vec::new();
    for m in methods {
        estimates.push(
            read_estimates(&estimates_path(run_dir, m))?
                .into_iter()
                .map(|r| (r.pair_id.clone(), r))
                .collect(),
        );
    }
    // Per pair: the identity's errors and every method's.
    let rows: Vec<(PairErrors, Vec<PairEval>)> = list
        .pairs
        .par_iter()
        .map(|record| {
            let pair = source.load(record)?;
            let src = backproject_dense(&pair.src_frame.depth, &pair.src_frame.intrinsics);
            let reference = backproject_dense(&pair.ref_frame.depth, &pair.ref_frame.intrinsics);
            let metrics = PairMetrics::with_images(
                &src,
                &reference,
                &pair.src_frame.intrinsics,
                &pair.ref_frame.intrinsics,
                &record.gt_ref_from_src,
            );
            let identity = metrics.errors(&Pose::identity());
            let evals = methods
                .iter()
                .zip(&estimates)
                .map(|(m, est)| {
                    let (errors, inlier_ratio, error) = match est.get(&record.pair_id) {
                        None => (
                            None,
                            None,
                            Some("no estimate: the method did not run on this pair".to_string()),
                        ),
                        Some(e) if e.status == Status::Failed => (None, None, e.error.clone()),
                        Some(e) => match e.est_ref_from_src {
                            Some(p) => (Some(metrics.errors(&p)), e.inlier_ratio, None),
                            None => (None, None, Some("ok without an estimate".into())),
                        },
                    };
                    PairEval {
                        method: m.clone(),
                        pair_id: record.pair_id.clone(),
                        errors,
                        inlier_ratio,
                        error,
                    }
                })
                .collect();
            on_pair();
            Ok((identity, evals))
        })
        .collect::<rgbd::Result<_>>()?;

    // The worst successful errors of each method over the run.
    let worst: Vec<Option<PairErrors>> = (0..methods.len())
        .map(|k| {
            rows.iter()
                .filter_map(|(_, e)| e[k].errors)
                .reduce(|a, b| a.max(&b))
        })
        .collect();
    let mut splits = BTreeMap::new();
    let mut pairs_without_psnr = 0;
    for kind in SplitKind::ALL {
        let labels = kind.labels();
        let mut bins: Vec<Vec<usize>> = vec![Vec::new(); labels.len()];
        for (i, p) in list.pairs.iter().enumerate() {
            match kind.bin(p) {
                Some(b) => bins[b].push(i),
                None if kind == SplitKind::Psnr3d => pairs_without_psnr += 1,
                None => {}
            }
        }
        let summaries = labels
            .into_iter()
            .zip(bins)
            .map(|(label, members)| {
                let methods = methods
                    .iter()
                    .enumerate()
                    .map(|(k, name)| {
                        let outcomes: Vec<Outcome> = members
                            .iter()
                            .map(|&i| rows[i].1[k].errors.map_or(Outcome::Failed, Outcome::Ok))
                            .collect();
                        let penalties: Vec<PairErrors> = members
                            .iter()
                            .map(|&i| failure_penalty(&rows[i].0, worst[k].as_ref()))
                            .collect();
                        (name.clone(), summarize(&outcomes, &penalties))
                    })
                    .collect();
                BinSummary {
                    label,
                    pairs: members.len(),
                    methods,
                }
            })
            .collect();
        splits.insert(kind.name().to_string(), summaries);
    }
    Ok(Evaluation {
        methods: methods.to_vec(),
        per_pair: rows.into_iter().flat_map(|(_, e)| e).collect(),
        splits,
        pairs_without_psnr,
    })
}

/// Writes `errors.csv` (one row per method and pair) and `summary.json`.
pub fn write_evaluation(eval: &Evaluation, list: &PairList, dir: &Path) -> rgbd::Result<()> {
    let by_id: BTreeMap<&str, &crate::pairs::PairRecord> =
        list.pairs.iter().map(|p| (p.pair_id.as_str(), p)).collect();
    let mut csv = String::from(
        "method,pair_id,status,rre_deg,rte_cm,chamfer,inlier_ratio,overlap,psnr3d_db,error\n",
    );
    let num = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.9}"));
    for e in &eval.per_pair {
        let p = by_id[e.pair_id.as_str()];
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{:.9},{},{}",
            e.method,
            e.pair_id,
            if e.errors.is_some() { "ok" } else { "failed" },
            num(e.errors.map(|x| x.rre_deg)),
            num(e.errors.map(|x| x.rte_cm)),
            num(e.errors.map(|x| x.chamfer)),
            num(e.inlier_ratio),
            p.overlap,
            num(p.psnr3d_db),
            e.error.as_deref().map_or(String::new(), csv_field),
        );
    }
    rgbd::io::atomic_write_bytes(&dir.join("errors.csv"), csv.as_bytes())?;
    let json = serde_json::to_string_pretty(eval).expect("serialisable");
    rgbd::io::atomic_write_bytes(&dir.join("summary.json"), json.as_bytes())
}

fn csv_field(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\"").replace('\n', " "))
}
