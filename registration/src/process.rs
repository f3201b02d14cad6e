//! Process settings for the binaries that run the model (`f2m`, `bench`): the
//! allocator's purging and the choice of compute device.

/// Keeps freed memory in the process (mimalloc's and glibc's): see
/// [`field::process`], which measured it.
pub use field::process::keep_freed_memory;

/// Whether an NVIDIA GPU is usable: the driver's device node and its user-space library
/// are present. Checked before any CUDA device is created, because creating one without
/// a GPU panics in a worker thread (LEARNING.md).
pub fn cuda_present() -> bool {
    if !std::path::Path::new("/dev/nvidiactl").exists() {
        return false;
    }
    let mut dirs: Vec<std::path::PathBuf> = std::env::var_os("LD_LIBRARY_PATH")
        .map(|v| std::env::split_paths(&v).collect())
        .unwrap_or_default();
    dirs.extend(
        [
            "/usr/lib/x86_64-linux-gnu",
            "/usr/lib64",
            "/usr/lib",
            "/usr/local/cuda/lib64",
            "/usr/lib/wsl/lib",
        ]
        .map(std::path::PathBuf::from),
    );
    dirs.iter().any(|d| d.join("libcuda.so.1").exists())
}

/// The device the tools compute on: the first CUDA GPU when the crate is built with the
/// `cuda` feature and [`cuda_present`] finds one, else the CPU (Flex).
pub fn compute_device() -> burn::tensor::Device {
    #[cfg(feature = "cuda")]
    if cuda_present() {
        return burn::tensor::Device::cuda(0);
    }
    burn::tensor::Device::flex()
}

/// A line for logs naming [`compute_device`]'s choice and why.
pub fn device_description() -> String {
    let built = cfg!(feature = "cuda");
    match (built, cuda_present()) {
        (true, true) => "CUDA GPU 0".into(),
        (true, false) => "CPU (Flex): built with cuda, but no GPU found".into(),
        (false, gpu) => format!(
            "CPU (Flex){}",
            if gpu {
                "; a GPU is present: rebuild with --features cuda to use it"
            } else {
                ""
            }
        ),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn without_the_cuda_feature_the_cpu_is_chosen() {
        if !cfg!(feature = "cuda") {
            assert!(!super::compute_device().is_autodiff());
            assert!(super::device_description().starts_with("CPU"));
        }
    }
}
