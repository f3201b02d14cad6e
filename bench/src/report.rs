//! The `report` stage: tables and plots into the report folder, and `SETUP.md` with
//! the resolved configuration, git revision, machine and timings.

use std::fmt::Write as _;
use std::path::Path;

use crate::eval::Evaluation;
use crate::splits::SplitKind;
use crate::{plots, tables};

/// What SETUP.md records besides the tables.
#[derive(Clone, Debug, Default)]
pub struct Setup {
    /// The command line, as run.
    pub command: String,
    /// Resolved configuration (pretty JSON).
    pub config_json: String,
    /// Stage timings, `(what, seconds)`.
    pub timings: Vec<(String, f64)>,
    /// Free notes (resumed pairs, warnings).
    pub notes: Vec<String>,
    /// `(protocol, method, median register seconds, median own seconds)`.
    pub method_seconds: Vec<(String, String, f64, Option<f64>)>,
}

/// Writes the tables of `splits` (and every plot) for one protocol into `dir`.
/// Returns warnings (e.g. plots that could not be drawn); tables always get written.
pub fn write_tables_and_plots(
    eval: &Evaluation,
    splits: &[SplitKind],
    dir: &Path,
    title: &str,
) -> rgbd::Result<Vec<String>> {
    let mut warnings = Vec::new();
    for kind in splits {
        let bins = &eval.splits[kind.name()];
        let stem = dir.join(format!("table_{}", kind.name()));
        let caption = format!("{title}, split {}", kind.name());
        let mut md = format!("### {caption}\n\n");
        md.push_str(&tables::markdown(kind.name(), bins));
        if *kind == SplitKind::Psnr3d && eval.pairs_without_psnr > 0 {
            let _ = writeln!(
                md,
                "\n{} pairs have no 3D-PSNR (nothing overlaps) and are not binned.",
                eval.pairs_without_psnr
            );
        }
        rgbd::io::atomic_write_bytes(&stem.with_extension("md"), md.as_bytes())?;
        rgbd::io::atomic_write_bytes(
            &stem.with_extension("tex"),
            tables::latex(kind.name(), bins, &caption).as_bytes(),
        )?;
        rgbd::io::atomic_write_bytes(
            &stem.with_extension("csv"),
            tables::csv(kind.name(), bins).as_bytes(),
        )?;
    }
    let plot_dir = dir.join("plots");
    std::fs::create_dir_all(&plot_dir).map_err(|e| rgbd::Error::io(&plot_dir, e))?;
    if let Err(e) = plots::write_plots(eval, &plot_dir, title) {
        warnings.push(format!("plots not drawn: {e}"));
    }
    Ok(warnings)
}

/// Writes `SETUP.md`.
pub fn write_setup(dir: &Path, setup: &Setup) -> rgbd::Result<()> {
    let mut s = String::from("# Setup of this report\n\n");
    let _ = writeln!(s, "- command: `{}`", setup.command);
    let _ = writeln!(s, "- toolkit: bench {}", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(
        s,
        "- git revision: {}",
        git_revision().unwrap_or_else(|| "unknown".into())
    );
    let _ = writeln!(s, "- machine: {}", machine());
    let _ = writeln!(s, "- date (UTC): {}", utc_now());
    if !setup.timings.is_empty() {
        let _ = writeln!(s, "\n## Timings\n\n| stage | seconds |\n|---|---:|");
        for (k, v) in &setup.timings {
            let _ = writeln!(s, "| {k} | {v:.2} |");
        }
    }
    if !setup.method_seconds.is_empty() {
        let _ = writeln!(
            s,
            "\n## Per-pair time (median over the timed pairs)\n\n| protocol | method | register (s) | method's own (s) |\n|---|---|---:|---:|"
        );
        for (protocol, method, total, own) in &setup.method_seconds {
            let own = own.map_or("-".to_string(), |v| format!("{v:.4}"));
            let _ = writeln!(s, "| {protocol} | {method} | {total:.4} | {own} |");
        }
    }
    if !setup.notes.is_empty() {
        let _ = writeln!(s, "\n## Notes\n");
        for n in &setup.notes {
            let _ = writeln!(s, "- {n}");
        }
    }
    let _ = writeln!(
        s,
        "\n## Resolved configuration\n\n```json\n{}\n```",
        setup.config_json
    );
    rgbd::io::atomic_write_bytes(&dir.join("SETUP.md"), s.as_bytes())
}

use rgbd::provenance::utc_now;
pub use rgbd::provenance::{git_revision, machine};

/// Median per-pair seconds of a method from `runs/<method>.timings.csv`: the whole
/// `register` call, and (for external programs that report it) the method's own time
/// without process start-up.
pub fn median_pair_seconds(run_dir: &Path, method: &str) -> Option<(f64, Option<f64>)> {
    let text = std::fs::read_to_string(run_dir.join(format!("{method}.timings.csv"))).ok()?;
    let (mut total, mut own) = (Vec::new(), Vec::new());
    for line in text.lines().skip(1) {
        let mut f = line.splitn(3, ',');
        let (_, secs, stages) = (f.next()?, f.next()?, f.next().unwrap_or(""));
        total.push(secs.parse::<f64>().ok()?);
        if let Some(v) = stages
            .split(';')
            .find_map(|kv| kv.strip_prefix("method="))
            .and_then(|v| v.parse::<f64>().ok())
        {
            own.push(v);
        }
    }
    let m = crate::metrics::aggregate::median(&total);
    (!total.is_empty()).then(|| {
        (
            m,
            (!own.is_empty()).then(|| crate::metrics::aggregate::median(&own)),
        )
    })
}
