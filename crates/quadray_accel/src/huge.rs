//! Copies of a tree's large arrays into memory the kernel may back with 2 MiB pages.
//!
//! A traversal makes dependent loads all over a large scene's nodes, leaf lists and
//! triangle records (80 MB for kitchen). With 4 KiB pages nearly every one of those loads
//! also misses the TLB. Linux's default transparent-huge-page mode, `madvise`, gives large
//! pages only to memory that asks for them, so the arrays are copied into a buffer that
//! asks before it is first written.

/// Arrays smaller than this stay where they are: a huge page would be mostly empty.
const MIN_BYTES: usize = 4 << 20;

/// `v`, moved into a buffer advised for huge pages when it is large and the platform has
/// them; otherwise `v` itself.
pub(crate) fn huge_page_copy<T: Copy>(v: Vec<T>) -> Vec<T> {
    let bytes = std::mem::size_of_val(v.as_slice());
    if bytes < MIN_BYTES || !cfg!(target_os = "linux") {
        return v;
    }
    let mut out: Vec<T> = Vec::with_capacity(v.len());
    advise_huge(out.as_mut_ptr().cast(), bytes);
    out.extend_from_slice(&v);
    out
}

#[cfg(target_os = "linux")]
fn advise_huge(ptr: *mut u8, bytes: usize) {
    const PAGE: usize = 4096;
    // madvise wants a page-aligned start; the partial pages at either end are left out.
    let start = (ptr as usize).next_multiple_of(PAGE);
    let end = (ptr as usize + bytes) & !(PAGE - 1);
    if end > start {
        // SAFETY: the range lies inside a live allocation of ours; MADV_HUGEPAGE only
        // changes how it is backed, never its contents. A refusal (a kernel without THP)
        // leaves ordinary pages, which is correct, so the result is ignored.
        unsafe {
            libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge(_ptr: *mut u8, _bytes: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_keep_every_element_small_and_large() {
        let small: Vec<u32> = (0..1000).collect();
        assert_eq!(huge_page_copy(small.clone()), small);
        let large: Vec<u64> = (0..(MIN_BYTES as u64 / 8) * 2 + 3).collect();
        assert_eq!(huge_page_copy(large.clone()), large);
    }
}
