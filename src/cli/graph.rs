use clap::Args;

#[derive(Args)]
pub struct GraphArgs {}

pub fn run(_args: GraphArgs) -> i32 {
    eprintln!("iceg graph: not built yet");
    1
}
