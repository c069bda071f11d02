//! Zenoh session configurations the way this project opens every session:
//! multicast scouting off and explicit endpoints (SPEC §8, PROTOCOL.md §1).

use zenoh::Config;

/// A configuration error: which key, and why Zenoh refused it.
#[derive(Debug)]
pub struct ConfigError(String);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ConfigError {}

fn insert(config: &mut Config, key: &str, json5: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| ConfigError(format!("invalid Zenoh setting {key} = {json5}: {e}")))
}

/// A session of `mode` (`router`, `peer` or `client`) listening on `listen`
/// and connecting to `connect`, multicast scouting off.
pub fn session(mode: &str, listen: &[String], connect: &[String]) -> Result<Config, ConfigError> {
    let list = |endpoints: &[String]| {
        serde_json::to_string(endpoints)
            .map_err(|e| ConfigError(format!("cannot write the endpoint list: {e}")))
    };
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

/// A router listening on `listen`.
pub fn router(listen: &[String]) -> Result<Config, ConfigError> {
    session("router", listen, &[])
}

/// A client connecting to `connect`.
pub fn client(connect: &[String]) -> Result<Config, ConfigError> {
    session("client", &[], connect)
}
