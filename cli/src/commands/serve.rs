//! `sideslip serve`: run the Zenoh service until SIGINT or SIGTERM.
//!
//! Options come from the defaults, then the `--config` TOML file, then the
//! flags (SPEC §8.2). When ready the command prints exactly one line on
//! stdout, starting with `sideslip: serving`; logs go to stderr
//! (`RUST_LOG` filters them, default `info`).

use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_service::serve::{Mode, ServeConfig, ServeConfigError, Server};

/// What `sideslip serve --help` says after the flags: the options only the
/// file sets.
const FILE_ONLY: &str = "\
Every flag overrides the same option of the --config file. The file alone sets the \
default vehicle and filter of vehicles without their own config: the [vehicle] table \
(mass, yaw_inertia, front_axle, rear_axle, front_stiffness, rear_stiffness, \
steering_ratio, tyre, friction, roll_gradient) and the [filter] table (kind, \
process_noise, measurement_noise, kernel_width, max_gap, ...). The --tls-* flags set the \
[tls] table and --users-file, --user and --password-file the [auth] table \
(docs/DEPLOY.md, \"TLS, step by step\"); --access-control loads access-control rules \
(docs/DEPLOY.md, \"Access control by role\"). deploy/sideslip.toml lists every option with \
its default and meaning.";

/// Options of `sideslip serve`. Each overrides the same option of the
/// `--config` file.
#[derive(ClapArgs, Debug)]
#[command(after_long_help = FILE_ONLY)]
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
    /// Worker threads, each owning a share of the vehicles (default: available cores).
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
    /// At the vehicle limit, seconds a resident vehicle must have been idle
    /// for a new one to displace it (default 10).
    #[arg(long, value_name = "SECS")]
    pub displace_after: Option<f64>,
    /// Seconds a sample's time may be ahead of this host's clock before it
    /// is rejected as future_time (default 300).
    #[arg(long, value_name = "SECS")]
    pub max_clock_skew: Option<f64>,
    /// Seconds a sample may go back in time before it counts as a clock
    /// reset that restarts the vehicle's track (default 10).
    #[arg(long, value_name = "SECS")]
    pub clock_reset_after: Option<f64>,
    /// Intake key expression, to serve a part of the fleet (default
    /// PREFIX/v1/vehicles/*/samples).
    #[arg(long, value_name = "KEYEXPR")]
    pub intake: Option<String>,
    /// The deployment's shard count S for the shard keys: a vehicle's shard is
    /// fnv1a64(id) mod S; the same in every instance and gateway (default 256).
    #[arg(long, value_name = "S")]
    pub shard_count: Option<u32>,
    /// The shards this instance serves on the shard keys: all (default), A-B,
    /// A or i/N (the i-th of N near-equal blocks), several joined by `,`.
    #[arg(long, value_name = "SET")]
    pub shards: Option<String>,
    /// Sample batches queued per worker before intake waits (default 1024).
    #[arg(long, value_name = "N")]
    pub queue_capacity: Option<usize>,
    /// Seconds a shutdown keeps processing queued sample batches; the rest
    /// is stored with the checkpoints and processed at the next start (default 8).
    #[arg(long, value_name = "SECS")]
    pub drain_timeout: Option<f64>,
    /// What intake does when a worker's queue is full: block (default;
    /// publishers are slowed down, nothing is lost) or drop (counted as
    /// queue_full).
    #[arg(long, value_name = "POLICY")]
    pub overload: Option<String>,
    /// Largest payload decoded, bytes (default 1048576).
    #[arg(long, value_name = "BYTES")]
    pub max_payload: Option<usize>,
    /// Largest number of samples in one batch (default 10000).
    #[arg(long, value_name = "N")]
    pub max_batch: Option<usize>,
    /// Seconds between two log lines for the same kind of rejected input
    /// (default 1).
    #[arg(long, value_name = "SECS")]
    pub log_interval: Option<f64>,
    /// Zenoh's adaptive batching of small messages (default true); false
    /// sends each message at once, at a large cost in messages per second.
    #[arg(long, value_name = "BOOL")]
    pub batching: Option<bool>,
    /// Serve Prometheus GET /metrics and the /livez and /readyz probes over
    /// HTTP on this address, e.g. 127.0.0.1:9464 (default: no endpoint).
    #[arg(long, value_name = "ADDR")]
    pub metrics_listen: Option<SocketAddr>,
    /// This service's TLS certificate (PEM), for tls/ endpoints (tls.certificate).
    #[arg(long, value_name = "FILE.pem")]
    pub tls_certificate: Option<PathBuf>,
    /// The private key of --tls-certificate (PEM, unencrypted; tls.private_key).
    #[arg(long, value_name = "FILE.key")]
    pub tls_private_key: Option<PathBuf>,
    /// CA certificate(s) that signed the clients' (with --mtls) and the
    /// routers' certificates (tls.root_ca_certificate).
    #[arg(long, value_name = "FILE.pem")]
    pub tls_root_ca: Option<PathBuf>,
    /// Mutual TLS: only clients presenting a certificate signed by
    /// --tls-root-ca get in (default false; tls.mtls).
    #[arg(long, value_name = "BOOL")]
    pub mtls: Option<bool>,
    /// When connecting over TLS, check that the router's certificate names
    /// the host (default true; tls.verify_name).
    #[arg(long, value_name = "BOOL")]
    pub tls_verify_name: Option<bool>,
    /// File of user:password lines, the users allowed to connect; every
    /// client must then authenticate (auth.users_file).
    #[arg(long, value_name = "FILE")]
    pub users_file: Option<PathBuf>,
    /// User the service presents when it connects to a router (auth.user).
    #[arg(long, value_name = "NAME")]
    pub user: Option<String>,
    /// File whose first line is --user's password (auth.password_file).
    #[arg(long, value_name = "FILE")]
    pub password_file: Option<PathBuf>,
    /// Access control by role: a JSON5 file with Zenoh's access_control
    /// section (written by `sideslip acl`), enforced by the embedded router.
    #[arg(long, value_name = "FILE.json5")]
    pub access_control: Option<PathBuf>,
    /// The fleet file (vehicle_id,gateway lines, as for `sideslip acl
    /// --fleet`): an entry of a fleet batch on a gateway's key
    /// PREFIX/v1/shards/{s}/samples/GATEWAY for a vehicle the file does not
    /// list under GATEWAY, and every entry on the plain
    /// PREFIX/v1/shards/{s}/samples, is rejected as not_owned (default: no
    /// check).
    #[arg(long, value_name = "FLEET.csv")]
    pub fleet: Option<PathBuf>,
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
        if let Some(v) = &self.db {
            config.db.clone_from(v);
        }
        if self.instance.is_some() {
            config.instance.clone_from(&self.instance);
        }
        if self.intake.is_some() {
            config.intake.clone_from(&self.intake);
        }
        if let Some(v) = &self.shards {
            config.shards.clone_from(v);
        }
        if self.metrics_listen.is_some() {
            config.metrics_listen = self.metrics_listen;
        }
        self.security(&mut config);
        if self.access_control.is_some() {
            config.access_control.clone_from(&self.access_control);
        }
        if self.fleet.is_some() {
            config.fleet.clone_from(&self.fleet);
        }
        if let Some(v) = &self.overload {
            config.overload = v
                .parse()
                .map_err(|e: ServeConfigError| format!("--overload: {}", e.message))?;
        }
        // The flags that are plain numbers or booleans: each replaces the
        // file's value when given.
        macro_rules! given {
            ($($option:ident),*) => {
                $(if let Some(v) = self.$option {
                    config.$option = v;
                })*
            };
        }
        given!(
            workers,
            checkpoint_period,
            max_vehicles,
            idle_timeout,
            displace_after,
            max_clock_skew,
            clock_reset_after,
            shard_count,
            queue_capacity,
            drain_timeout,
            max_payload,
            max_batch,
            log_interval,
            batching
        );
        config.validate().map_err(|e| e.to_string())?;
        Ok(config)
    }
}

impl Args {
    /// The TLS and user/password flags over the file's `[tls]` and
    /// `[auth]`.
    fn security(&self, config: &mut ServeConfig) {
        let (tls, auth) = (&mut config.tls, &mut config.auth);
        for (flag, option) in [
            (&self.tls_certificate, &mut tls.certificate),
            (&self.tls_private_key, &mut tls.private_key),
            (&self.tls_root_ca, &mut tls.root_ca_certificate),
            (&self.users_file, &mut auth.users_file),
            (&self.password_file, &mut auth.password_file),
        ] {
            if flag.is_some() {
                option.clone_from(flag);
            }
        }
        if self.user.is_some() {
            auth.user.clone_from(&self.user);
        }
        if let Some(v) = self.mtls {
            tls.mtls = v;
        }
        if let Some(v) = self.tls_verify_name {
            tls.verify_name = v;
        }
    }
}

/// Waits for SIGINT or SIGTERM.
/// Waits for SIGINT or SIGTERM (Ctrl-C elsewhere); the signal's name.
pub async fn terminated() -> Result<&'static str, String> {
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

/// Logs to stderr at `RUST_LOG` (default `info`) and starts the
/// multi-thread runtime: the set-up of the long-running Zenoh commands
/// (`serve`, `router`).
pub fn logged_runtime() -> Result<tokio::runtime::Runtime, String> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let config = args.config()?;
    let runtime = logged_runtime()?;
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

#[cfg(test)]
mod tests {
    use clap::Args as _;

    use super::*;

    /// Every option of the service's TOML file is a flag, or is named in
    /// `--help` with the pointer to deploy/sideslip.toml, and that file
    /// lists it.
    #[test]
    fn every_file_option_is_a_flag_or_named_in_the_help() {
        let help = Args::augment_args(clap::Command::new("serve"))
            .render_long_help()
            .to_string();
        assert!(help.contains("deploy/sideslip.toml"), "{help}");
        let deploy = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sideslip.toml"))
            .expect("deploy/sideslip.toml is readable");
        let options = serde_json::to_value(ServeConfig::default()).expect("the config serialises");
        let options = options.as_object().expect("the config is a table");
        assert!(options.len() > 20, "{options:?}");
        for name in options.keys() {
            let flag = format!("--{}", name.replace('_', "-"));
            let table = format!("[{name}]");
            assert!(
                help.contains(&flag) || help.contains(&table),
                "`{name}` is neither a flag nor named in --help"
            );
            assert!(
                deploy.contains(&format!("{name} ="))
                    || deploy.contains(&format!("# {name} ="))
                    || deploy.contains(&table),
                "deploy/sideslip.toml does not list `{name}`"
            );
        }
    }

    #[test]
    fn flags_override_the_file_s_options() {
        let args = Args::augment_args(clap::Command::new("serve"))
            .try_get_matches_from([
                "serve",
                "--overload",
                "drop",
                "--max-batch",
                "7",
                "--displace-after",
                "3",
                "--metrics-listen",
                "127.0.0.1:9464",
            ])
            .expect("the flags parse");
        let args = <Args as clap::FromArgMatches>::from_arg_matches(&args).expect("the flags convert");
        let config = args.config().expect("a valid config");
        assert_eq!(config.overload, sideslip_service::serve::config::Overload::Drop);
        assert_eq!(config.max_batch, 7);
        assert_eq!(config.displace_after, 3.0);
        assert_eq!(
            config.metrics_listen,
            Some(SocketAddr::from(([127, 0, 0, 1], 9464)))
        );
        let bad = Args::augment_args(clap::Command::new("serve"))
            .try_get_matches_from(["serve", "--overload", "shed"])
            .expect("the flags parse");
        let bad = <Args as clap::FromArgMatches>::from_arg_matches(&bad).expect("the flags convert");
        assert!(bad.config().unwrap_err().contains("use block or drop"));
    }
}
