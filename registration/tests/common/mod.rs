//! Running the `f2m` binary from integration tests.

use std::process::{Command, Output};

/// `f2m ARGS`, waited for, as a user runs it: without the `LD_LIBRARY_PATH` cargo sets
/// for tests, so the binary finds libtorch through its own rpath.
pub fn f2m(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_f2m"))
        .args(args)
        .env_remove("LD_LIBRARY_PATH")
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
