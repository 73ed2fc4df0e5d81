use clap::Args;

#[derive(Args)]
pub struct RunArgs {}

pub fn run(_args: RunArgs) -> i32 {
    eprintln!("iceg run: not built yet");
    1
}
