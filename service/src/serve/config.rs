//! The service's configuration: every option of `sideslip serve`, its
//! default, its TOML form (`deploy/sideslip.toml` shows them all) and its
//! validation.
//!
//! Precedence (SPEC §8.2): command-line flags override the TOML file,
//! which overrides these defaults. Unknown TOML keys are an error, so a typo
//! is never silently ignored.
//!
//! ```
//! use sideslip_service::serve::{Mode, ServeConfig};
//! let config = ServeConfig::from_toml_str(r#"
//!     mode = "router"
//!     listen = ["tcp/127.0.0.1:7447"]
//!     workers = 2
//!     checkpoint_period = 5.0
//!     [filter]
//!     kind = "ckf"
//! "#).unwrap();
//! assert_eq!(config.mode, Mode::Router);
//! assert_eq!(config.workers, 2);
//! config.validate().unwrap();
//! let typo = ServeConfig::from_toml_str("wokers = 2").unwrap_err();
//! assert!(typo.to_string().contains("wokers"));
//! ```

use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use sideslip_proto::security::{AuthConfig, TlsConfig};
use sideslip_proto::{FilterConfig, ShardSet, VehicleParamsConfig};

/// How the service's Zenoh session joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// An embedded router listening on `listen` (the default): vehicles and
    /// clients connect straight to the service, no `zenohd` needed.
    #[default]
    Router,
    /// A peer: listens on `listen` and connects to `connect`.
    Peer,
    /// A client of the routers in `connect` (`listen` is not used).
    Client,
}

impl Mode {
    /// The Zenoh mode name: `router`, `peer` or `client`.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Router => "router",
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Mode {
    type Err = ServeConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        by_name(
            "mode",
            s,
            &[
                ("router", Mode::Router),
                ("peer", Mode::Peer),
                ("client", Mode::Client),
            ],
        )
    }
}

/// The value named `name` among `choices`, or an error for `option` that
/// lists them.
fn by_name<T: Copy>(option: &str, name: &str, choices: &[(&str, T)]) -> Result<T, ServeConfigError> {
    match choices.iter().find(|(n, _)| *n == name) {
        Some((_, value)) => Ok(*value),
        None => {
            let names: Vec<&str> = choices.iter().map(|(n, _)| *n).collect();
            let list = match names.split_last() {
                Some((last, [])) => (*last).to_owned(),
                Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
                None => String::new(),
            };
            Err(ServeConfigError::new(
                option,
                format!("unknown {option} `{name}`; use {list}"),
            ))
        }
    }
}

/// What intake does when a worker's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Overload {
    /// Wait for room (the default): the Zenoh callback blocks, so Zenoh's
    /// congestion control slows the publishers down. Nothing is lost.
    #[default]
    Block,
    /// Drop the batch, count each of its samples as `queue_full` and put a
    /// `sample_rejected` event: for deployments that prefer fresh data over
    /// complete data. Never silent.
    Drop,
}

impl std::str::FromStr for Overload {
    type Err = ServeConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        by_name(
            "overload",
            s,
            &[("block", Overload::Block), ("drop", Overload::Drop)],
        )
    }
}

/// Every option of the service. `Default` gives the same defaults as the
/// command line; the fields are public and the TOML file uses the same
/// names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// Zenoh session mode (default `router`: an embedded router).
    pub mode: Mode,
    /// Endpoints to listen on in router and peer mode (default
    /// `["tcp/127.0.0.1:7447"]`); not used in client mode.
    pub listen: Vec<String>,
    /// Endpoints to connect to (routers or peers); required in client mode.
    pub connect: Vec<String>,
    /// Key prefix (default `sideslip`), see `docs/PROTOCOL.md` §2.
    pub prefix: String,
    /// Instance name for the status key and the liveliness token; default
    /// `{hostname}-{pid}`.
    pub instance: Option<String>,
    /// Worker threads, each owning a share of the vehicles (default: the
    /// available cores).
    pub workers: usize,
    /// The redb database of filter checkpoints (default
    /// `sideslip-state.redb` in the working directory).
    pub db: PathBuf,
    /// Seconds between checkpoints of every changed filter (default 5).
    pub checkpoint_period: f64,
    /// Largest number of vehicles held in memory (default 100 000).
    pub max_vehicles: usize,
    /// Seconds without a sample after which a vehicle is checkpointed and
    /// dropped from memory (default 600; 0 = never).
    pub idle_timeout: f64,
    /// At `max_vehicles`, a new vehicle displaces its worker's least recently
    /// active vehicle if that one has been idle at least this many seconds
    /// (default 10); otherwise the new vehicle is rejected as
    /// `vehicle_limit`.
    pub displace_after: f64,
    /// Seconds a sample's `t_us` (µs since the Unix epoch) may be ahead of
    /// this host's clock; a later one is rejected as `future_time` (default
    /// 300, `docs/PROTOCOL.md` §4.1).
    pub max_clock_skew: f64,
    /// Seconds a sample may be older than its vehicle's last one and still
    /// be `out_of_order`; an older one is a clock reset (a reboot) and
    /// restarts the vehicle's track (default 10).
    pub clock_reset_after: f64,
    /// Intake key expression (default `{prefix}/v1/vehicles/*/samples`).
    /// Set it to serve a partition, e.g. `sideslip/v1/vehicles/eu-$*/samples`;
    /// the state and config queryables cover the same partition.
    pub intake: Option<String>,
    /// The deployment's shard count S (`docs/PROTOCOL.md` §15): vehicle
    /// `id` belongs to shard `fnv1a64(id) mod S`. Every instance and every
    /// gateway of a deployment uses the same (default 256).
    pub shard_count: u32,
    /// The shards this instance serves on the shard keys, out of
    /// `shard_count`: `all` (default), `A-B`, `A` or `i/N` (the i-th of N
    /// near-equal blocks), several joined by `,`. The per-vehicle keys are
    /// served as before, whatever this says.
    pub shards: String,
    /// Sample batches queued per worker before intake waits (default 1024).
    pub queue_capacity: usize,
    /// Seconds a shutdown keeps processing the sample batches still queued
    /// (default 8, within systemd's and Kubernetes' usual 10–30 s); the
    /// batches left after that are stored with the checkpoints and
    /// processed first at the next start.
    pub drain_timeout: f64,
    /// What intake does when a worker's queue is full (default `block`).
    pub overload: Overload,
    /// Largest payload decoded, bytes (default 1 MiB).
    pub max_payload: usize,
    /// Largest number of samples in one batch (default 10 000).
    pub max_batch: usize,
    /// Seconds between two log lines for the same kind of rejected input;
    /// the lines in between are counted and reported (default 1).
    pub log_interval: f64,
    /// Zenoh's adaptive batching of small messages on the service's links
    /// (default true, as in Zenoh). Batching gives the most messages per
    /// second; turning it off sends each message at once, at a large cost in
    /// messages per second, for a latency gain that depends on the machine
    /// (`docs/PERFORMANCE.md`, service load benchmark). Publishers set the
    /// same in their own Zenoh config for their hop.
    pub batching: bool,
    /// Address of the HTTP endpoint for Prometheus `/metrics` and the
    /// `/livez` and `/readyz` probes, e.g. `127.0.0.1:9464` (default: none,
    /// no endpoint; `docs/DEPLOY.md`, "Metrics and probes").
    pub metrics_listen: Option<SocketAddr>,
    /// TLS of the service's `tls/` endpoints (`[tls]`: certificate, key,
    /// root CA, mTLS; `docs/DEPLOY.md`, "TLS, step by step"). Checked
    /// before the session opens.
    pub tls: TlsConfig,
    /// Access control by role: a JSON5 file with the `access_control`
    /// section of a Zenoh config (`sideslip acl` writes one), enforced by
    /// the embedded router on every link (router or peer mode; default:
    /// none, no access control). `docs/DEPLOY.md`, "Access control by role".
    pub access_control: Option<PathBuf>,
    /// The fleet file (`FLEET.csv`, the one `sideslip acl --fleet` reads:
    /// which gateway owns which vehicle). With it, an entry of a fleet batch
    /// on a gateway's key `…/shards/{s}/samples/{gateway}` whose vehicle the
    /// file does not list under that gateway, and every entry of a batch on
    /// the plain `…/shards/{s}/samples`, is rejected as `not_owned`
    /// (`docs/PROTOCOL.md` §15.1). Read at start. Default: none, no check.
    pub fleet: Option<PathBuf>,
    /// User/password authentication (`[auth]`): the users file of the
    /// clients allowed in, the user and password file the service presents
    /// to a router.
    pub auth: AuthConfig,
    /// Default vehicle parameters for vehicles without their own config
    /// (unset fields: the estimator's defaults).
    pub vehicle: VehicleParamsConfig,
    /// Default filter settings for vehicles without their own config
    /// (unset fields: the estimator's defaults).
    pub filter: FilterConfig,
}

/// The default number of workers: the available cores.
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Router,
            listen: vec!["tcp/127.0.0.1:7447".to_owned()],
            connect: Vec::new(),
            prefix: sideslip_proto::keys::DEFAULT_PREFIX.to_owned(),
            instance: None,
            workers: default_workers(),
            db: PathBuf::from("sideslip-state.redb"),
            checkpoint_period: 5.0,
            max_vehicles: 100_000,
            idle_timeout: 600.0,
            displace_after: 10.0,
            max_clock_skew: 300.0,
            clock_reset_after: 10.0,
            intake: None,
            shard_count: sideslip_proto::DEFAULT_SHARD_COUNT,
            shards: "all".to_owned(),
            queue_capacity: 1024,
            drain_timeout: 8.0,
            overload: Overload::Block,
            max_payload: sideslip_proto::codec::DEFAULT_MAX_PAYLOAD,
            max_batch: sideslip_proto::codec::DEFAULT_MAX_BATCH,
            log_interval: 1.0,
            batching: true,
            metrics_listen: None,
            tls: TlsConfig::default(),
            access_control: None,
            fleet: None,
            auth: AuthConfig::default(),
            vehicle: VehicleParamsConfig::default(),
            filter: FilterConfig::default(),
        }
    }
}

/// An option with a value that cannot be used: the option, what is wrong
/// and what is allowed, and the underlying error if there is one.
#[derive(Debug, Clone)]
pub struct ServeConfigError {
    /// The option, as named in the TOML file (`checkpoint_period`, …).
    pub option: String,
    /// What is wrong and what is allowed.
    pub message: String,
    source: Option<Arc<dyn std::error::Error + Send + Sync>>,
}

impl ServeConfigError {
    /// A new error for `option`.
    pub fn new(option: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            option: option.into(),
            message: message.into(),
            source: None,
        }
    }

    /// A new error for `option` caused by `source` (whose text the message
    /// should not repeat).
    pub fn caused_by(
        option: impl Into<String>,
        message: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self {
            source: Some(Arc::new(source)),
            ..Self::new(option, message)
        }
    }
}

impl PartialEq for ServeConfigError {
    fn eq(&self, other: &Self) -> bool {
        self.option == other.option && self.message == other.message
    }
}

impl Eq for ServeConfigError {}

impl fmt::Display for ServeConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "option `{}`: {}", self.option, self.message)?;
        if let Some(source) = &self.source {
            write!(f, " ({source})")?;
        }
        Ok(())
    }
}

impl std::error::Error for ServeConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.source
            .as_deref()
            .map(|e| e as &(dyn std::error::Error + 'static))
    }
}

/// A configuration file (or TOML text) that cannot be loaded.
#[derive(Debug)]
pub enum ConfigFileError {
    /// The file could not be read.
    Read {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// The text is not TOML, or names an option that does not exist, or
    /// gives an option a value of the wrong type.
    Parse {
        /// The file (`None` for text not read from a file).
        path: Option<PathBuf>,
        /// Where in the text, 1-based line and column, when TOML knows.
        position: Option<(usize, usize)>,
        /// What TOML said.
        source: Box<toml::de::Error>,
    },
}

impl ConfigFileError {
    fn parse(path: Option<&Path>, text: &str, source: toml::de::Error) -> Self {
        let position = source.span().map(|span| {
            let before = &text.as_bytes()[..span.start.min(text.len())];
            let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
            let column = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
            (line, column)
        });
        Self::Parse {
            path: path.map(Path::to_owned),
            position,
            source: Box::new(source),
        }
    }
}

impl fmt::Display for ConfigFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigFileError::Read { path, source } => write!(
                f,
                "cannot read the config file {}: {source}; check the path given to --config",
                path.display()
            ),
            ConfigFileError::Parse {
                path,
                position,
                source,
            } => {
                match path {
                    Some(path) => write!(f, "invalid config file {}", path.display())?,
                    None => f.write_str("invalid config")?,
                }
                if let Some((line, column)) = position {
                    write!(f, ", line {line}, column {column}")?;
                }
                write!(
                    f,
                    ": {}; deploy/sideslip.toml lists every option with its default",
                    source.message().trim_end()
                )
            }
        }
    }
}

impl std::error::Error for ConfigFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigFileError::Read { source, .. } => Some(source),
            ConfigFileError::Parse { source, .. } => Some(source.as_ref()),
        }
    }
}

fn seconds(option: &str, value: f64, min: f64, max: f64) -> Result<(), ServeConfigError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ServeConfigError::new(
            option,
            format!("{value} s is out of range; give seconds between {min} and {max}"),
        ))
    }
}

fn count(option: &str, value: usize, min: usize, max: usize) -> Result<(), ServeConfigError> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ServeConfigError::new(
            option,
            format!("{value} is out of range; give a number between {min} and {max}"),
        ))
    }
}

impl ServeConfig {
    /// Parses a TOML document (every field optional; unknown keys are an
    /// error). The result is not validated yet: see [`ServeConfig::validate`].
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigFileError> {
        toml::from_str(text).map_err(|e| ConfigFileError::parse(None, text, e))
    }

    /// Reads and parses a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        toml::from_str(&text).map_err(|e| ConfigFileError::parse(Some(path), &text, e))
    }

    /// Checks every option; the error names the first bad one and its
    /// allowed range. Key expressions and the default vehicle config are
    /// checked when the server starts (they need the key and estimator
    /// rules), with the same kind of message.
    pub fn validate(&self) -> Result<(), ServeConfigError> {
        if self.mode == Mode::Client && self.connect.is_empty() {
            return Err(ServeConfigError::new(
                "connect",
                "client mode needs at least one endpoint to connect to, e.g. tcp/127.0.0.1:7447",
            ));
        }
        if self.mode != Mode::Client && self.listen.is_empty() && self.connect.is_empty() {
            return Err(ServeConfigError::new(
                "listen",
                "give at least one endpoint to listen on or to connect to, e.g. tcp/127.0.0.1:7447",
            ));
        }
        for (option, endpoints) in [("listen", &self.listen), ("connect", &self.connect)] {
            if let Some(bad) = endpoints
                .iter()
                .find(|e| !e.contains('/') || e.trim() != e.as_str())
            {
                return Err(ServeConfigError::new(
                    option,
                    format!("`{bad}` is not an endpoint; write PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"),
                ));
            }
        }
        count("workers", self.workers, 1, 1024)?;
        seconds("checkpoint_period", self.checkpoint_period, 0.01, 86_400.0)?;
        count("max_vehicles", self.max_vehicles, 1, 100_000_000)?;
        if self.idle_timeout != 0.0 {
            seconds("idle_timeout", self.idle_timeout, 0.01, 31_536_000.0)?;
        }
        seconds("displace_after", self.displace_after, 0.0, 31_536_000.0)?;
        seconds("max_clock_skew", self.max_clock_skew, 0.0, 31_536_000.0)?;
        seconds("clock_reset_after", self.clock_reset_after, 0.001, 31_536_000.0)?;
        self.shard_set()?;
        count("queue_capacity", self.queue_capacity, 1, 1_000_000)?;
        seconds("drain_timeout", self.drain_timeout, 0.0, 3600.0)?;
        count("max_payload", self.max_payload, 64, 1 << 30)?;
        count("max_batch", self.max_batch, 1, 10_000_000)?;
        seconds("log_interval", self.log_interval, 0.0, 3600.0)?;
        if self.access_control.is_some() && self.mode == Mode::Client {
            return Err(ServeConfigError::new(
                "access_control",
                "in client mode the router the service connects to enforces access control: \
                 put the section in that router's config (e.g. deploy/zenohd.json5)",
            ));
        }
        if self.db.as_os_str().is_empty() {
            return Err(ServeConfigError::new(
                "db",
                "give a file path for the checkpoint database",
            ));
        }
        self.credentials()?;
        sideslip_proto::security::check_tls(&self.tls, self.listened(), &self.connect).map_err(security)
    }

    /// The endpoints listened on: none in client mode.
    pub fn listened(&self) -> &[String] {
        match self.mode {
            Mode::Client => &[],
            Mode::Router | Mode::Peer => &self.listen,
        }
    }

    /// The users file checked and the password read: the credentials the
    /// service presents when it connects, if `auth.user` is set.
    pub fn credentials(&self) -> Result<Option<sideslip_proto::security::Credentials>, ServeConfigError> {
        self.auth.resolve().map_err(security)
    }

    /// The served shards, `shards` out of `shard_count`.
    pub fn shard_set(&self) -> Result<ShardSet, ServeConfigError> {
        let max = sideslip_proto::shards::MAX_SHARD_COUNT;
        if !(1..=max).contains(&self.shard_count) {
            return Err(ServeConfigError::new(
                "shard_count",
                format!(
                    "{} is out of range; give a number between 1 and {max}, the same in every instance and gateway",
                    self.shard_count
                ),
            ));
        }
        ShardSet::parse(&self.shards, self.shard_count).map_err(|e| {
            ServeConfigError::caused_by("shards", format!("`{}` is not a shard set", self.shards), e)
        })
    }

    /// `checkpoint_period` as a duration.
    pub fn checkpoint_interval(&self) -> Duration {
        Duration::from_secs_f64(self.checkpoint_period)
    }

    /// `idle_timeout` as a duration; `None` if vehicles are never evicted
    /// for idleness.
    pub fn idle_duration(&self) -> Option<Duration> {
        (self.idle_timeout > 0.0).then(|| Duration::from_secs_f64(self.idle_timeout))
    }
}

/// A security option's error as an option error: the TOML key, and the
/// message naming the file.
fn security(e: sideslip_proto::security::SecurityError) -> ServeConfigError {
    ServeConfigError::new(e.key(), e.to_string())
}

/// The default instance name: `{hostname}-{pid}`, with every character
/// outside `[A-Za-z0-9._-]` replaced by `-`.
pub fn default_instance() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "sideslip".to_owned());
    let host: String = host
        .chars()
        .take(100)
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect();
    format!("{host}-{}", std::process::id())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_contract() {
        let c = ServeConfig::default();
        c.validate().unwrap();
        assert_eq!(c.mode, Mode::Router);
        assert_eq!(c.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(c.prefix, "sideslip");
        assert_eq!(c.db, PathBuf::from("sideslip-state.redb"));
        assert!(sideslip_proto::InstanceId::new(default_instance()).is_ok());
    }

    #[test]
    fn every_option_round_trips_through_toml() {
        let mut c = ServeConfig {
            instance: Some("node-1".into()),
            intake: Some("sideslip/v1/vehicles/eu-$*/samples".into()),
            shard_count: 64,
            shards: "0-15,1/2".into(),
            overload: Overload::Drop,
            metrics_listen: Some("0.0.0.0:9464".parse().unwrap()),
            access_control: Some("/etc/sideslip/acl.json5".into()),
            fleet: Some("/etc/sideslip/fleet.csv".into()),
            auth: AuthConfig {
                users_file: Some("/etc/sideslip/users".into()),
                ..AuthConfig::default()
            },
            ..ServeConfig::default()
        };
        c.filter.window = Some(40);
        let text = toml::to_string(&c).unwrap();
        assert_eq!(ServeConfig::from_toml_str(&text).unwrap(), c);
    }

    #[test]
    fn the_deployed_example_file_parses_and_is_the_defaults() {
        let text = include_str!("../../../deploy/sideslip.toml");
        let c = ServeConfig::from_toml_str(text).unwrap();
        c.validate().unwrap();
        assert_eq!(
            c,
            ServeConfig::default(),
            "deploy/sideslip.toml documents the defaults"
        );
    }

    /// The commented `[tls]` and `[auth]` examples of deploy/sideslip.toml,
    /// uncommented, are options of the file.
    #[test]
    fn the_deployed_security_examples_are_options() {
        let text = include_str!("../../../deploy/sideslip.toml");
        let start = text
            .find("# [tls]")
            .expect("deploy/sideslip.toml has a [tls] example");
        let example: String = text[start..]
            .lines()
            .take_while(|line| line.starts_with('#'))
            .filter_map(|line| line.strip_prefix("# "))
            .filter(|line| {
                line.starts_with('[')
                    || line
                        .split_once(" = ")
                        .is_some_and(|(key, _)| key.chars().all(|c| c.is_ascii_lowercase() || c == '_'))
            })
            .map(|line| format!("{line}\n"))
            .collect();
        let c = ServeConfig::from_toml_str(&example).unwrap();
        assert!(c.tls.mtls && c.tls.certificate.is_some() && c.tls.root_ca_certificate.is_some());
        assert_eq!(c.auth.user.as_deref(), Some("sideslip"));
        assert!(c.auth.users_file.is_some() && c.auth.password_file.is_some());
    }

    #[test]
    fn a_typo_in_a_file_names_the_file_line_and_key() {
        let dir = std::env::temp_dir().join(format!("sideslip-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("typo.toml");
        std::fs::write(&path, "workers = 2\n\n[filter]\nkidn = \"ckf\"\n").unwrap();
        let error = ServeConfig::from_file(&path).unwrap_err();
        let text = error.to_string();
        assert!(
            matches!(
                error,
                ConfigFileError::Parse {
                    position: Some((4, 1)),
                    ..
                }
            ),
            "{text}"
        );
        assert!(
            text.contains("typo.toml, line 4") && text.contains("kidn"),
            "{text}"
        );
        assert!(std::error::Error::source(&error).is_some());
        let missing = ServeConfig::from_file(&dir.join("absent.toml")).unwrap_err();
        assert!(matches!(missing, ConfigFileError::Read { .. }), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn validation_names_the_option_and_range() {
        let c = ServeConfig {
            checkpoint_period: 0.0,
            ..ServeConfig::default()
        };
        let e = c.validate().unwrap_err();
        assert_eq!(e.option, "checkpoint_period");
        assert!(e.message.contains("between 0.01 and 86400"), "{e}");
        let c = ServeConfig {
            workers: 0,
            ..ServeConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("`workers`"));
        let c = ServeConfig {
            mode: Mode::Client,
            ..ServeConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().option, "connect");
    }
}
