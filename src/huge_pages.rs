//! Transparent huge pages for the heap. Training walks arrays of tens of megabytes
//! (parameters, Adam moments, per-pair records) in orders no TLB of 4 KiB pages covers; on
//! 2 MiB pages the lego step's projection backward with Adam ran about a quarter faster
//! (docs/benchmarks.md). Distributions set THP to `madvise`, so a program gains nothing unless
//! its allocator asks. glibc asks when started with the tunable `glibc.malloc.hugetlb=1`: it
//! advises memory once, as it takes it from the kernel. A wrapper that advised every large
//! block on each allocation instead made the projection slower (each call rewrites the
//! process's memory map under its lock), and the tunable is read only at start, hence
//! [`reexec_with_huge_pages`].

/// glibc's tunable for THP-advised malloc (glibc 2.35 and later; older ones ignore it).
const TUNABLE: &str = "glibc.malloc.hugetlb";

/// Replaces the process by itself started with `glibc.malloc.hugetlb=1` added to
/// `GLIBC_TUNABLES`, unless that variable already names the tunable (a user's `=0` is the way
/// out), THP is off, or this is not Linux with glibc. Call it first in `main`, before any
/// thread exists. It returns only when it did not re-execute (then nothing changed).
pub fn reexec_with_huge_pages() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;

        let Some(tunables) = tunables_with_huge_pages(std::env::var_os("GLIBC_TUNABLES").as_deref()) else {
            return;
        };
        let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled").unwrap_or_default();
        if !thp.contains("[madvise]") && !thp.contains("[always]") {
            return;
        }
        let mut args = std::env::args_os();
        let argv0 = args.next().unwrap_or_default();
        // `exec` returns only on failure; then carry on without huge pages.
        let _ =
            std::process::Command::new("/proc/self/exe").arg0(argv0).args(args).env("GLIBC_TUNABLES", tunables).exec();
    }
}

/// `GLIBC_TUNABLES` with the huge-page tunable added, or None where it is there already (any
/// value) or the variable is not text.
pub fn tunables_with_huge_pages(current: Option<&std::ffi::OsStr>) -> Option<String> {
    match current.map(|v| v.to_str()) {
        None | Some(Some("")) => Some(format!("{TUNABLE}=1")),
        Some(Some(v)) if !v.contains(TUNABLE) => Some(format!("{v}:{TUNABLE}=1")),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use std::ffi::OsStr;

    use super::*;

    #[test]
    fn the_tunable_is_added_once_and_a_users_setting_wins() {
        assert_eq!(tunables_with_huge_pages(None).as_deref(), Some("glibc.malloc.hugetlb=1"));
        assert_eq!(tunables_with_huge_pages(Some(OsStr::new(""))).as_deref(), Some("glibc.malloc.hugetlb=1"));
        assert_eq!(
            tunables_with_huge_pages(Some(OsStr::new("glibc.malloc.arena_max=2"))).as_deref(),
            Some("glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1")
        );
        assert_eq!(tunables_with_huge_pages(Some(OsStr::new("glibc.malloc.hugetlb=0"))), None);
        assert_eq!(tunables_with_huge_pages(Some(OsStr::new("a=1:glibc.malloc.hugetlb=1"))), None);
    }
}
