use std::process::ExitCode;

use clap::{Parser, Subcommand};
use lore::config::LogFormat;
use lore_client::ClientArgs;

/// lore-lab: lore measured with the papers' protocols and through a real server, against reference
/// learners and the bare feature model.
#[derive(Parser)]
#[command(name = "lore-lab", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    client: ClientArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate lore and baseline learners on a dataset folder with the papers' protocols.
    Eval(Box<lore_lab::eval::EvalArgs>),
    /// Measure the classify path against the bare feature model in one run: starts a real server on loopback,
    /// drives it over HTTP and gRPC as robots do, and prints every latency and throughput ratio.
    Bench(Box<lore_lab::bench::BenchArgs>),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let run = || -> anyhow::Result<()> {
        cli.client.check()?;
        lore::logging::init("warn", LogFormat::Text);
        match &cli.command {
            Command::Eval(args) => lore_lab::eval::run(args, &cli.client),
            Command::Bench(args) => lore_lab::bench::run(args, &cli.client),
        }
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lore-lab: {e:#}");
            ExitCode::FAILURE
        }
    }
}
