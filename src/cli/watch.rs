use clap::Args;

#[derive(Args)]
pub struct WatchArgs {}

pub fn run(_args: WatchArgs) -> i32 {
    eprintln!("iceg watch: not built yet");
    1
}
