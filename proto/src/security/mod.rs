//! Transport security of a Zenoh link, without Zenoh (feature `security`):
//! the TLS files and user/password options as users write them
//! ([`TlsConfig`], [`AuthConfig`], [`Credentials`]), their checks before a
//! session opens (every file named in the error, with why and what to do:
//! Zenoh's own errors do not say which file), and the Zenoh configuration
//! keys they become ([`zenoh_settings`]), shared by the service and the
//! clients. `docs/DEPLOY.md`, "TLS, step by step", is the walk-through.
//!
//! ```
//! use sideslip_proto::security::{zenoh_settings, TlsConfig};
//! let tls = TlsConfig {
//!     root_ca_certificate: Some("ca.pem".into()),
//!     ..TlsConfig::default()
//! };
//! let settings = zenoh_settings(&tls, None, None, false);
//! assert!(settings.contains(&("transport/link/tls/root_ca_certificate", "\"ca.pem\"".to_owned())));
//! ```

mod error;
mod files;
#[cfg(all(test, feature = "throwaway-certs"))]
mod tests;
#[cfg(feature = "throwaway-certs")]
pub mod throwaway;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use error::{FileKind, FileProblem, SecurityError};
pub use files::{check_users_file, read_password_file};

/// The TLS files and options of a node (the service or a client). Paths
/// are PEM files; relative paths are from the working directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// The certificate(s) of the certificate authority that signed the other
    /// side's certificate: a client checks the service's with it, a service
    /// with `mtls` checks its clients'. Several CAs may be concatenated in
    /// the file. Unset on a client: the Web PKI roots.
    pub root_ca_certificate: Option<PathBuf>,
    /// This node's certificate (chain, leaf first): required to listen on
    /// `tls/` endpoints; on a client, presented to a service with mTLS.
    pub certificate: Option<PathBuf>,
    /// The private key of `certificate` (PKCS#8, PKCS#1 or SEC1, not
    /// encrypted).
    pub private_key: Option<PathBuf>,
    /// Mutual TLS: a listener accepts only clients presenting a certificate
    /// signed by `root_ca_certificate`; a connecting node presents its own.
    pub mtls: bool,
    /// Whether a connecting node checks that the service's certificate names
    /// the host it connects to (default true; turn off only for tests).
    pub verify_name: bool,
}

impl Default for TlsConfig {
    /// No files, no mTLS, names verified.
    fn default() -> Self {
        Self {
            root_ca_certificate: None,
            certificate: None,
            private_key: None,
            mtls: false,
            verify_name: true,
        }
    }
}

impl TlsConfig {
    /// Whether no TLS option differs from the default.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// User/password authentication options of the service's file
/// (`[auth]`): the users it accepts and the name it presents when it
/// connects to a router.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// A file of `user:password` lines, one per user allowed to connect;
    /// every connecting node must then authenticate.
    pub users_file: Option<PathBuf>,
    /// The user this node presents when it connects (client and peer mode).
    pub user: Option<String>,
    /// A file whose first line is `user`'s password.
    pub password_file: Option<PathBuf>,
}

impl AuthConfig {
    /// Checks the users file and reads the password: the credentials to
    /// present, if `user` is set.
    pub fn resolve(&self) -> Result<Option<Credentials>, SecurityError> {
        if let Some(path) = &self.users_file {
            check_users_file(path)?;
        }
        match (&self.user, &self.password_file) {
            (None, None) => Ok(None),
            (Some(user), Some(path)) => Credentials::new(user, read_password_file(path)?).map(Some),
            (Some(_), None) => Err(SecurityError::Needed {
                kind: FileKind::PasswordFile,
                why: "a user name is given without its password",
            }),
            (None, Some(_)) => Err(SecurityError::UserMissing),
        }
    }
}

/// A user name and password a node presents when it connects. Debug output
/// does not show the password.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    user: String,
    password: String,
}

impl Credentials {
    /// Credentials of `user`; neither may be empty or contain a `:` in the
    /// user name (the users file's separator).
    pub fn new(user: impl Into<String>, password: impl Into<String>) -> Result<Self, SecurityError> {
        let (user, password) = (user.into(), password.into());
        if user.is_empty() || user.contains(':') || user.trim() != user {
            return Err(SecurityError::BadUser(user));
        }
        if password.is_empty() {
            return Err(SecurityError::EmptyPassword);
        }
        Ok(Self { user, password })
    }

    /// The user name.
    pub fn user(&self) -> &str {
        &self.user
    }
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Credentials {{ user: {:?}, password: \"***\" }}", self.user)
    }
}

/// Whether an endpoint is a TLS one (`tls/HOST:PORT`).
pub fn is_tls(endpoint: &str) -> bool {
    endpoint.starts_with("tls/")
}

/// Checks `tls` for a node listening on `listen` and connecting to
/// `connect`: the files each side of a TLS link needs are given, and each
/// file is readable PEM of the right kind, in its validity period, the key
/// is the certificate's and the certificate is signed by the CA. TLS files
/// without any `tls/` endpoint are an error too (the links would be plain
/// TCP).
pub fn check_tls(tls: &TlsConfig, listen: &[String], connect: &[String]) -> Result<(), SecurityError> {
    let listens = listen.iter().any(|e| is_tls(e));
    let connects = connect.iter().any(|e| is_tls(e));
    if !listens && !connects {
        return match tls.is_default() {
            true => Ok(()),
            false => Err(SecurityError::NoTlsEndpoint),
        };
    }
    match (&tls.certificate, &tls.private_key) {
        (Some(_), None) => {
            return Err(needed(
                FileKind::PrivateKey,
                "a certificate is given without its key",
            ))
        }
        (None, Some(_)) => {
            return Err(needed(
                FileKind::Certificate,
                "a private key is given without its certificate",
            ))
        }
        (None, None) if listens => {
            return Err(needed(
                FileKind::Certificate,
                "listening on a tls/ endpoint needs this node's certificate and key",
            ));
        }
        (None, None) if tls.mtls => {
            return Err(needed(
                FileKind::Certificate,
                "mtls: this node must present a certificate and key",
            ));
        }
        _ => {}
    }
    if tls.mtls && listens && tls.root_ca_certificate.is_none() {
        return Err(needed(
            FileKind::RootCa,
            "mtls: the clients' certificates are checked against this CA",
        ));
    }
    let authorities = match &tls.root_ca_certificate {
        Some(path) => Some((path.as_path(), files::authorities(path)?)),
        None => None,
    };
    if let (Some(certificate), Some(key)) = (&tls.certificate, &tls.private_key) {
        let chain = files::certificates(certificate, FileKind::Certificate)?;
        files::key_matches(key, certificate, &chain)?;
        if let Some((ca_path, roots)) = &authorities {
            files::signed_by(certificate, &chain, ca_path, roots, listens)?;
        }
    }
    Ok(())
}

fn needed(kind: FileKind, why: &'static str) -> SecurityError {
    SecurityError::Needed { kind, why }
}

/// The Zenoh configuration keys and JSON5 values of these options, for a
/// node that `listens` (router or peer) or only connects (client): the TLS
/// files under `transport/link/tls` (the node's certificate both as the
/// listening and the connecting one), user/password under
/// `transport/auth/usrpwd`. Default options give no settings.
pub fn zenoh_settings(
    tls: &TlsConfig,
    credentials: Option<&Credentials>,
    users_file: Option<&Path>,
    listens: bool,
) -> Vec<(&'static str, String)> {
    let json = |value: &str| serde_json::Value::from(value).to_string();
    let path = |p: &Path| json(&p.to_string_lossy());
    let mut settings = Vec::new();
    if let Some(ca) = &tls.root_ca_certificate {
        settings.push(("transport/link/tls/root_ca_certificate", path(ca)));
    }
    if let (Some(certificate), Some(key)) = (&tls.certificate, &tls.private_key) {
        if listens {
            settings.push(("transport/link/tls/listen_certificate", path(certificate)));
            settings.push(("transport/link/tls/listen_private_key", path(key)));
        }
        settings.push(("transport/link/tls/connect_certificate", path(certificate)));
        settings.push(("transport/link/tls/connect_private_key", path(key)));
    }
    // A listener's enable_mtls asks clients for a certificate; a client's
    // presents its own: a client with a certificate always presents it.
    let mtls = tls.mtls || (!listens && tls.certificate.is_some());
    if !tls.is_default() {
        settings.push(("transport/link/tls/enable_mtls", mtls.to_string()));
        settings.push((
            "transport/link/tls/verify_name_on_connect",
            tls.verify_name.to_string(),
        ));
    }
    if let Some(credentials) = credentials {
        settings.push(("transport/auth/usrpwd/user", json(&credentials.user)));
        settings.push(("transport/auth/usrpwd/password", json(&credentials.password)));
    }
    if let Some(users) = users_file {
        settings.push(("transport/auth/usrpwd/dictionary_file", path(users)));
    }
    settings
}

#[cfg(test)]
mod unit_tests {
    use super::*;

    #[test]
    fn default_options_give_no_settings_and_need_no_files() {
        assert!(zenoh_settings(&TlsConfig::default(), None, None, true).is_empty());
        let tcp = ["tcp/127.0.0.1:7447".to_owned()];
        assert!(check_tls(&TlsConfig::default(), &tcp, &[]).is_ok());
        assert_eq!(AuthConfig::default().resolve().ok(), Some(None));
    }

    #[test]
    fn tls_files_without_a_tls_endpoint_are_refused() {
        let tls = TlsConfig {
            root_ca_certificate: Some("ca.pem".into()),
            ..TlsConfig::default()
        };
        let error = check_tls(&tls, &["tcp/127.0.0.1:7447".into()], &[]).unwrap_err();
        assert!(error.to_string().contains("tls/"), "{error}");
    }

    #[test]
    fn a_tls_listener_needs_a_certificate_and_key() {
        let listen = ["tls/127.0.0.1:7447".to_owned()];
        let error = check_tls(&TlsConfig::default(), &listen, &[]).unwrap_err();
        assert!(
            matches!(
                error,
                SecurityError::Needed {
                    kind: FileKind::Certificate,
                    ..
                }
            ),
            "{error}"
        );
        let half = TlsConfig {
            certificate: Some("server.pem".into()),
            ..TlsConfig::default()
        };
        let error = check_tls(&half, &listen, &[]).unwrap_err();
        assert!(error.to_string().contains("--tls-private-key"), "{error}");
    }

    #[test]
    fn a_client_certificate_turns_mtls_on_for_a_client_only() {
        let tls = TlsConfig {
            certificate: Some("client.pem".into()),
            private_key: Some("client.key".into()),
            ..TlsConfig::default()
        };
        let client = zenoh_settings(&tls, None, None, false);
        assert!(client.contains(&("transport/link/tls/enable_mtls", "true".to_owned())));
        assert!(!client.iter().any(|(k, _)| k.contains("listen_")));
        let router = zenoh_settings(&tls, None, None, true);
        assert!(router.contains(&("transport/link/tls/enable_mtls", "false".to_owned())));
        assert!(router.contains(&(
            "transport/link/tls/listen_certificate",
            "\"client.pem\"".to_owned()
        )));
    }

    #[test]
    fn credentials_hide_the_password_and_refuse_bad_users() {
        let credentials = Credentials::new("fleet", "s3cret").unwrap();
        assert!(!format!("{credentials:?}").contains("s3cret"));
        let settings = zenoh_settings(&TlsConfig::default(), Some(&credentials), None, false);
        assert_eq!(
            settings[0],
            ("transport/auth/usrpwd/user", "\"fleet\"".to_owned())
        );
        assert!(Credentials::new("a:b", "x").is_err());
        assert!(Credentials::new("fleet", "").is_err());
        let lonely = AuthConfig {
            user: Some("fleet".into()),
            ..AuthConfig::default()
        };
        assert!(lonely.resolve().unwrap_err().to_string().contains("password"));
    }
}
