//! Process settings for the binaries that run the model (`f2m`, `bench`): the
//! allocator's purging. (The compute device is `field::device`'s `--device` choice.)

/// Keeps freed memory in the process (mimalloc's and glibc's): see
/// [`field::process`], which measured it.
pub use field::process::keep_freed_memory;
