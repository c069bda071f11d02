//! The command line: global flags (where the service is, output format)
//! and one subcommand per task. Each command's own arguments live with the
//! command in `commands/`.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use sideslip_client::proto::security::{read_password_file, Credentials, TlsConfig};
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
    /// CA certificate (PEM) that signed the service's certificate, for
    /// tls/ endpoints (default: the Web PKI roots).
    #[arg(long, value_name = "FILE.pem", global = true)]
    pub tls_root_ca: Option<PathBuf>,
    /// This client's certificate (PEM), for a service with mTLS.
    #[arg(long, value_name = "FILE.pem", global = true, requires = "tls_private_key")]
    pub tls_certificate: Option<PathBuf>,
    /// The private key of --tls-certificate (PEM, unencrypted).
    #[arg(long, value_name = "FILE.key", global = true, requires = "tls_certificate")]
    pub tls_private_key: Option<PathBuf>,
    /// Do not check that the service's certificate names the host
    /// connected to (tests only).
    #[arg(long, global = true)]
    pub tls_no_verify_name: bool,
    /// User to present to a service with a users file.
    #[arg(long, value_name = "NAME", global = true, requires = "password_file")]
    pub user: Option<String>,
    /// File whose first line is --user's password.
    #[arg(long, value_name = "FILE", global = true, requires = "user")]
    pub password_file: Option<PathBuf>,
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
    /// The client configuration these flags describe; the error names an
    /// unusable password file or user name. (The TLS files are checked when
    /// the client connects.)
    pub fn client_config(&self) -> Result<ClientConfig, String> {
        let credentials = match (&self.user, &self.password_file) {
            (Some(user), Some(path)) => {
                let password = read_password_file(path).map_err(|e| e.to_string())?;
                Some(Credentials::new(user, password).map_err(|e| e.to_string())?)
            }
            _ => None,
        };
        Ok(ClientConfig {
            endpoints: self.connect.clone(),
            // The value parser admits only the two names.
            mode: self.mode.parse().unwrap_or(Mode::Client),
            prefix: self.prefix.clone(),
            codec: match self.codec {
                WireCodec::Postcard => Codec::Postcard,
                WireCodec::Json => Codec::Json,
            },
            query_timeout: self.timeout,
            tls: TlsConfig {
                root_ca_certificate: self.tls_root_ca.clone(),
                certificate: self.tls_certificate.clone(),
                private_key: self.tls_private_key.clone(),
                mtls: false,
                verify_name: !self.tls_no_verify_name,
            },
            credentials,
            publisher_cache: sideslip_client::config::DEFAULT_PUBLISHER_CACHE,
        })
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
        let config = cli.global.client_config().expect("a valid config");
        assert_eq!(config.endpoints, ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001"]);
        assert_eq!(config.mode, Mode::Peer);
        assert_eq!(config.prefix.as_str(), "fleet/eu");
        assert_eq!(config.query_timeout, Duration::from_millis(500));
        assert_eq!(config.codec, Codec::Json);
    }

    #[test]
    fn defaults_match_the_service_defaults() {
        let cli = Cli::try_parse_from(["sideslip-client", "status"]).expect("valid");
        assert_eq!(cli.global.client_config(), Ok(ClientConfig::default()));
    }

    #[test]
    fn tls_and_password_flags_build_the_client_config() {
        let dir = std::env::temp_dir().join(format!("sideslip-client-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let password = dir.join("password");
        std::fs::write(&password, "s3cret\n").expect("write the password file");
        let password = password.to_string_lossy().into_owned();
        let args = [
            "sideslip-client",
            "status",
            "--connect",
            "tls/127.0.0.1:7447",
            "--tls-root-ca",
            "ca.pem",
            "--tls-certificate",
            "me.pem",
            "--tls-private-key",
            "me.key",
            "--user",
            "fleet",
            "--password-file",
            &password,
        ];
        let config = Cli::try_parse_from(args)
            .expect("valid")
            .global
            .client_config()
            .expect("valid");
        assert_eq!(
            config.tls.root_ca_certificate.as_deref(),
            Some(std::path::Path::new("ca.pem"))
        );
        assert_eq!(
            config.tls.private_key.as_deref(),
            Some(std::path::Path::new("me.key"))
        );
        assert_eq!(
            config.credentials,
            Some(Credentials::new("fleet", "s3cret").expect("valid"))
        );
        let missing = [
            "sideslip-client",
            "status",
            "--user",
            "fleet",
            "--password-file",
            "/nonexistent/pw",
        ];
        let error = Cli::try_parse_from(missing)
            .expect("valid")
            .global
            .client_config()
            .unwrap_err();
        assert!(
            error.contains("/nonexistent/pw") && error.contains("no such file"),
            "{error}"
        );
        // A certificate without its key, a user without a password: usage errors.
        for args in [
            &["sideslip-client", "status", "--tls-certificate", "me.pem"][..],
            &["sideslip-client", "status", "--user", "fleet"],
        ] {
            assert_eq!(Cli::try_parse_from(args).unwrap_err().exit_code(), 2, "{args:?}");
        }
        std::fs::remove_dir_all(&dir).expect("remove the directory");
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
