//! How a command fails, and the exit code each failure gives.

use std::fmt;

/// The exit codes, as printed by `--help`.
pub const EXIT_CODES: &str = "\
Exit codes:
  0  success
  1  error (bad input file, decode error, Zenoh failure, ...)
  2  usage error (bad command line)
  3  no sideslip service reachable or none answered in time
  4  the service refused the request (its message says why)
  130  interrupted (Ctrl-C)";

/// Why a command failed.
#[derive(Debug)]
pub enum Failure {
    /// A client call failed.
    Client(sideslip_client::Error),
    /// The user's input (a file, an argument) is unusable.
    Input(String),
    /// The user pressed Ctrl-C; the command has already said what it did.
    Interrupted,
}

impl Failure {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            Failure::Client(e) if e.is_unreachable() => 3,
            Failure::Client(sideslip_client::Error::Service { .. }) => 4,
            Failure::Client(_) | Failure::Input(_) => 1,
            Failure::Interrupted => 130,
        }
    }
}

impl From<sideslip_client::Error> for Failure {
    fn from(e: sideslip_client::Error) -> Failure {
        Failure::Client(e)
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Failure::Client(e) => write!(f, "{e}"),
            Failure::Input(message) => f.write_str(message),
            Failure::Interrupted => f.write_str("interrupted"),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use sideslip_client::{ErrorCode, ErrorReply};

    use super::*;

    #[test]
    fn exit_codes_follow_the_kind_of_failure() {
        let service = Failure::from(sideslip_client::Error::from(ErrorReply::new(
            ErrorCode::InvalidConfig,
            "filter.max_gap must be > 0",
        )));
        assert_eq!(service.exit_code(), 4);
        let timeout = Failure::from(sideslip_client::Error::Timeout {
            what: "status".into(),
            endpoints: vec!["tcp/127.0.0.1:7447".into()],
            prefix: "sideslip".into(),
            timeout: Duration::from_secs(5),
        });
        assert_eq!(timeout.exit_code(), 3);
        assert_eq!(Failure::Input("bad file".into()).exit_code(), 1);
        assert_eq!(Failure::Interrupted.exit_code(), 130);
    }
}
