//! Why the server could not start or stop cleanly: one enum of causes, each
//! message saying what happened and what to do, the underlying error (an
//! option, Zenoh, the checkpoint database, the system) as
//! [`std::error::Error::source`].
//!
//! Errors about one vehicle or one query are not here: they are answered
//! on the wire (an `ErrorReply` or a `sample_rejected` event,
//! `docs/PROTOCOL.md` §8) and counted, and the server keeps running.

use std::fmt;

use super::config::{Mode, ServeConfigError};
use super::store::StoreError;
use crate::zenoh_config::ConfigError as ZenohConfigError;

/// Why [`super::Server::start`] or [`super::Server::shutdown`] failed.
#[derive(Debug)]
pub enum ServeError {
    /// An option has a value that cannot be used.
    Config(ServeConfigError),
    /// Zenoh refused the session configuration built from the options.
    ZenohConfig(ZenohConfigError),
    /// The checkpoint database could not be opened or read.
    Store(StoreError),
    /// The Zenoh session could not be opened (an endpoint in use or not
    /// reachable, usually).
    Session {
        /// The session mode.
        mode: Mode,
        /// The endpoints listened on (router, peer).
        listen: Vec<String>,
        /// The endpoints connected to.
        connect: Vec<String>,
        /// What Zenoh said.
        source: zenoh::Error,
    },
    /// A subscriber, queryable or liveliness token could not be declared.
    Declare {
        /// What, e.g. `"state queryable"`.
        what: &'static str,
        /// Its key expression.
        key: String,
        /// What Zenoh said.
        source: zenoh::Error,
    },
    /// The metrics and probes address (`metrics_listen`) could not be
    /// bound (in use, not an address of this host, or a privileged port).
    MetricsBind {
        /// The address asked for.
        addr: std::net::SocketAddr,
        /// What the system said.
        source: std::io::Error,
    },
    /// A worker thread could not be started.
    WorkerThread {
        /// The worker's index.
        index: usize,
        /// What the system said.
        source: std::io::Error,
    },
    /// A worker thread panicked before shutdown finished: its vehicles'
    /// last checkpoint is the one on disk.
    WorkerPanicked,
    /// The Zenoh session could not be closed.
    Close(zenoh::Error),
}

impl fmt::Display for ServeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ServeError::Config(e) => write!(f, "{e}"),
            ServeError::ZenohConfig(e) => write!(f, "{e}"),
            ServeError::Store(e) => write!(f, "{e}"),
            ServeError::Session {
                mode,
                listen,
                connect,
                source,
            } => {
                write!(f, "cannot open the Zenoh session ({mode} mode")?;
                if *mode != Mode::Client && !listen.is_empty() {
                    write!(f, ", listening on {}", listen.join(", "))?;
                }
                if !connect.is_empty() {
                    write!(f, ", connecting to {}", connect.join(", "))?;
                }
                write!(
                    f,
                    "): {source}; is the port already in use (another sideslip or zenohd), or the router \
                     to connect to not running? Change --listen or --connect"
                )?;
                if connect.iter().any(|e| e.starts_with("tls/")) {
                    f.write_str(
                        ". Over TLS the router may also have refused this service's certificate or \
                         user/password, or this service the router's certificate (wrong CA, or a name \
                         other than the host in the endpoint; see its log and docs/DEPLOY.md, \"TLS, step by step\")",
                    )?;
                }
                Ok(())
            }
            ServeError::Declare { what, key, source } => write!(
                f,
                "cannot declare the {what} on {key}: {source}; check the prefix and intake key expression"
            ),
            ServeError::MetricsBind { addr, source } => write!(
                f,
                "cannot serve metrics and probes on {addr}: {source}; is the port already in use, or the \
                 address not one of this host's? Change --metrics-listen (e.g. 127.0.0.1:9464), or leave \
                 it out to serve no metrics"
            ),
            ServeError::WorkerThread { index, source } => write!(
                f,
                "cannot start worker thread {index}: {source}; lower --workers or raise the process's thread limit"
            ),
            ServeError::WorkerPanicked => f.write_str(
                "a worker thread panicked; its vehicles' last checkpoint is the one on disk \
                 (the log has the panic message; please report it)",
            ),
            ServeError::Close(source) => write!(f, "cannot close the Zenoh session: {source}"),
        }
    }
}

impl std::error::Error for ServeError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ServeError::Config(e) => Some(e),
            ServeError::ZenohConfig(e) => Some(e),
            ServeError::Store(e) => Some(e),
            ServeError::Session { source, .. }
            | ServeError::Declare { source, .. }
            | ServeError::Close(source) => Some(source.as_ref()),
            ServeError::WorkerThread { source, .. } | ServeError::MetricsBind { source, .. } => Some(source),
            ServeError::WorkerPanicked => None,
        }
    }
}

impl From<ServeConfigError> for ServeError {
    fn from(e: ServeConfigError) -> Self {
        ServeError::Config(e)
    }
}

impl From<ZenohConfigError> for ServeError {
    fn from(e: ZenohConfigError) -> Self {
        ServeError::ZenohConfig(e)
    }
}

impl From<StoreError> for ServeError {
    fn from(e: StoreError) -> Self {
        ServeError::Store(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn a_config_error_is_the_source_and_the_message_names_the_option() {
        let error = ServeError::from(ServeConfigError::new("workers", "0 is out of range"));
        assert_eq!(error.to_string(), "option `workers`: 0 is out of range");
        assert!(error.source().is_some());
    }

    #[test]
    fn a_session_error_names_the_endpoints_and_what_to_do() {
        let error = ServeError::Session {
            mode: Mode::Router,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            source: "address in use".into(),
        };
        let text = error.to_string();
        assert!(text.contains("listening on tcp/127.0.0.1:7447"), "{text}");
        assert!(text.contains("Change --listen"), "{text}");
        assert_eq!(
            error.source().map(|s| s.to_string()).as_deref(),
            Some("address in use")
        );
    }

    #[test]
    fn a_metrics_bind_error_names_the_address_the_flag_and_its_source() {
        let error = ServeError::MetricsBind {
            addr: "127.0.0.1:9464".parse().expect("an address"),
            source: std::io::Error::from(std::io::ErrorKind::AddrInUse),
        };
        let text = error.to_string();
        assert!(
            text.contains("127.0.0.1:9464") && text.contains("--metrics-listen"),
            "{text}"
        );
        assert!(error.source().is_some());
    }
}
