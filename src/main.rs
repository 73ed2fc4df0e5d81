fn main() {
    // Die quietly when a reader closes the pipe (`iceg nodes | head`), like
    // other Unix tools, instead of panicking in println!.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    std::process::exit(iceg::cli::main());
}
