//! Zenoh session configurations the way this project opens every session:
//! multicast scouting off and explicit endpoints (SPEC §8, PROTOCOL.md §1),
//! TLS and user/password authentication when configured.

use std::path::Path;

use sideslip_proto::security::{zenoh_settings, Credentials, TlsConfig};
use zenoh::Config;

/// A Zenoh setting the session configuration refused.
#[derive(Debug)]
pub enum ConfigError {
    /// Zenoh refused a key or its value (a malformed endpoint, usually).
    Setting {
        /// The configuration key, e.g. `listen/endpoints`.
        key: String,
        /// The JSON5 value given.
        value: String,
        /// What Zenoh said.
        source: zenoh::Error,
    },
    /// The endpoint list could not be written as JSON (does not happen for
    /// strings).
    Endpoints(serde_json::Error),
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigError::Setting { key, value, source } => write!(
                f,
                "invalid Zenoh setting {key} = {value}: {source}; endpoints are written PROTOCOL/ADDRESS:PORT, \
                 e.g. tcp/127.0.0.1:7447"
            ),
            ConfigError::Endpoints(e) => write!(f, "cannot write the endpoint list: {e}"),
        }
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Setting { source, .. } => Some(source.as_ref()),
            ConfigError::Endpoints(e) => Some(e),
        }
    }
}

fn insert(config: &mut Config, key: &str, json5: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, json5)
        .map_err(|source| ConfigError::Setting {
            key: key.to_owned(),
            value: json5.to_owned(),
            source,
        })
}

/// A session of `mode` (`router`, `peer` or `client`) listening on `listen`
/// and connecting to `connect`, multicast scouting off.
pub fn session(mode: &str, listen: &[String], connect: &[String]) -> Result<Config, ConfigError> {
    let list = |endpoints: &[String]| serde_json::to_string(endpoints).map_err(ConfigError::Endpoints);
    let mut config = Config::default();
    insert(&mut config, "mode", &format!("\"{mode}\""))?;
    insert(&mut config, "scouting/multicast/enabled", "false")?;
    insert(&mut config, "connect/endpoints", &list(connect)?)?;
    if mode != "client" {
        insert(&mut config, "listen/endpoints", &list(listen)?)?;
    }
    Ok(config)
}

/// Turns Zenoh's adaptive batching of small messages on or off
/// (`transport/link/tx/queue/batching/enabled`, on by default).
pub fn set_batching(config: &mut Config, enabled: bool) -> Result<(), ConfigError> {
    insert(
        config,
        "transport/link/tx/queue/batching/enabled",
        if enabled { "true" } else { "false" },
    )
}

/// Adds the TLS files and user/password options to `config`, for a session
/// that `listens` (router, peer) or only connects (client). Check them
/// first (`sideslip_proto::security::check_tls`, `AuthConfig::resolve`):
/// Zenoh's own errors do not name the file.
pub fn secure(
    config: &mut Config,
    tls: &TlsConfig,
    credentials: Option<&Credentials>,
    users_file: Option<&Path>,
    listens: bool,
) -> Result<(), ConfigError> {
    for (key, value) in zenoh_settings(tls, credentials, users_file, listens) {
        insert(config, key, &value).map_err(|e| match e {
            // The value may be a password: never in a message.
            ConfigError::Setting { key, source, .. } => ConfigError::Setting {
                key,
                value: "(hidden)".to_owned(),
                source,
            },
            other => other,
        })?;
    }
    Ok(())
}

/// A router listening on `listen`.
pub fn router(listen: &[String]) -> Result<Config, ConfigError> {
    session("router", listen, &[])
}

/// A client connecting to `connect`.
pub fn client(connect: &[String]) -> Result<Config, ConfigError> {
    session("client", &[], connect)
}
