//! Why transport security options cannot be used: every message names the
//! option and the file, says what is wrong with it and what to do.

use std::fmt;
use std::path::PathBuf;

/// The files of the security options.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// The CA certificate(s) the other side's certificate is checked with.
    RootCa,
    /// This node's certificate.
    Certificate,
    /// This node's private key.
    PrivateKey,
    /// The `user:password` lines a listener accepts.
    UsersFile,
    /// The file holding this node's password.
    PasswordFile,
}

impl FileKind {
    /// What the file is, for people.
    pub fn what(self) -> &'static str {
        match self {
            FileKind::RootCa => "TLS root CA certificate",
            FileKind::Certificate => "TLS certificate",
            FileKind::PrivateKey => "TLS private key",
            FileKind::UsersFile => "users file",
            FileKind::PasswordFile => "password file",
        }
    }

    /// The option that names the file in the service's TOML file.
    pub fn key(self) -> &'static str {
        match self {
            FileKind::RootCa => "tls.root_ca_certificate",
            FileKind::Certificate => "tls.certificate",
            FileKind::PrivateKey => "tls.private_key",
            FileKind::UsersFile => "auth.users_file",
            FileKind::PasswordFile => "auth.password_file",
        }
    }

    /// The flag of `sideslip serve` and `sideslip-client` that names the
    /// file.
    pub fn flag(self) -> &'static str {
        match self {
            FileKind::RootCa => "--tls-root-ca",
            FileKind::Certificate => "--tls-certificate",
            FileKind::PrivateKey => "--tls-private-key",
            FileKind::UsersFile => "--users-file",
            FileKind::PasswordFile => "--password-file",
        }
    }
}

/// What is wrong with one file.
#[derive(Debug)]
pub enum FileProblem {
    /// The file does not exist.
    NotFound,
    /// The file exists but cannot be read.
    Unreadable(std::io::Error),
    /// No PEM block (`-----BEGIN …-----`) in it: DER, or not a certificate
    /// or key file at all.
    NotPem,
    /// A PEM block whose base64 or DER is broken.
    Corrupt(String),
    /// PEM of another kind than expected (a key where a certificate is
    /// expected, or the reverse).
    WrongContent {
        /// What the file holds, e.g. "a private key".
        found: &'static str,
    },
    /// An encrypted private key (Zenoh takes plain keys only).
    EncryptedKey,
    /// A certificate whose validity ended.
    Expired {
        /// The end of validity.
        not_after: String,
    },
    /// A certificate whose validity has not begun.
    NotYetValid {
        /// The start of validity.
        not_before: String,
    },
    /// A CA file without a CA certificate (`basicConstraints CA:TRUE`).
    NotCa,
    /// The private key is not the key of the certificate.
    KeyMismatch {
        /// The certificate.
        certificate: PathBuf,
    },
    /// The certificate is not signed by the CA.
    NotSignedByCa {
        /// The CA file.
        ca: PathBuf,
        /// What the chain verification said.
        detail: String,
    },
    /// The certificate is not for this side of a TLS link.
    WrongUsage {
        /// `server` or `client`.
        side: &'static str,
    },
    /// A line of a users file that is not `user:password`.
    BadLine {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: &'static str,
    },
    /// A users file without any user (Zenoh would then accept everyone).
    NoUsers,
    /// A password file with an empty first line.
    EmptyPassword,
}

/// Transport security options that cannot be used.
#[derive(Debug)]
pub enum SecurityError {
    /// A file that cannot be used.
    File {
        /// Which option's file.
        kind: FileKind,
        /// The file as given.
        path: PathBuf,
        /// What is wrong.
        problem: FileProblem,
    },
    /// A file the other options need is not given.
    Needed {
        /// Which option.
        kind: FileKind,
        /// Why it is needed.
        why: &'static str,
    },
    /// TLS options but no `tls/` endpoint: the links would be plain TCP.
    NoTlsEndpoint,
    /// A password file without a user name.
    UserMissing,
    /// A user name that is empty, has a `:` or surrounding spaces.
    BadUser(String),
    /// An empty password.
    EmptyPassword,
}

impl SecurityError {
    /// The TOML option the error is about, e.g. `tls.certificate`.
    pub fn key(&self) -> &'static str {
        match self {
            SecurityError::File { kind, .. } | SecurityError::Needed { kind, .. } => kind.key(),
            SecurityError::NoTlsEndpoint => "tls",
            SecurityError::UserMissing | SecurityError::BadUser(_) => "auth.user",
            SecurityError::EmptyPassword => "auth.password_file",
        }
    }

    pub(crate) fn file(kind: FileKind, path: &std::path::Path, problem: FileProblem) -> Self {
        SecurityError::File {
            kind,
            path: path.to_owned(),
            problem,
        }
    }
}

const GUIDE: &str = "docs/DEPLOY.md, \"TLS, step by step\"";

impl fmt::Display for FileProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FileProblem::NotFound => write!(
                f,
                "no such file; check the path (a relative path is taken from the working directory)"
            ),
            FileProblem::Unreadable(e) => write!(
                f,
                "cannot be read ({e}); make it readable by the user this program runs as (chmod, chown)"
            ),
            FileProblem::NotPem => write!(
                f,
                "is not PEM (no -----BEGIN ...----- block); convert a DER file with \
                 `openssl x509 -inform der -in FILE -out FILE.pem` (a certificate) or \
                 `openssl pkey -inform der -in FILE -out FILE.pem` (a key)"
            ),
            FileProblem::Corrupt(detail) => {
                write!(
                    f,
                    "has a broken PEM block ({detail}); copy the file again from where it was made"
                )
            }
            FileProblem::WrongContent { found } => write!(
                f,
                "holds {found}, not what this option takes; are the certificate and key files swapped?"
            ),
            FileProblem::EncryptedKey => write!(
                f,
                "is an encrypted key; Zenoh needs it unencrypted: `openssl pkey -in FILE -out FILE.plain`, \
                 readable by this program's user only (chmod 600)"
            ),
            FileProblem::Expired { not_after } => {
                write!(f, "expired on {not_after}; issue a new certificate ({GUIDE})")
            }
            FileProblem::NotYetValid { not_before } => write!(
                f,
                "is not valid before {not_before}; check this host's clock, or issue a new certificate"
            ),
            FileProblem::NotCa => write!(
                f,
                "holds no CA certificate (basicConstraints CA:TRUE); give the certificate of the CA \
                 that signed the certificates, not a server's or client's own"
            ),
            FileProblem::KeyMismatch { certificate } => write!(
                f,
                "is not the key of the certificate {}; give the key the certificate was issued for, \
                 or issue a certificate for this key ({GUIDE})",
                certificate.display()
            ),
            FileProblem::NotSignedByCa { ca, detail } => write!(
                f,
                "is not signed by the CA in {} ({detail}); issue it from that CA, or give the CA \
                 that signed it (a CA file may hold several CA certificates)",
                ca.display()
            ),
            FileProblem::WrongUsage { side } => write!(
                f,
                "is not for the TLS {side} side (its extended key usage lacks {side}Auth); issue it \
                 with extendedKeyUsage = {side}Auth ({GUIDE})"
            ),
            FileProblem::BadLine { line, why } => write!(
                f,
                "line {line} is not `user:password` ({why}); write one user a line"
            ),
            FileProblem::NoUsers => write!(
                f,
                "has no `user:password` line, and an empty users file would let every client in; \
                 add the users"
            ),
            FileProblem::EmptyPassword => write!(f, "has an empty first line; put the password on it"),
        }
    }
}

impl fmt::Display for SecurityError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SecurityError::File { kind, path, problem } => write!(
                f,
                "{} {} ({}, {}): {problem}",
                kind.what(),
                path.display(),
                kind.key(),
                kind.flag()
            ),
            SecurityError::Needed { kind, why } => {
                write!(
                    f,
                    "give the {} ({}, {}): {why}",
                    kind.what(),
                    kind.key(),
                    kind.flag()
                )
            }
            SecurityError::NoTlsEndpoint => write!(
                f,
                "TLS options are given but no endpoint is a TLS one, so every link would be plain TCP; \
                 write the endpoints tls/ADDRESS:PORT, e.g. tls/127.0.0.1:7447"
            ),
            SecurityError::UserMissing => write!(
                f,
                "a password file is given without a user name (auth.user, --user); give both"
            ),
            SecurityError::BadUser(user) => write!(
                f,
                "the user name `{user}` is empty, has a `:` or surrounding spaces; give a plain name"
            ),
            SecurityError::EmptyPassword => write!(f, "the password is empty; give the user's password"),
        }
    }
}

impl std::error::Error for SecurityError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SecurityError::File {
                problem: FileProblem::Unreadable(e),
                ..
            } => Some(e),
            _ => None,
        }
    }
}
