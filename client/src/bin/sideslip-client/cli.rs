//! The command line: global flags (where the service is, output format)
//! and one subcommand per task. Each command's own arguments live with the
//! command in `commands/`.

use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use sideslip_client::{ClientConfig, Codec, Mode, Prefix, DEFAULT_ENDPOINT};

use crate::commands;
use crate::failure::EXIT_CODES;

/// Command-line client of the sideslip vehicle-state estimation service.
///
/// Talks to `sideslip serve` over Zenoh (multicast scouting off; give the
/// router's endpoint with --connect).
#[derive(Debug, Parser)]
#[command(name = "sideslip-client", version, after_help = EXIT_CODES)]
pub struct Cli {
    /// Where the service is and how to print.
    #[command(flatten)]
    pub global: Global,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Flags accepted by every command.
#[derive(Debug, Args)]
pub struct Global {
    /// Zenoh endpoint of the service's router; repeat (or separate with
    /// commas) for several.
    #[arg(long = "connect", value_name = "ENDPOINT", global = true, value_delimiter = ',',
          default_value = DEFAULT_ENDPOINT)]
    pub connect: Vec<String>,
    /// Zenoh mode of the client session.
    #[arg(long, value_name = "MODE", global = true, default_value = "client",
          value_parser = ["client", "peer"])]
    pub mode: String,
    /// Key prefix of the service (its --prefix).
    #[arg(long, value_name = "PREFIX", global = true, default_value = "sideslip")]
    pub prefix: Prefix,
    /// Print JSON (one object per line for streams) instead of text.
    #[arg(long, global = true)]
    pub json: bool,
    /// Query timeout, seconds.
    #[arg(long, value_name = "SECS", global = true, default_value = "5", value_parser = parse_seconds)]
    pub timeout: Duration,
    /// Payload codec on the wire.
    #[arg(long, value_name = "CODEC", global = true, value_enum, default_value_t = WireCodec::Postcard)]
    pub codec: WireCodec,
}

/// The payload codecs, as command-line values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WireCodec {
    /// postcard (compact binary, the default).
    Postcard,
    /// JSON.
    Json,
}

impl Global {
    /// The client configuration these flags describe.
    pub fn client_config(&self) -> ClientConfig {
        ClientConfig {
            endpoints: self.connect.clone(),
            // The value parser admits only the two names.
            mode: self.mode.parse().unwrap_or(Mode::Client),
            prefix: self.prefix.clone(),
            codec: match self.codec {
                WireCodec::Postcard => Codec::Postcard,
                WireCodec::Json => Codec::Json,
            },
            query_timeout: self.timeout,
            publisher_cache: sideslip_client::config::DEFAULT_PUBLISHER_CACHE,
        }
    }
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Replay a sample log (CSV, many vehicles) to the service.
    Replay(commands::replay::ReplayArgs),
    /// Print estimates (and events) live.
    Watch(commands::watch::WatchArgs),
    /// Show the latest state of one vehicle or of all vehicles.
    State(commands::state::StateArgs),
    /// Read or change a vehicle's configuration.
    Config(commands::config::ConfigArgs),
    /// Show the status of every service instance.
    Status(commands::status::StatusArgs),
}

/// Parses a positive, finite number of seconds.
pub fn parse_seconds(text: &str) -> Result<Duration, String> {
    let secs: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if secs.is_nan() || secs <= 0.0 {
        return Err(format!("`{text}`: give a positive number of seconds"));
    }
    Duration::try_from_secs_f64(secs).map_err(|_| format!("`{text}` seconds is out of range"))
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::*;

    #[test]
    fn the_command_line_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn global_flags_build_the_client_config() {
        let cli = Cli::try_parse_from([
            "sideslip-client",
            "state",
            "car-1",
            "--connect",
            "tcp/127.0.0.1:9000,tcp/127.0.0.1:9001",
            "--mode",
            "peer",
            "--prefix",
            "fleet/eu",
            "--timeout",
            "0.5",
            "--codec",
            "json",
        ])
        .expect("valid command line");
        let config = cli.global.client_config();
        assert_eq!(config.endpoints, ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001"]);
        assert_eq!(config.mode, Mode::Peer);
        assert_eq!(config.prefix.as_str(), "fleet/eu");
        assert_eq!(config.query_timeout, Duration::from_millis(500));
        assert_eq!(config.codec, Codec::Json);
    }

    #[test]
    fn defaults_match_the_service_defaults() {
        let cli = Cli::try_parse_from(["sideslip-client", "status"]).expect("valid");
        assert_eq!(cli.global.client_config(), ClientConfig::default());
    }

    #[test]
    fn bad_global_values_are_usage_errors() {
        for args in [
            &["sideslip-client", "--prefix", "a/*", "status"][..],
            &["sideslip-client", "--timeout", "0", "status"],
            &["sideslip-client", "--timeout", "soon", "status"],
            &["sideslip-client", "--mode", "router", "status"],
            &["sideslip-client", "state", "bad/id"],
        ] {
            let err = Cli::try_parse_from(args).unwrap_err();
            assert_eq!(err.exit_code(), 2, "{args:?}");
        }
    }

    #[test]
    fn parse_seconds_accepts_fractions_and_rejects_nonsense() {
        assert_eq!(parse_seconds("2"), Ok(Duration::from_secs(2)));
        assert_eq!(parse_seconds("0.25"), Ok(Duration::from_millis(250)));
        assert!(parse_seconds("-1").is_err());
        assert!(parse_seconds("NaN").is_err());
        assert!(parse_seconds("inf").is_err());
    }
}
