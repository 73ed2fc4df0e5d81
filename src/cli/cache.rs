use clap::Subcommand;

#[derive(Subcommand)]
pub enum CacheCommand {
    /// List cache entries with sizes and last use.
    Ls,
}

pub fn run(_cmd: CacheCommand) -> i32 {
    eprintln!("iceg cache: not built yet");
    1
}
