fn main() {
    iceg::huge_pages::reexec_with_huge_pages();
    // Die quietly when a reader closes the pipe (`iceg nodes | head`), like
    // other Unix tools, instead of panicking in println!.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Listing GPU adapters (the `auto` backend does, on every render and train) loads Mesa's
    // Vulkan driver, which asks libwayland for a display; with XDG_RUNTIME_DIR unset, as on
    // headless machines, libwayland prints "error: XDG_RUNTIME_DIR is invalid..." twice on a
    // run that is fine. Any absolute path silences it (no display is found there either).
    #[cfg(unix)]
    if std::env::var_os("XDG_RUNTIME_DIR").is_none_or(|v| v.is_empty()) {
        // SAFETY: first thing in main, before any thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
    std::process::exit(iceg::cli::main());
}
