use clap::Args;

#[derive(Args)]
pub struct InfoArgs {}

pub fn run(_args: InfoArgs) -> i32 {
    eprintln!("iceg info: not built yet");
    1
}
