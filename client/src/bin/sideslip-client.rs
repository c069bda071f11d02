//! `sideslip-client`: the command-line client of the sideslip service.
//! Replays sample logs, watches estimates and events, reads vehicle state,
//! reads and changes vehicle configs and shows the service status. One
//! module per command under `sideslip-client/commands/`.

// A crate root looks for its modules beside itself; they live in a
// directory named after the binary.
#[path = "sideslip-client/cli.rs"]
mod cli;
#[path = "sideslip-client/commands/mod.rs"]
mod commands;
#[path = "sideslip-client/failure.rs"]
mod failure;
#[path = "sideslip-client/output.rs"]
mod output;

use std::process::ExitCode;

use clap::Parser;
use sideslip_client::Client;

use crate::cli::{Cli, Command};
use crate::failure::Failure;

#[tokio::main(flavor = "multi_thread")]
async fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    match run(cli).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => {
            if !matches!(failure, Failure::Interrupted) {
                eprintln!("sideslip-client: {failure}");
            }
            ExitCode::from(failure.exit_code())
        }
    }
}

/// Logs go to stderr; `RUST_LOG` overrides the default level (warnings).
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

async fn run(cli: Cli) -> Result<(), Failure> {
    let config = cli.global.client_config().map_err(Failure::Input)?;
    let json = cli.global.json;
    let client = Client::connect(config).await?;
    let result = match cli.command {
        Command::Replay(args) => commands::replay::run(&client, args, json).await,
        Command::Watch(args) => commands::watch::run(&client, args, json).await,
        Command::State(args) => commands::state::run(&client, args, json).await,
        Command::Config(args) => commands::config::run(&client, args, json).await,
        Command::Status(args) => commands::status::run(&client, args, json).await,
    };
    // Close (and flush) the session before exiting, whatever the result.
    let closed = client.close().await;
    result?;
    closed.map_err(Failure::from)
}
