use std::process::ExitCode;

use clap::{Parser, Subcommand};
use lore_client::ClientArgs;
use tracing_subscriber::EnvFilter;

/// lore-ros2: lore on a ROS 2 robot, live or over recordings.
#[derive(Parser)]
#[command(name = "lore-ros2", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    client: ClientArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run a ROS 2 node: classify the boxes of a detector topic with a running server (gRPC), publish the
    /// answers as vision_msgs/Detection2DArray, and run teaching and observation sessions from services.
    Node(Box<lore_ros2::node::NodeArgs>),
    /// Run a rosbag2 recording (sqlite3 or MCAP) through the node's pipeline against a running server and
    /// write the answers as JSON lines and/or an MCAP bag; prints a summary.
    Replay(Box<lore_ros2::replay::ReplayArgs>),
}

/// Human-readable lines on stderr, filtered by `RUST_LOG` (stdout carries the replay's summary).
fn init_logging(default_filter: &str) {
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

fn run(cli: Cli) -> anyhow::Result<()> {
    cli.client.check()?;
    let tls = cli.client.tls();
    let api_key = cli.client.api_key.as_deref();
    match cli.command {
        Command::Node(args) => {
            init_logging("info");
            lore_ros2::node::run(&args, &tls, api_key)
        }
        Command::Replay(args) => {
            init_logging("warn");
            let summary = lore_ros2::replay::run(&args, &tls, api_key)?;
            eprintln!(
                "replayed {} file(s): {} output message(s), {} object(s), {} detection message(s) unmatched, in {:.1} s",
                summary.files,
                summary.outputs,
                summary.objects,
                summary.sync.unmatched_detections,
                summary.seconds
            );
            let summary = serde_json::to_string_pretty(&summary)?;
            // With the answers on stdout (`--jsonl -`), the summary goes to stderr.
            if args.jsonl.as_ref().is_some_and(|p| p.as_os_str() == "-") {
                eprintln!("{summary}");
            } else {
                println!("{summary}");
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lore-ros2: {e:#}");
            ExitCode::FAILURE
        }
    }
}
