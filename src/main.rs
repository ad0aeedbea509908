use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use lore::config::{self, Config};

/// lore: lifelong object recognition engine.
#[derive(Parser)]
#[command(name = "lore", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the HTTP and gRPC servers.
    Serve(Box<Config>),
}

fn main() -> ExitCode {
    let command = Cli::command();
    // The config file sits below flags and environment: export its keys before clap reads the environment.
    if let Err(e) = config::apply_config_file(&config::env_names(&command)) {
        eprintln!("lore: {e}");
        return ExitCode::from(2);
    }
    let cli = match Cli::from_arg_matches_mut(&mut command.get_matches()) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lore: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve(config) => serve(*config),
    }
}

fn serve(config: Config) -> anyhow::Result<()> {
    lore::logging::init(&config.log, config.log_format);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("lore-io")
        .build()?;
    let engine = lore::Engine::open(config)?;
    runtime.block_on(lore::api::server::serve(
        engine,
        lore::api::server::shutdown_signal(),
        |_| {},
    ))?;
    Ok(())
}
