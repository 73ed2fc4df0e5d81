use clap::Args;

#[derive(Args)]
pub struct CheckArgs {}

pub fn run(_args: CheckArgs) -> i32 {
    eprintln!("iceg check: not built yet");
    1
}
