//! One benchmark job, as `bench` runs it: a dataset, its pair protocol at one or more
//! frame spacings, the methods, and the stages to run ([`Stages`]). [`JobConfig`] is
//! the typed, serialisable configuration of what is measured (written as
//! `OUT/bench.json`, and read back by `bench --config FILE --out DIR`); [`run`]
//! composes the stages under `OUT/<protocol>/`.

use std::path::Path;
use std::time::Instant;

use rgbd::Registry;
use rgbd::geometry::overlap::OverlapParams;
use rgbd::progress::Progress;
use rgbd::shard::Shard;
use serde::{Deserialize, Serialize};

use crate::external::Invocation;
use crate::methods::MethodSpec;
use crate::metrics::Metric;
use crate::metrics::psnr3d::{PsnrConvention, PsnrParams};
use crate::pairs::{PAIR_LIST_VERSION, PairList, PairListKey, PairSource, build_pair_list};
use crate::protocol::Protocol;
use crate::report::Setup;
use crate::splits::SplitKind;

/// Which pairs of a dataset a job measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProtocolKind {
    /// UR&R's test protocol: frames[::S], consecutive pairs, last pair dropped.
    Strided,
    /// Every (i, i+S), for every k-th i.
    All,
    /// The pairs the dataset lists itself (pairs.txt).
    Defined,
}

/// The stages a call of [`run`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stages {
    /// Run, eval and report.
    All,
    /// The methods on the pairs (resumable, shardable).
    Run,
    /// Per-pair errors and split summaries from the estimates (merging shards).
    Eval,
    /// Tables, plots and `SETUP.md` from the summaries.
    Report,
    /// The pairs' frames and pair list in the external methods' input format.
    Export,
}

/// Everything that decides what a job measures and where it writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobConfig {
    /// Dataset name, as in the registry.
    pub dataset: String,
    /// Dataset split to draw pairs from (`None`: every split).
    pub dataset_split: Option<String>,
    /// Frame spacings S of the pairs (UR&R's settings are 20 and 50).
    pub settings: Vec<usize>,
    /// Pair protocol.
    pub protocol: ProtocolKind,
    /// With [`ProtocolKind::All`]: every k-th start frame.
    pub every: usize,
    /// Analysis splits to tabulate.
    pub splits: Vec<SplitKind>,
    /// Methods by name (`identity`, `icp`, `f2m:CKPT`, `METHOD+icp`, ...).
    pub methods: Vec<String>,
    /// External methods, `NAME=COMMAND`, one process per pair.
    pub externals: Vec<String>,
    /// External worker programs, `NAME=COMMAND`, one process per bench thread.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub external_workers: Vec<String>,
    /// Per-pair timeout of every method, seconds.
    pub timeout_s: f64,
    /// 3D-PSNR convention.
    pub psnr_convention: PsnrConvention,
    /// Only the first N pairs of each setting.
    pub limit: Option<usize>,
    /// Device of the checkpoints (`f2m:CKPT`): `auto` when absent, `cpu`, `cuda[:N]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
}

/// Why a job stopped.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// A setting that cannot run; the message names it.
    #[error("{0}")]
    Config(String),
    /// A `--methods` or `--external` entry that names no method.
    #[error(transparent)]
    Method(#[from] crate::methods::MethodParseError),
    /// A file or dataset could not be read or written.
    #[error(transparent)]
    Data(#[from] rgbd::Error),
}

impl JobConfig {
    /// The methods the job names, externals last; a bad or twice-listed name is an
    /// error naming it.
    pub fn method_specs(&self) -> Result<Vec<MethodSpec>, JobError> {
        if !(self.timeout_s > 0.0 && self.timeout_s.is_finite()) {
            return Err(JobError::Config(format!(
                "--timeout-s must be a positive number of seconds, not {}",
                self.timeout_s
            )));
        }
        let per_pair = self.externals.iter().map(|e| (e, Invocation::PerPair));
        let workers = self
            .external_workers
            .iter()
            .map(|e| (e, Invocation::Worker));
        let externals = per_pair
            .chain(workers)
            .map(|(e, invocation)| MethodSpec::external(e, invocation, self.timeout_s))
            .collect::<Result<Vec<_>, _>>()?;
        let device: registration::methods::DeviceChoice = match &self.device {
            Some(d) => d
                .parse()
                .map_err(|e| JobError::Config(format!("device {d:?}: {e}")))?,
            None => registration::methods::DeviceChoice::Auto,
        };
        let mut specs = self
            .methods
            .iter()
            .filter(|m| !m.is_empty())
            .map(|m| MethodSpec::parse(m, &externals, device))
            .collect::<Result<Vec<_>, _>>()?;
        specs.extend(externals);
        let mut seen = std::collections::BTreeSet::new();
        for s in &specs {
            if !seen.insert(s.name().to_string()) {
                return Err(JobError::Config(format!(
                    "method {} is listed twice (in --methods, --external or --external-worker)",
                    s.name()
                )));
            }
        }
        Ok(specs)
    }

    /// The pair list's key at frame spacing `spacing`.
    fn pair_key(&self, spacing: usize) -> PairListKey {
        let protocol = match self.protocol {
            ProtocolKind::Strided => Protocol::Strided { spacing },
            ProtocolKind::All => Protocol::AllPairs {
                spacing,
                every: self.every,
            },
            ProtocolKind::Defined => Protocol::Defined,
        };
        PairListKey {
            version: PAIR_LIST_VERSION,
            dataset: self.dataset.clone(),
            split: self.dataset_split.clone(),
            protocol,
            preprocessing: "urr-128".into(),
            overlap: OverlapParams::default(),
            psnr: PsnrParams {
                convention: self.psnr_convention,
                ..Default::default()
            },
        }
    }

    /// Reads a configuration written by [`JobConfig::write`] (or by hand); errors
    /// name the file, the line and the field.
    pub fn load(path: &Path) -> Result<JobConfig, JobError> {
        let text = std::fs::read_to_string(path).map_err(|e| rgbd::Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| rgbd::Error::invalid(path, e.to_string()).into())
    }

    /// Writes the configuration to `path` atomically, as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), JobError> {
        let text = serde_json::to_string_pretty(self).expect("serialisable") + "\n";
        Ok(rgbd::io::atomic_write_bytes(path, text.as_bytes())?)
    }
}

/// Runs `stages` of the job `config` describes into the report folder `out`, on the
/// pairs `shard` owns (the run stage only; the others take every pair), for datasets
/// of `registry`; `out/bench.json` records `config` once a pair list is built. `command` is
/// the command line `SETUP.md` names. `progress` gets one stage per step and setting
/// (pairs measured, estimates run, pairs evaluated or exported), a note per table and
/// export written.
pub fn run(
    registry: &Registry,
    config: &JobConfig,
    out: &Path,
    stages: Stages,
    shard: Shard,
    command: String,
    progress: &dyn Progress,
) -> Result<(), JobError> {
    let specs = config.method_specs()?;
    let names: Vec<String> = specs.iter().map(|s| s.name().to_string()).collect();
    let entry = registry.get(&config.dataset)?;
    let source = PairSource::open(entry, config.dataset_split.as_deref())?;
    let mut setup = Setup {
        command,
        ..Default::default()
    };
    let mut configs = Vec::new();
    for &spacing in &config.settings {
        let key = config.pair_key(spacing);
        let label = key.protocol.label();
        let dir = out.join(&label);
        std::fs::create_dir_all(&dir).map_err(|e| rgbd::Error::io(&dir, e))?;
        let t0 = Instant::now();
        let list = pair_list(
            &source,
            key.clone(),
            &dir.join("pairs.json"),
            config,
            progress,
        )?;
        setup.timings.push((
            format!("{label}: pairs ({})", list.pairs.len()),
            t0.elapsed().as_secs_f64(),
        ));
        if list.pairs.is_empty() {
            return Err(JobError::Config(format!(
                "{}: protocol {label} gives no pairs",
                config.dataset
            )));
        }
        config.write(&out.join("bench.json"))?;
        if stages == Stages::Export {
            progress.stage("exporting", "pairs", list.pairs.len() as u64);
            let frames = dir.join("frames");
            let path =
                crate::external::export_pairs(&list, &source, &frames, &|| progress.advance(1))?;
            progress.note(&path.display().to_string());
            continue;
        }
        if matches!(stages, Stages::All | Stages::Run) {
            run_stage(
                &list, &source, &specs, &dir, config, shard, &mut setup, progress,
            )?;
        }
        if matches!(stages, Stages::All | Stages::Eval) {
            eval_stage(&list, &source, &names, &dir, &mut setup, progress)?;
        }
        if matches!(stages, Stages::All | Stages::Report) {
            report_stage(config, &dir, &label, &mut setup, progress)?;
        }
        configs.push(SettingRecord {
            classic: registration::classic::ClassicConfig::default(),
            externals: &config.externals,
            external_workers: &config.external_workers,
            limit: config.limit,
            methods: &names,
            pairs: key,
            timeout_s: config.timeout_s,
        });
    }
    if matches!(stages, Stages::All | Stages::Report) {
        // Through a JSON value, whose maps sort their keys at every level.
        let value = serde_json::to_value(&configs).expect("serialisable");
        setup.config_json = serde_json::to_string_pretty(&value).expect("serialisable");
        crate::report::write_setup(out, &setup)?;
        progress.note(&format!("report written to {}", out.display()));
    }
    Ok(())
}

/// What one setting of a job ran with, as `SETUP.md` records it (keys sorted, at
/// every level).
#[derive(serde::Serialize)]
struct SettingRecord<'a> {
    /// The classic methods' configuration.
    classic: registration::classic::ClassicConfig,
    /// `--external NAME=COMMAND` entries.
    externals: &'a [String],
    /// `--external-worker NAME=COMMAND` entries.
    #[serde(skip_serializing_if = "<[String]>::is_empty")]
    external_workers: &'a [String],
    /// Only the first N pairs.
    limit: Option<usize>,
    /// Every method's name, externals last.
    methods: &'a [String],
    /// What the pair list was computed from.
    pairs: PairListKey,
    /// Per-pair timeout, seconds.
    timeout_s: f64,
}

/// The methods on the shard's pairs of `list`, into `dir/runs/`.
#[allow(clippy::too_many_arguments)]
fn run_stage(
    list: &PairList,
    source: &PairSource,
    specs: &[MethodSpec],
    dir: &Path,
    config: &JobConfig,
    shard: Shard,
    setup: &mut Setup,
    progress: &dyn Progress,
) -> Result<(), JobError> {
    let label = list.key.protocol.label();
    let run_dir = dir.join("runs");
    let mine = (0..list.pairs.len())
        .filter(|&k| shard.owns(k as u64))
        .count();
    if shard != Shard::ALL {
        log::info!(
            "{label}: shard {shard}: {mine} of {} pairs",
            list.pairs.len()
        );
    }
    progress.stage("running", "estimates", (mine * specs.len()) as u64);
    let timeout = std::time::Duration::from_secs_f64(config.timeout_s);
    let on_done = |m: &str| {
        progress.status(m);
        progress.advance(1);
    };
    let summary =
        crate::runner::run_shard(list, source, specs, &run_dir, timeout, shard, &on_done)?;
    for (m, s) in &summary.wall_s {
        setup.timings.push((format!("{label}: run {m}"), *s));
        if let Some((total, own)) = crate::report::median_pair_seconds(&run_dir, m) {
            setup
                .method_seconds
                .push((label.clone(), m.clone(), total, own));
        }
        let resumed = summary.resumed[m];
        if resumed > 0 {
            setup.notes.push(format!(
                "{label}: {m}: {resumed} pairs resumed from an earlier run"
            ));
        }
    }
    log::info!(
        "{label}: {} pairs x {} methods run into {}",
        list.pairs.len(),
        specs.len(),
        run_dir.display()
    );
    Ok(())
}

/// Merges the shards' estimates, then evaluates every method into `dir`.
fn eval_stage(
    list: &PairList,
    source: &PairSource,
    names: &[String],
    dir: &Path,
    setup: &mut Setup,
    progress: &dyn Progress,
) -> Result<(), JobError> {
    let label = list.key.protocol.label();
    let run_dir = dir.join("runs");
    let t0 = Instant::now();
    for m in crate::runner::merge_shards(list, names, &run_dir)? {
        log::info!(
            "{label}: {}: merged {} shards, {} pairs",
            m.method,
            m.shards,
            m.pairs
        );
    }
    progress.stage("evaluating", "pairs", list.pairs.len() as u64);
    let eval = crate::eval::evaluate(list, source, names, &run_dir, &|| progress.advance(1))?;
    crate::eval::write_evaluation(&eval, list, dir)?;
    setup
        .timings
        .push((format!("{label}: eval"), t0.elapsed().as_secs_f64()));
    for (name, s) in &eval.splits["all"][0].methods {
        log::info!(
            "{label} {name}: rotation acc@5 {:.1} %, translation acc@5 {:.1} %, chamfer acc@1 {:.1} %, {} of {} failed",
            s.get(Metric::RotationDeg).accuracy_pct[0],
            s.get(Metric::TranslationCm).accuracy_pct[0],
            s.get(Metric::Chamfer).accuracy_pct[0],
            s.failures,
            s.pairs
        );
    }
    Ok(())
}

/// Tables and plots of `dir`'s summaries; the first split's table is noted.
fn report_stage(
    config: &JobConfig,
    dir: &Path,
    label: &str,
    setup: &mut Setup,
    progress: &dyn Progress,
) -> Result<(), JobError> {
    let p = dir.join("summary.json");
    let text = std::fs::read_to_string(&p)
        .map_err(|e| JobError::Config(format!("{}: {e} (run `bench eval` first)", p.display())))?;
    let eval: crate::eval::Evaluation =
        serde_json::from_str(&text).map_err(|e| rgbd::Error::invalid(&p, e.to_string()))?;
    let title = format!("{} {label}", config.dataset);
    for w in crate::report::write_tables_and_plots(&eval, &config.splits, dir, &title)? {
        log::warn!("{w}");
        setup.notes.push(w);
    }
    let first = config.splits.first().map_or("all", |s| s.name());
    let table = dir.join(format!("table_{first}.md"));
    let text = std::fs::read_to_string(&table).map_err(|e| rgbd::Error::io(&table, e))?;
    progress.note(&text);
    Ok(())
}

/// The cached pair list when its key matches, else a freshly built one; cut to the
/// job's limit.
fn pair_list(
    source: &PairSource,
    key: PairListKey,
    path: &Path,
    config: &JobConfig,
    progress: &dyn Progress,
) -> Result<PairList, JobError> {
    // Shards started together build the list once: the others wait, then read it.
    // (Removing the lock file is safe: whoever holds a lock reads the cache first.)
    let lock = rgbd::io::FileLock::acquire(&path.with_extension("lock"))?;
    let built = match PairList::read(path) {
        Ok(cached) if cached.key == key => {
            log::info!("pairs: reusing {}", path.display());
            Ok(cached)
        }
        _ => {
            let n: usize = source
                .sequences()
                .map(|s| crate::pairs::sequence_pairs(s, &key.protocol).len())
                .sum();
            progress.stage("measuring pairs", "pairs", n as u64);
            let built = build_pair_list(source, key, &|| progress.advance(1)).and_then(|list| {
                list.write(path)?;
                Ok(list)
            });
            if let Ok(list) = &built {
                log::info!("pairs: {} written to {}", list.pairs.len(), path.display());
            }
            built
        }
    };
    // Released whether or not the list could be built: a failed run leaves no lock.
    lock.remove()?;
    let mut list = built?;
    if let Some(n) = config.limit {
        list.pairs.truncate(n);
    }
    Ok(list)
}
