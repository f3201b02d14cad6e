//! The terminal side of progress (feature `cli`), for people at a terminal and for log
//! files.
//!
//! On a terminal, an `indicatif` bar on standard error. Anywhere else (a Slurm output
//! file, `nohup`, a pipe) a bar draws nothing, so the same bar is reported as a line on
//! standard error every `F2M_PROGRESS_EVERY_S` seconds (default 60):
//!
//! ```text
//! 2026-12-23T18:40:00Z simgen: 120/1600 frames (7.5 %), 0.42 frames/s, ETA 58 minutes, scene 3
//! ```
//!
//! The line says the UTC time, since such logs carry none of their own.
//!
//! A binary passes an `indicatif` bar from [`bar`] (which implements [`Progress`]) to
//! the libraries; a test or a batch job passes [`super::Silent`].
//!
//! Rates and ETAs are the mean over the current stage (done / elapsed), on the bar
//! ([`style`]'s `{eta}` and `{per_sec}`) and in the lines. indicatif's own estimate
//! weighs the last seconds, which for work that ticks every few seconds (a training
//! step, a keyframe) swings by orders of magnitude between ticks.

use std::io::IsTerminal as _;
use std::time::{Duration, Instant};

use indicatif::{HumanDuration, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use super::Progress;

impl Progress for ProgressBar {
    fn advance(&self, n: u64) {
        self.inc(n);
    }

    fn status(&self, message: &str) {
        self.set_message(message.to_string());
    }

    fn note(&self, line: &str) {
        // Printed around the bar, and also when stderr is not a terminal (logs).
        self.suspend(|| println!("{line}"));
    }

    /// One bar for every stage: it starts again, `len` long, its clock too.
    fn stage(&self, _what: &str, _unit: &str, len: u64) {
        self.reset();
        self.set_length(len);
    }
}

/// The environment variable that sets the interval between progress lines, in seconds.
pub const EVERY_S_VAR: &str = "F2M_PROGRESS_EVERY_S";

/// The interval between progress lines: `F2M_PROGRESS_EVERY_S` (positive seconds) or
/// 60 s.
pub fn interval() -> Duration {
    std::env::var(EVERY_S_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(Duration::from_secs(60), Duration::from_secs_f64)
}

/// A bar of `len` items in `template` (indicatif's syntax, see [`style`]), shown as
/// [`show`] says; `what` names the job and `unit` its items in the log lines
/// ("simgen", "frames").
pub fn bar(len: u64, template: &str, what: &str, unit: &str) -> ProgressBar {
    let bar = ProgressBar::hidden();
    bar.set_length(len);
    bar.set_style(style(template));
    show(&bar, what, unit);
    bar
}

/// Items per second so far: done / elapsed (`None` before the first item).
fn mean_rate(pos: u64, elapsed: Duration) -> Option<f64> {
    let s = elapsed.as_secs_f64();
    (pos > 0 && s > 0.0).then(|| pos as f64 / s)
}

/// The time left at the mean rate so far (`None` before the first item or when done).
fn mean_eta(pos: u64, len: Option<u64>, elapsed: Duration) -> Option<Duration> {
    let left = len?.checked_sub(pos).filter(|&l| l > 0)?;
    let rate = mean_rate(pos, elapsed)?;
    Some(Duration::from_secs_f64(left as f64 / rate))
}

/// `template` (indicatif's syntax) with `{eta}` and `{per_sec}` at the stage's mean rate
/// (`?` before the first item).
pub fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .expect("a valid progress template")
        .progress_chars("=> ")
        .with_key("eta", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = match mean_eta(s.pos(), s.len(), s.elapsed()) {
                Some(eta) => write!(w, "{:#}", HumanDuration(eta)),
                None => write!(w, "?"),
            };
        })
        .with_key(
            "per_sec",
            |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = match mean_rate(s.pos(), s.elapsed()) {
                    Some(r) if r >= 1.0 => write!(w, "{r:.1}/s"),
                    Some(r) => write!(w, "{:.1} s each", 1.0 / r),
                    None => write!(w, "?"),
                };
            },
        )
}

/// Shows `bar` on standard error when that is a terminal; otherwise reports it as a
/// line every [`interval`] until it is finished or dropped.
pub fn show(bar: &ProgressBar, what: &str, unit: &str) {
    if std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::stderr());
        return;
    }
    let every = interval();
    let weak = bar.downgrade();
    let (what, unit) = (what.to_string(), unit.to_string());
    // The thread ends with the bar; a process that exits does not wait for it.
    let _ = std::thread::Builder::new()
        .name("progress-lines".into())
        .spawn(move || {
            let mut last = Instant::now();
            loop {
                std::thread::sleep(every.min(Duration::from_millis(250)));
                let Some(bar) = weak.upgrade() else { return };
                if bar.is_finished() {
                    return;
                }
                if last.elapsed() >= every {
                    eprintln!(
                        "{} {}",
                        crate::provenance::utc_timestamp(),
                        line(&bar, &what, &unit)
                    );
                    last = Instant::now();
                }
            }
        });
}

/// One progress line for `bar`: done / total, share, rate, ETA and the bar's message.
pub fn line(bar: &ProgressBar, what: &str, unit: &str) -> String {
    let pos = bar.position();
    let mut s = format!("{what}: {pos}");
    if let Some(len) = bar.length() {
        s.push_str(&format!("/{len} {unit}"));
        if len > 0 {
            s.push_str(&format!(" ({:.1} %)", 100.0 * pos as f64 / len as f64));
        }
    } else {
        s.push_str(&format!(" {unit}"));
    }
    if let Some(rate) = mean_rate(pos, bar.elapsed()) {
        if rate >= 1.0 {
            s.push_str(&format!(", {rate:.1} {unit}/s"));
        } else {
            s.push_str(&format!(", {:.1} s each", 1.0 / rate));
        }
        if let Some(eta) = mean_eta(pos, bar.length(), bar.elapsed()) {
            s.push_str(&format!(", ETA {}", HumanDuration(eta)));
        }
    }
    let msg = bar.message();
    if !msg.is_empty() {
        s.push_str(", ");
        s.push_str(&msg);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_says_done_total_share_rate_and_message() {
        let bar = ProgressBar::hidden();
        bar.set_length(40);
        assert_eq!(
            line(&bar, "simgen", "frames"),
            "simgen: 0/40 frames (0.0 %)"
        );
        std::thread::sleep(Duration::from_millis(20));
        bar.inc(10);
        bar.set_message("scene 3");
        let l = line(&bar, "simgen", "frames");
        assert!(l.starts_with("simgen: 10/40 frames (25.0 %), "), "{l}");
        assert!(l.contains("ETA ") && l.ends_with(", scene 3"), "{l}");
        assert!(l.contains("frames/s") || l.contains(" s each"), "{l}");
        bar.set_length(10);
        assert!(!line(&bar, "simgen", "frames").contains("ETA"));
    }

    /// The ETA is the work left at the mean rate so far: 10 of 40 items in 20 s leave
    /// 60 s, however the items were spread; a new stage starts the clock again.
    #[test]
    fn the_eta_is_the_work_left_at_the_mean_rate() {
        assert_eq!(
            mean_eta(10, Some(40), Duration::from_secs(20)),
            Some(Duration::from_secs(60))
        );
        assert_eq!(mean_rate(10, Duration::from_secs(20)), Some(0.5));
        assert_eq!(mean_eta(0, Some(40), Duration::from_secs(20)), None);
        assert_eq!(mean_eta(40, Some(40), Duration::from_secs(20)), None);
        assert_eq!(mean_eta(5, None, Duration::from_secs(20)), None);
        let bar = ProgressBar::hidden();
        bar.set_length(4);
        std::thread::sleep(Duration::from_millis(300));
        bar.inc(2);
        let before = bar.elapsed();
        Progress::stage(&bar, "evaluating", "pairs", 8);
        assert!(bar.elapsed() < before && bar.position() == 0 && bar.length() == Some(8));
        // A template that uses both keys is accepted.
        bar.set_style(style("{per_sec} {eta}"));
        bar.inc(1);
    }
}
