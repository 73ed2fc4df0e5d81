use clap::Args;

#[derive(Args)]
pub struct TrainArgs {}

pub fn run(_args: TrainArgs) -> i32 {
    eprintln!("iceg train: not built yet");
    1
}
