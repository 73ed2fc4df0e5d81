fn main() {
    std::process::exit(iceg::cli::main());
}
