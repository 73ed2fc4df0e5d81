//! Software prefetch of one element of a slice, for loops that read elements in an order the
//! hardware prefetcher cannot follow (gathers through an index list).

/// How many entries ahead a gather through an index list prefetches.
pub const GATHER_AHEAD: usize = 16;

/// Asks for the cache lines of `items[i]` (its first and last byte: an element may straddle two
/// lines). A hint only: an index past the end does nothing, and nothing faults.
#[inline(always)]
pub fn prefetch<T>(items: &[T], i: usize) {
    if i < items.len() {
        let p = items.as_ptr().wrapping_add(i) as *const i8;
        prefetch_byte(p);
        prefetch_byte(p.wrapping_add(size_of::<T>() - 1));
    }
}

/// Asks for the cache lines of `items[start..start + len]` (every line from its first byte to its
/// last). A hint only, as [`prefetch`].
#[inline(always)]
pub fn prefetch_run<T>(items: &[T], start: usize, len: usize) {
    if len == 0 || start + len > items.len() {
        return;
    }
    let first = items.as_ptr().wrapping_add(start) as *const i8;
    let bytes = len * size_of::<T>();
    let mut at = 0;
    while at < bytes {
        prefetch_byte(first.wrapping_add(at));
        at += 64;
    }
    prefetch_byte(first.wrapping_add(bytes - 1));
}

#[inline(always)]
fn prefetch_byte(p: *const i8) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: prefetch never faults and reads nothing the program sees; SSE is baseline
        // on x86_64.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}
