//! Running the `f2m` binary from integration tests.

use std::process::{Command, Output};

/// `f2m ARGS`, waited for.
pub fn f2m(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_f2m"))
        .args(args)
        .output()
        .expect("f2m runs")
}

/// Its stdout and stderr, for messages and assertions.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
