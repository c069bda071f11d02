//! The client's error type: every way a call can fail, each with a message
//! that says what went wrong and what to do about it.

use std::fmt;
use std::time::Duration;

use sideslip_proto::codec::{DecodeError, EncodeError};
use sideslip_proto::{ErrorCode, ErrorReply};

/// What went wrong in a [`crate::Client`] call.
///
/// The service's own refusals arrive as [`Error::Service`]; the other
/// variants are about reaching it or understanding its answer.
#[derive(Debug)]
pub enum Error {
    /// The service answered with an error reply (`docs/PROTOCOL.md` §9).
    Service {
        /// The class of error, for programs.
        code: ErrorCode,
        /// The service's explanation, for people.
        message: String,
    },
    /// No service answered a query in time.
    Timeout {
        /// What was asked, e.g. `"state of car-1"`.
        what: String,
        /// The endpoints the client is connected to.
        endpoints: Vec<String>,
        /// The key prefix the query was under.
        prefix: String,
        /// The query timeout.
        timeout: Duration,
    },
    /// The Zenoh session could not be opened (no router reachable, bad
    /// endpoint, …).
    Connect {
        /// The endpoints tried.
        endpoints: Vec<String>,
        /// What Zenoh said.
        detail: String,
    },
    /// A message from the service could not be decoded.
    Decode {
        /// The key it arrived on.
        key: String,
        /// Why it could not be decoded.
        source: DecodeError,
    },
    /// A message arrived on a key that is not a sideslip key of the
    /// expected shape.
    UnexpectedKey {
        /// The key.
        key: String,
        /// Why it was not expected.
        detail: String,
    },
    /// A message could not be encoded (does not happen for valid values).
    Encode(EncodeError),
    /// A Zenoh operation failed after the session was open.
    Zenoh {
        /// What the client was doing, e.g. `"publishing samples of car-1"`.
        context: String,
        /// What Zenoh said.
        detail: String,
    },
    /// The caller gave an argument the protocol does not allow.
    InvalidInput(String),
    /// A TLS file or the credentials cannot be used (the message names the
    /// file, says why and what to do).
    Security(sideslip_proto::security::SecurityError),
}

impl Error {
    /// The service's error code, if this is an [`Error::Service`].
    pub fn service_code(&self) -> Option<ErrorCode> {
        match self {
            Error::Service { code, .. } => Some(*code),
            _ => None,
        }
    }

    /// Whether no service answered ([`Error::Timeout`]) or none could be
    /// reached ([`Error::Connect`]).
    pub fn is_unreachable(&self) -> bool {
        matches!(self, Error::Timeout { .. } | Error::Connect { .. })
    }

    pub(crate) fn zenoh(context: impl Into<String>, err: impl fmt::Display) -> Error {
        Error::Zenoh {
            context: context.into(),
            detail: err.to_string(),
        }
    }
}

impl From<ErrorReply> for Error {
    fn from(reply: ErrorReply) -> Error {
        Error::Service {
            code: reply.code,
            message: reply.message,
        }
    }
}

impl From<EncodeError> for Error {
    fn from(err: EncodeError) -> Error {
        Error::Encode(err)
    }
}

/// Formats a duration for people: `5 s`, `0.5 s`, `250 ms`.
pub(crate) fn human_duration(d: Duration) -> String {
    let ms = d.as_millis();
    if ms < 1000 {
        format!("{ms} ms")
    } else if ms.is_multiple_of(1000) {
        format!("{} s", ms / 1000)
    } else {
        format!("{} s", d.as_secs_f64())
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Service { code, message } => write!(f, "the service refused ({code}): {message}"),
            Error::Timeout {
                what,
                endpoints,
                prefix,
                timeout,
            } => write!(
                f,
                "no sideslip service answered the query for the {what} on {} within {} (prefix `{prefix}`); \
                 is `sideslip serve` running there with the same --prefix? (raise --timeout if it is busy)",
                endpoints.join(", "),
                human_duration(*timeout)
            ),
            Error::Connect { endpoints, detail } => write!(
                f,
                "cannot open a Zenoh session to {}: {detail}; is `sideslip serve` (or a zenohd router) \
                 listening there? Use --connect to give another endpoint. Over TLS or with a users \
                 file, the service may also have refused this client's certificate or user/password \
                 (its log says which)",
                endpoints.join(", ")
            ),
            Error::Decode { key, source } => write!(
                f,
                "cannot decode the message on `{key}`: {source} (is the service the same protocol version?)"
            ),
            Error::UnexpectedKey { key, detail } => {
                write!(
                    f,
                    "unexpected key `{key}`: {detail}; is another application using the prefix?"
                )
            }
            Error::Encode(e) => write!(f, "{e}"),
            Error::Zenoh { context, detail } => {
                write!(
                    f,
                    "Zenoh failed while {context}: {detail}; check the connection to the router"
                )
            }
            Error::InvalidInput(message) => f.write_str(message),
            Error::Security(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Decode { source, .. } => Some(source),
            Error::Encode(e) => Some(e),
            Error::Security(e) => Some(e),
            _ => None,
        }
    }
}

/// The result type of the client.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_reply_becomes_service_error_with_its_message() {
        let reply = ErrorReply::new(ErrorCode::UnknownVehicle, "no vehicle `car-9` on this instance");
        let err = Error::from(reply);
        assert_eq!(err.service_code(), Some(ErrorCode::UnknownVehicle));
        let text = err.to_string();
        assert!(text.contains("unknown_vehicle"), "{text}");
        assert!(text.contains("no vehicle `car-9` on this instance"), "{text}");
        assert!(!err.is_unreachable());
    }

    #[test]
    fn timeout_message_names_endpoint_duration_and_what_to_do() {
        let err = Error::Timeout {
            what: "state of car-1".into(),
            endpoints: vec!["tcp/127.0.0.1:7447".into()],
            prefix: "sideslip".into(),
            timeout: Duration::from_secs(5),
        };
        let text = err.to_string();
        assert!(text.contains("tcp/127.0.0.1:7447 within 5 s"), "{text}");
        assert!(text.contains("is `sideslip serve` running"), "{text}");
        assert!(err.is_unreachable());
    }

    #[test]
    fn human_duration_formats() {
        assert_eq!(human_duration(Duration::from_millis(250)), "250 ms");
        assert_eq!(human_duration(Duration::from_secs(5)), "5 s");
        assert_eq!(human_duration(Duration::from_millis(1500)), "1.5 s");
    }
}
