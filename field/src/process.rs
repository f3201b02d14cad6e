//! Process settings for the binaries that run the field or the model (`f2m`, `bench`,
//! the benchmarks): keep freed memory instead of returning it to the OS, and let
//! libtorch's idle OpenMP threads sleep.
//!
//! Both allocators give large freed blocks back at once by default: mimalloc after
//! 10 ms (the Rust side: the field's host lookups, matching's buffers), glibc as soon
//! as a block above its mmap threshold is freed (libtorch's tensors, which c10
//! allocates through glibc).
//! Every iteration then faults in fresh zeroed pages for its large, short-lived buffers.
//! Measured with the field iteration benchmark (`cargo bench -p field --bench
//! iteration`, 2 cores): a mapping iteration took 0.89-1.07 s with glibc's defaults and
//! 0.67-0.80 s with [`GLIBC_TUNABLES`].
//!
//! libtorch's OpenMP threads spin after each operation by default, taking the cores
//! from rayon's threads (the host-side lookups, matching): when the field moved to
//! libtorch, the frame-to-model trainer's tests (`registration/tests/unsupervised.rs`)
//! took 155 s, and 108 s with `OMP_WAIT_POLICY=PASSIVE`.
//!
//! The settings are read at process start, so they are set by re-executing once with
//! them in the environment; `.cargo/config.toml` sets the OpenMP one for the tests.

/// glibc's tunables: nothing above 4 GiB is mmapped on its own, and the heap is trimmed
/// only past 16 GiB free.
pub const GLIBC_TUNABLES: &str =
    "glibc.malloc.mmap_threshold=4294967296:glibc.malloc.trim_threshold=17179869184";

/// The variable that says the process already runs with the settings.
const MARK: &str = "F2M_KEEP_FREED_MEMORY";

/// Re-executes the process once with mimalloc's purging off (`MIMALLOC_PURGE_DELAY=-1`),
/// [`GLIBC_TUNABLES`] and `OMP_WAIT_POLICY=PASSIVE`, unless the environment sets them already (a variable given
/// by the caller wins). Call first thing in `main`; a no-op in the re-executed process.
pub fn keep_freed_memory() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os(MARK).is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let mut command = std::process::Command::new(exe);
    command.args(std::env::args_os().skip(1)).env(MARK, "1");
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        command.env("MIMALLOC_PURGE_DELAY", "-1");
    }
    if std::env::var_os("GLIBC_TUNABLES").is_none() {
        command.env("GLIBC_TUNABLES", GLIBC_TUNABLES);
    }
    if std::env::var_os("OMP_WAIT_POLICY").is_none() {
        command.env("OMP_WAIT_POLICY", "PASSIVE");
    }
    let err = command.exec();
    eprintln!("warning: could not re-execute to keep freed memory: {err}");
}
