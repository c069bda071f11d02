//! `sideslip serve`: run the Zenoh service until SIGINT or SIGTERM.
//!
//! Options come from the defaults, then the `--config` TOML file, then the
//! flags (SPEC §8.2). When ready the command prints exactly one line on
//! stdout, starting with `sideslip: serving`; logs go to stderr
//! (`RUST_LOG` filters them, default `info`).

use std::io::{IsTerminal, Write};
use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip::serve::{Mode, ServeConfig, Server};

/// Options of `sideslip serve`. Each overrides the same option of the
/// `--config` file.
#[derive(ClapArgs, Debug)]
pub struct Args {
    /// TOML file with every option (see deploy/sideslip.toml); flags override it.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Zenoh mode: router (embedded router, default), peer or client.
    #[arg(long, value_name = "MODE")]
    pub mode: Option<String>,
    /// Endpoint to listen on in router or peer mode (repeatable; default tcp/127.0.0.1:7447).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint of a router or peer to connect to (repeatable; required in client mode).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Key prefix of every key (default sideslip).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Instance name for the status key and liveliness token (default HOSTNAME-PID).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Worker threads, each owning a shard of the vehicles (default: available cores).
    #[arg(long, value_name = "N")]
    pub workers: Option<usize>,
    /// Checkpoint database file (default sideslip-state.redb in the working directory).
    #[arg(long, value_name = "PATH")]
    pub db: Option<PathBuf>,
    /// Seconds between checkpoints of every changed filter (default 5).
    #[arg(long, value_name = "SECS")]
    pub checkpoint_period: Option<f64>,
    /// Most vehicles held in memory (default 100000).
    #[arg(long, value_name = "N")]
    pub max_vehicles: Option<usize>,
    /// Seconds without samples before a vehicle is checkpointed and evicted (default 600; 0 = never).
    #[arg(long, value_name = "SECS")]
    pub idle_timeout: Option<f64>,
    /// Zenoh's adaptive batching of small messages (default true); false
    /// sends each message at once, at a large cost in messages per second.
    #[arg(long, value_name = "BOOL")]
    pub batching: Option<bool>,
}

impl Args {
    /// The configuration: defaults, then the file, then the flags.
    pub fn config(&self) -> Result<ServeConfig, String> {
        let mut config = match &self.config {
            Some(path) => ServeConfig::from_file(path).map_err(|e| e.to_string())?,
            None => ServeConfig::default(),
        };
        if let Some(mode) = &self.mode {
            config.mode = mode
                .parse::<Mode>()
                .map_err(|e| format!("--mode: {}", e.message))?;
        }
        if !self.listen.is_empty() {
            config.listen.clone_from(&self.listen);
        }
        if !self.connect.is_empty() {
            config.connect.clone_from(&self.connect);
        }
        if let Some(v) = &self.prefix {
            config.prefix.clone_from(v);
        }
        if let Some(v) = &self.instance {
            config.instance = Some(v.clone());
        }
        if let Some(v) = self.workers {
            config.workers = v;
        }
        if let Some(v) = &self.db {
            config.db.clone_from(v);
        }
        if let Some(v) = self.checkpoint_period {
            config.checkpoint_period = v;
        }
        if let Some(v) = self.max_vehicles {
            config.max_vehicles = v;
        }
        if let Some(v) = self.idle_timeout {
            config.idle_timeout = v;
        }
        if let Some(v) = self.batching {
            config.batching = v;
        }
        config.validate().map_err(|e| e.to_string())?;
        Ok(config)
    }
}

/// Waits for SIGINT or SIGTERM.
async fn terminated() -> Result<&'static str, String> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = signal(SignalKind::terminate()).map_err(|e| format!("cannot watch SIGTERM: {e}"))?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.map(|()| "SIGINT").map_err(|e| format!("cannot watch SIGINT: {e}")),
            _ = term.recv() => Ok("SIGTERM"),
        }
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c()
            .await
            .map(|()| "Ctrl-C")
            .map_err(|e| format!("cannot watch Ctrl-C: {e}"))
    }
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let config = args.config()?;
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    runtime.block_on(async {
        let server = Server::start(config).await.map_err(|e| e.to_string())?;
        {
            let mut out = std::io::stdout().lock();
            writeln!(out, "{}", server.readiness_line())
                .and_then(|()| out.flush())
                .map_err(|e| format!("cannot write the readiness line: {e}"))?;
        }
        let signal = terminated().await;
        if let Ok(name) = &signal {
            tracing::info!("{name}: shutting down");
        }
        let stopped = server.shutdown().await.map_err(|e| e.to_string());
        signal.and(stopped)
    })
}
