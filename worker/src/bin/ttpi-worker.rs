//! `ttpi-worker`: evaluates ttpi kernels for a coordinator over zenoh.
//!
//! `ttpi-worker --connect tcp/HOST:7447 [--threads N] [--config zenoh.json5] [--id NAME]`

use std::process::ExitCode;

use clap::Parser;
use worker::serve::{run_worker, WorkerArgs};

#[derive(Parser)]
#[command(
    name = "ttpi-worker",
    version,
    about = "Evaluates ttpi kernels for a coordinator over zenoh"
)]
struct Cli {
    #[command(flatten)]
    args: WorkerArgs,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run_worker(&cli.args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
