use clap::Args;

#[derive(Args)]
pub struct NodesArgs {}

pub fn run(_args: NodesArgs) -> i32 {
    eprintln!("iceg nodes: not built yet");
    1
}
