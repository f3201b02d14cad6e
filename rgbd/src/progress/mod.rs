//! How long work reports its progress: the [`Progress`] trait that libraries report
//! through, and [`Silent`].
//!
//! Libraries never draw. With the `cli` feature, the binaries' terminal side is here
//! too: an `indicatif` bar that implements [`Progress`], shown on a terminal and
//! reported as log lines elsewhere.

/// How long work reports its progress. Every method may be called from any thread.
pub trait Progress: Sync {
    /// `n` more units of the work are done.
    fn advance(&self, n: u64);
    /// What is being worked on now: a short status that replaces the previous one.
    fn status(&self, _message: &str) {}
    /// A line worth keeping (a finished item, a skipped one): printed above a bar, and
    /// in logs.
    fn note(&self, _line: &str) {}
    /// A new step of the work begins: `len` units of `unit` ("pairs") doing `what`
    /// ("evaluating"). Work of one step only (a single bar) never calls it.
    fn stage(&self, _what: &str, _unit: &str, _len: u64) {}
}

/// Progress reported nowhere.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {
    fn advance(&self, _n: u64) {}
}

#[cfg(feature = "cli")]
mod terminal;
#[cfg(feature = "cli")]
pub use terminal::{EVERY_S_VAR, bar, interval, line, show, style};
