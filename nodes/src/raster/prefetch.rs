//! Software prefetch of one element of a slice, for loops that read elements in an order the
//! hardware prefetcher cannot follow (gathers through an index list).

/// How many entries ahead a gather through an index list prefetches.
pub const GATHER_AHEAD: usize = 16;

/// Asks for the cache lines of `items[i]` (its first and last byte: an element may straddle two
/// lines). A hint only: an index past the end does nothing, and nothing faults.
#[inline(always)]
pub fn prefetch<T>(items: &[T], i: usize) {
    #[cfg(target_arch = "x86_64")]
    if i < items.len() {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let p = items.as_ptr().wrapping_add(i) as *const i8;
        // SAFETY: prefetch never faults and reads nothing the program sees; SSE is baseline
        // on x86_64.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(p);
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(size_of::<T>() - 1));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (items, i);
}
