//! What a report records about where it was made: the toolkit's git revision, the
//! machine, the time, and commands quoted so that they paste back into a shell; and
//! the record of where a generated dataset came from.

use serde::{Deserialize, Serialize};

/// Where a generated dataset came from: written by `simgen` into its manifest and its
/// registry entry, read back from `[datasets.NAME.provenance]` by the registry.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Program and version, e.g. `simgen 0.1.0`.
    #[serde(default)]
    pub generator: Option<String>,
    /// Hash of the resolved generator config.
    #[serde(default)]
    pub config_hash: Option<String>,
    /// The seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Git revision of the toolkit that generated it ([`git_revision`]: with `-dirty`
    /// when tracked files had changes), or `unknown`.
    #[serde(default)]
    pub git_revision: Option<String>,
}

/// `git rev-parse HEAD` of the checkout, with `-dirty` when tracked files have changes.
pub fn git_revision() -> Option<String> {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let rev = run(&["rev-parse", "HEAD"])?;
    let dirty =
        run(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    Some(if dirty { format!("{rev}-dirty") } else { rev })
}

/// CPU model, core count and OS.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!(
        "{cpu}, {cores} cores, {} {}",
        std::env::consts::OS,
        std::env::consts::ARCH
    )
}

/// This process's resident memory now and at its peak, MiB (`VmRSS`, `VmHWM` of
/// `/proc/self/status`; `None` where there is no such file).
pub fn resident_memory_mib() -> Option<(f64, f64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<f64> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        let kib: f64 = line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        Some(kib / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// The current time, UTC, as `YYYY-MM-DD HH:MM`.
pub fn utc_now() -> String {
    let [y, mo, d, h, m, _] = utc_fields();
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{m:02}")
}

/// The current time, UTC, to the second, as ISO 8601 writes it: `YYYY-MM-DDTHH:MM:SSZ`
/// (the stamp of log lines).
pub fn utc_timestamp() -> String {
    let [y, mo, d, h, m, s] = utc_fields();
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{m:02}:{s:02}Z")
}

/// Year, month, day, hour, minute, second of now, UTC.
fn utc_fields() -> [i64; 6] {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let days = secs / 86_400;
    let (h, m, s) = ((secs % 86_400) / 3600, (secs % 3600) / 60, secs % 60);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    [y, mo, d, h as i64, m as i64, s as i64]
}

/// `argv` quoted for a POSIX shell, so that it pastes back: words made only of safe
/// characters stay bare, anything else is single-quoted.
pub fn shell_words(argv: &[String]) -> String {
    argv.iter()
        .map(|a| {
            let safe = !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
            if safe {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_words_quote_what_a_shell_would_split() {
        let argv: Vec<String> = ["bench", "--external", "a=python x.py icp", "it's", ""]
            .map(String::from)
            .to_vec();
        assert_eq!(
            shell_words(&argv),
            "bench --external 'a=python x.py icp' 'it'\\''s' ''"
        );
    }
}
