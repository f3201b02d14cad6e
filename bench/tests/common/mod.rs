//! What the `bench` binary's tests share: running it, its output, the checkout's
//! registry and the files a run left.

#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// `bench ARGS`.
pub fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(args)
        .output()
        .expect("bench runs")
}

/// Standard output and error together.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The checkout's `datasets.toml`.
pub fn checkout_registry() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets.toml")
        .display()
        .to_string()
}

/// Every file under `root` (none when it does not exist).
pub fn files_under(root: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}
