use clap::Args;

#[derive(Args)]
pub struct PlanArgs {}

pub fn run(_args: PlanArgs) -> i32 {
    eprintln!("iceg plan: not built yet");
    1
}
