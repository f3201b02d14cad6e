//! Cache prefetch hints: ask the CPU to start loading a value's cache line before a
//! loop reaches it, so that a pass over many independent records (a wavefront's hits,
//! their triangles and texels, mostly cache misses on large scenes) overlaps the misses
//! instead of waiting for each. A hint only: results never depend on it, and it does
//! nothing off x86-64.

/// Hints that `value` will be read soon.
#[inline(always)]
pub fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    // SAFETY: `_mm_prefetch` reads nothing the program observes and cannot fault (the
    // address is a live reference's anyway); SSE, its one requirement, is part of the
    // x86-64 baseline every build targets.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(std::ptr::from_ref(value).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}
