//! The `f2m` binary finds libtorch on its own and links its CUDA library: the rpath and
//! `--no-as-needed` link of field/build.rs, checked with `ldd` and in the running binary
//! (`f2m doctor`), with `LD_LIBRARY_PATH` cleared.

use std::process::Command;

mod common;
use common::{f2m, text};

const F2M: &str = env!("CARGO_BIN_EXE_f2m");

#[test]
fn f2m_resolves_libtorch_and_libtorch_cuda_without_ld_library_path() {
    let o = Command::new("ldd")
        .arg(F2M)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("ldd runs");
    let listing = text(&o);
    assert!(o.status.success(), "{listing}");
    assert!(!listing.contains("not found"), "{listing}");
    let lib = field::device::LIBTORCH_LIB;
    for name in ["libtorch_cpu.so", "libc10.so"] {
        let line = listing
            .lines()
            .find(|l| l.trim_start().starts_with(name))
            .unwrap_or_else(|| panic!("{name} is not linked:\n{listing}"));
        assert!(line.contains(lib), "{name} not from {lib}: {line}");
    }
    // The wheel is the CUDA build: without `--no-as-needed` the linker drops this one.
    if std::path::Path::new(lib).join("libtorch_cuda.so").is_file() {
        assert!(
            listing
                .lines()
                .any(|l| l.trim_start().starts_with("libtorch_cuda.so =>")),
            "libtorch_cuda.so is not linked:\n{listing}"
        );
    }
}

#[test]
fn doctor_reports_the_linked_release_and_refuses_a_device_it_cannot_have() {
    let run = |args: &[&str]| f2m(&[&["doctor"], args].concat());
    let o = run(&[]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("libtorch   2.13.0"), "{out}");
    let cuda_build = std::path::Path::new(field::device::LIBTORCH_LIB)
        .join("libtorch_cuda.so")
        .is_file();
    if cuda_build {
        assert!(out.contains("libtorch_cuda loaded: yes"), "{out}");
    }
    let gpu = out.contains("cuda       available");
    let expected = if gpu {
        "device     Cuda(0)"
    } else {
        "device     Cpu"
    };
    assert!(out.contains(expected), "{out}");
    // A device past the ones present: an error naming the probe, exit 1, no panic.
    let o = run(&["--device", "cuda:64"]);
    let err = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let probe = if gpu {
        "torch::cuda::device_count()"
    } else {
        "torch::cuda::is_available() returned false"
    };
    assert!(err.contains(probe), "{err}");
    // Not a device at all: a usage error.
    let o = run(&["--device", "gpu"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}
