use clap::Args;

#[derive(Args)]
pub struct RenderArgs {}

pub fn run(_args: RenderArgs) -> i32 {
    eprintln!("iceg render: not built yet");
    1
}
