//! Links libtorch into this package's binaries, tests, benches and examples, and into
//! those of every package that reaches libtorch through `field` (registration, bench and
//! the root package name this file as their `build` script too: a build script's link
//! arguments apply only to its own package).
//!
//! libtorch is the PyPI wheel `torch==2.13.0`, installed by `scripts/setup-torch` under
//! `target/torch-venv` and linked at `target/libtorch`; `.cargo/config.toml` points
//! `LIBTORCH` there for torch-sys (which compiles tch's C++ shim against it) and for this
//! script. It
//! - checks that `LIBTORCH` holds the release tch 0.26.0 is built against, and says which
//!   command installs it when it does not;
//! - writes an rpath to `LIBTORCH/lib`, so the binaries find libtorch without
//!   `LD_LIBRARY_PATH`;
//! - links `libtorch_cuda` when the release has it, with `--no-as-needed`: nothing in
//!   the Rust code names a CUDA symbol, so the linker's `--as-needed` would drop it and
//!   CUDA would report unavailable (tch-rs issues 329, 907, 980);
//! - passes the release and folder to the code (`F2M_LIBTORCH_VERSION`,
//!   `F2M_LIBTORCH_LIB`) for `f2m doctor`.

use std::path::{Path, PathBuf};

/// The release tch 0.26.0 is built against (its build script checks it as well, when
/// libtorch says which release it is).
const TORCH_RELEASE: &str = "2.13.0";

const SETUP: &str = "run `scripts/setup-torch` (it installs the PyPI wheel torch==2.13.0 \
under target/torch-venv and links target/libtorch, which .cargo/config.toml points \
LIBTORCH at), or set LIBTORCH to a libtorch 2.13.0 folder";

fn main() {
    // `file!()` is relative to the workspace root; this script serves several packages.
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    if let Some(script) = manifest
        .ancestors()
        .map(|dir| dir.join(file!()))
        .find(|p| p.is_file())
    {
        println!("cargo:rerun-if-changed={}", script.display());
    }
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let libtorch = match std::env::var_os("LIBTORCH") {
        Some(dir) => PathBuf::from(dir),
        None => fail("LIBTORCH is not set"),
    };
    let lib = libtorch.join("lib");
    if !lib.join("libtorch_cpu.so").is_file() {
        fail(&format!(
            "no libtorch at LIBTORCH={} ({} is missing)",
            libtorch.display(),
            lib.join("libtorch_cpu.so").display()
        ));
    }
    let version = release_of(&libtorch).unwrap_or_else(|| {
        fail(&format!(
            "cannot tell which release of libtorch {} is (neither version.py nor \
             build-version names one)",
            libtorch.display()
        ))
    });
    if version.split('+').next() != Some(TORCH_RELEASE) {
        fail(&format!(
            "LIBTORCH={} is libtorch {version}; tch 0.26.0 needs {TORCH_RELEASE}",
            libtorch.display()
        ));
    }
    // Only files that exist: cargo reruns a script on every build for a missing one.
    for file in ["version.py", "build-version", "lib/libtorch_cuda.so"] {
        let path = libtorch.join(file);
        if path.exists() {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
    println!("cargo:rustc-env=F2M_LIBTORCH_VERSION={version}");
    println!("cargo:rustc-env=F2M_LIBTORCH_LIB={}", lib.display());
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    if lib.join("libtorch_cuda.so").is_file() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-L{}", lib.display());
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}

/// The release a libtorch folder says it is: the wheel's `version.py`
/// (`__version__ = '2.13.0+cu130'`) or the C++ distribution's `build-version`.
fn release_of(libtorch: &Path) -> Option<String> {
    if let Ok(text) = std::fs::read_to_string(libtorch.join("version.py")) {
        let line = text.lines().find(|l| l.starts_with("__version__"))?;
        let quoted = line.split_once('=')?.1.trim();
        return Some(quoted.trim_matches(|c| c == '\'' || c == '"').to_string());
    }
    let text = std::fs::read_to_string(libtorch.join("build-version")).ok()?;
    Some(text.trim().to_string())
}

fn fail(why: &str) -> ! {
    eprintln!("error: {why}.\nlibtorch is missing: {SETUP}.");
    std::process::exit(1);
}
