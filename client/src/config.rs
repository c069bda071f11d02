//! How the client reaches the service: [`ClientConfig`] (endpoints, Zenoh
//! mode, key prefix, payload codec, query timeout, TLS files and
//! user/password, publisher cache) and its translation into a Zenoh
//! configuration with multicast scouting off. The TLS files are checked
//! before the session opens (`sideslip_proto::security`), so an error names
//! the file.

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use sideslip_proto::security::{check_tls, zenoh_settings, Credentials, TlsConfig};
use sideslip_proto::{Codec, Prefix};

use crate::error::{Error, Result};

/// The endpoint `sideslip serve` listens on by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";
/// The default query timeout.
pub const DEFAULT_QUERY_TIMEOUT: Duration = Duration::from_secs(5);
/// The default number of sample batches each vehicle's publisher keeps for
/// recovery (`docs/PROTOCOL.md` §1.1): about 10 s at 100 batches a second.
pub const DEFAULT_PUBLISHER_CACHE: usize = 1024;

/// The Zenoh mode of the client's session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Connect to a router (`sideslip serve` in its default router mode, or
    /// `zenohd`). Opening fails at once if no endpoint is reachable.
    #[default]
    Client,
    /// Join as a peer: the session opens even if no endpoint answers yet and
    /// keeps retrying in the background.
    Peer,
}

impl Mode {
    /// The Zenoh name: `"client"` or `"peer"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Mode::Client => "client",
            Mode::Peer => "peer",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Mode, String> {
        match s {
            "client" => Ok(Mode::Client),
            "peer" => Ok(Mode::Peer),
            other => Err(format!("unknown Zenoh mode `{other}`; use `client` or `peer`")),
        }
    }
}

/// Everything [`crate::Client::connect`] needs.
///
/// ```
/// use std::time::Duration;
/// use sideslip_client::{ClientConfig, Mode};
/// let config = ClientConfig {
///     endpoints: vec!["tcp/10.0.0.5:7447".into()],
///     query_timeout: Duration::from_secs(2),
///     ..ClientConfig::default()
/// };
/// assert_eq!(config.mode, Mode::Client);
/// assert_eq!(config.prefix.as_str(), "sideslip");
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientConfig {
    /// Zenoh endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub endpoints: Vec<String>,
    /// Zenoh mode of the session.
    pub mode: Mode,
    /// The key prefix the service uses (`--prefix` of `sideslip serve`).
    pub prefix: Prefix,
    /// The codec of the client's payloads (samples, config sets) and of the
    /// replies it asks for.
    pub codec: Codec,
    /// How long a query waits for replies.
    pub query_timeout: Duration,
    /// TLS for `tls/` endpoints: the CA that signed the service's
    /// certificate (`root_ca_certificate`) and, for a service with mTLS,
    /// this client's certificate and key (then always presented).
    pub tls: TlsConfig,
    /// The user and password to present to a service with a users file.
    pub credentials: Option<Credentials>,
    /// Sample batches each vehicle's publisher keeps, so that the service
    /// recovers the ones lost in a link cut or router restart
    /// (`docs/PROTOCOL.md` §1.1); 0 publishes without sequence numbers or
    /// cache (no recovery). Memory: vehicles × this × the batch size.
    pub publisher_cache: usize,
}

impl Default for ClientConfig {
    /// `tcp/127.0.0.1:7447`, client mode, prefix `sideslip`, postcard, 5 s,
    /// a cache of 1024 batches per vehicle.
    fn default() -> Self {
        Self {
            endpoints: vec![DEFAULT_ENDPOINT.to_owned()],
            mode: Mode::Client,
            prefix: Prefix::default(),
            codec: Codec::Postcard,
            query_timeout: DEFAULT_QUERY_TIMEOUT,
            tls: TlsConfig::default(),
            credentials: None,
            publisher_cache: DEFAULT_PUBLISHER_CACHE,
        }
    }
}

impl ClientConfig {
    /// The Zenoh configuration: the mode, `connect/endpoints`, no listeners,
    /// multicast scouting disabled, the query timeout as Zenoh's default,
    /// the TLS files (checked first: [`Error::Security`] names a bad one) and
    /// the credentials.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        if self.endpoints.is_empty() {
            return Err(Error::InvalidInput(format!(
                "no endpoint to connect to; give one with --connect, e.g. {DEFAULT_ENDPOINT}"
            )));
        }
        if self.query_timeout.is_zero() {
            return Err(Error::InvalidInput(
                "the query timeout must be positive".to_owned(),
            ));
        }
        let timeout_ms = u64::try_from(self.query_timeout.as_millis()).unwrap_or(u64::MAX);
        let settings: [(&str, String); 5] = [
            ("mode", to_json(self.mode.as_str())),
            ("connect/endpoints", to_json(&self.endpoints)),
            ("listen/endpoints", "[]".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("queries_default_timeout", timeout_ms.to_string()),
        ];
        check_tls(&self.tls, &[], &self.endpoints).map_err(Error::Security)?;
        let security = zenoh_settings(&self.tls, self.credentials.as_ref(), None, false);
        let mut config = zenoh::Config::default();
        for (key, value) in settings.into_iter().chain(security) {
            config.insert_json5(key, &value).map_err(|e| Error::Connect {
                endpoints: self.endpoints.clone(),
                // A value may be a password: never in a message.
                detail: match key.starts_with("transport/auth") {
                    true => format!("invalid Zenoh setting {key}: {e}"),
                    false => format!("invalid Zenoh setting {key} = {value}: {e}"),
                },
            })?;
        }
        Ok(config)
    }
}

/// The JSON text of a value put into the Zenoh configuration (a string or
/// a list of strings, whose serialisation cannot fail).
fn to_json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_config_disables_multicast_and_sets_endpoints() {
        let config = ClientConfig {
            endpoints: vec!["tcp/127.0.0.1:7999".into(), "tcp/127.0.0.1:8000".into()],
            mode: Mode::Peer,
            ..ClientConfig::default()
        };
        let z = config.zenoh_config().expect("valid config");
        assert_eq!(
            z.get_json("scouting/multicast/enabled").ok().as_deref(),
            Some("false")
        );
        assert_eq!(z.get_json("mode").ok().as_deref(), Some("\"peer\""));
        let connect = z.get_json("connect/endpoints").expect("endpoints set");
        assert!(connect.contains("tcp/127.0.0.1:7999") && connect.contains("tcp/127.0.0.1:8000"));
        assert_eq!(z.get_json("listen/endpoints").ok().as_deref(), Some("[]"));
        assert_eq!(
            z.get_json("queries_default_timeout").ok().as_deref(),
            Some("5000")
        );
    }

    #[test]
    fn no_endpoint_is_an_invalid_input() {
        let config = ClientConfig {
            endpoints: vec![],
            ..ClientConfig::default()
        };
        let err = config.zenoh_config().unwrap_err();
        assert!(matches!(err, Error::InvalidInput(_)));
        assert!(err.to_string().contains("--connect"));
    }

    #[test]
    fn bad_endpoint_is_a_connect_error() {
        let config = ClientConfig {
            endpoints: vec!["not an endpoint".into()],
            ..ClientConfig::default()
        };
        let err = config.zenoh_config().unwrap_err();
        assert!(matches!(err, Error::Connect { .. }), "{err}");
    }

    #[test]
    fn tls_files_and_credentials_become_zenoh_settings() {
        let config = ClientConfig {
            endpoints: vec!["tls/127.0.0.1:7447".into()],
            credentials: Some(Credentials::new("fleet", "s3cret").expect("valid credentials")),
            ..ClientConfig::default()
        };
        let z = config
            .zenoh_config()
            .expect("no TLS file is needed to connect with the Web PKI roots");
        assert_eq!(
            z.get_json("transport/auth/usrpwd/user").ok().as_deref(),
            Some("\"fleet\"")
        );
        let missing = ClientConfig {
            tls: TlsConfig {
                root_ca_certificate: Some("/nonexistent/ca.pem".into()),
                ..TlsConfig::default()
            },
            ..config
        };
        let err = missing.zenoh_config().unwrap_err();
        assert!(matches!(err, Error::Security(_)), "{err}");
        assert!(err.to_string().contains("/nonexistent/ca.pem"), "{err}");
    }

    #[test]
    fn mode_parses_and_rejects() {
        assert_eq!("peer".parse::<Mode>(), Ok(Mode::Peer));
        assert!("router".parse::<Mode>().unwrap_err().contains("client"));
    }
}
