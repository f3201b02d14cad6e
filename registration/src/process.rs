//! Process settings for the binaries that run the model (`f2m`, `bench`).

/// mimalloc returns freed memory to the OS after 10 ms by default; the model's large,
/// short-lived tensors then fault in fresh (zeroed) huge pages every step (a third of a
/// training step in perf). The option is read at process start, so it is set by
/// re-executing once with it in the environment (call first thing in `main`; a no-op
/// when the variable is already set).
pub fn keep_freed_memory() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none()
        && let Ok(exe) = std::env::current_exe()
    {
        let err = std::process::Command::new(exe)
            .args(std::env::args_os().skip(1))
            .env("MIMALLOC_PURGE_DELAY", "-1")
            .exec();
        eprintln!("warning: could not re-execute with MIMALLOC_PURGE_DELAY=-1: {err}");
    }
}
