//! The checks of the security files before a session opens: read, PEM of
//! the right kind, in the validity period, the key the certificate's, the
//! certificate signed by the CA; the users and password files' format.

use std::path::Path;

use rustls_pemfile::Item;
use rustls_pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use x509_parser::time::ASN1Time;

use super::error::{FileKind, FileProblem, SecurityError};

/// The bytes of `path`, or why they cannot be read.
fn read(path: &Path, kind: FileKind) -> Result<Vec<u8>, SecurityError> {
    std::fs::read(path).map_err(|e| {
        let problem = match e.kind() {
            std::io::ErrorKind::NotFound => FileProblem::NotFound,
            _ => FileProblem::Unreadable(e),
        };
        SecurityError::file(kind, path, problem)
    })
}

/// The text of `path` (UTF-8), or why it cannot be read.
fn read_text(path: &Path, kind: FileKind) -> Result<String, SecurityError> {
    String::from_utf8(read(path, kind)?)
        .map_err(|_| SecurityError::file(kind, path, FileProblem::Corrupt("not UTF-8 text".into())))
}

/// The PEM blocks of `path` (at least one).
fn pem_items(path: &Path, kind: FileKind) -> Result<Vec<Item>, SecurityError> {
    let bytes = read(path, kind)?;
    let items = rustls_pemfile::read_all(&mut bytes.as_slice())
        .collect::<Result<Vec<Item>, _>>()
        .map_err(|e| SecurityError::file(kind, path, FileProblem::Corrupt(e.to_string())))?;
    if items.is_empty() {
        let encrypted = bytes.windows(9).any(|w| w == b"ENCRYPTED");
        let problem = if encrypted {
            FileProblem::EncryptedKey
        } else {
            FileProblem::NotPem
        };
        return Err(SecurityError::file(kind, path, problem));
    }
    Ok(items)
}

/// What a PEM block is, for people.
fn describe(item: &Item) -> &'static str {
    match item {
        Item::X509Certificate(_) => "a certificate",
        Item::Pkcs1Key(_) | Item::Pkcs8Key(_) | Item::Sec1Key(_) => "a private key",
        Item::Csr(_) => "a certificate signing request",
        Item::Crl(_) => "a certificate revocation list",
        _ => "PEM of another kind",
    }
}

/// The certificates of `path` (leaf first), each checked to be in its
/// validity period now.
pub(super) fn certificates(
    path: &Path,
    kind: FileKind,
) -> Result<Vec<CertificateDer<'static>>, SecurityError> {
    let items = pem_items(path, kind)?;
    let certificates: Vec<CertificateDer<'static>> = items
        .iter()
        .filter_map(|item| match item {
            Item::X509Certificate(der) => Some(der.clone()),
            _ => None,
        })
        .collect();
    if certificates.is_empty() {
        let found = items.first().map_or("PEM of another kind", describe);
        return Err(SecurityError::file(
            kind,
            path,
            FileProblem::WrongContent { found },
        ));
    }
    let now = ASN1Time::now();
    for der in &certificates {
        let (_, certificate) = x509_parser::parse_x509_certificate(der)
            .map_err(|e| SecurityError::file(kind, path, FileProblem::Corrupt(e.to_string())))?;
        let validity = certificate.validity();
        if now > validity.not_after {
            let not_after = validity.not_after.to_string();
            return Err(SecurityError::file(
                kind,
                path,
                FileProblem::Expired { not_after },
            ));
        }
        if now < validity.not_before {
            let not_before = validity.not_before.to_string();
            return Err(SecurityError::file(
                kind,
                path,
                FileProblem::NotYetValid { not_before },
            ));
        }
    }
    Ok(certificates)
}

/// The certificates of a CA file: valid now, and at least one a CA.
pub(super) fn authorities(path: &Path) -> Result<Vec<CertificateDer<'static>>, SecurityError> {
    let roots = certificates(path, FileKind::RootCa)?;
    let any_ca = roots.iter().any(|der| {
        x509_parser::parse_x509_certificate(der).is_ok_and(|(_, certificate)| certificate.is_ca())
    });
    if !any_ca {
        return Err(SecurityError::file(FileKind::RootCa, path, FileProblem::NotCa));
    }
    Ok(roots)
}

/// The private key of `path`.
fn private_key(path: &Path) -> Result<PrivateKeyDer<'static>, SecurityError> {
    let items = pem_items(path, FileKind::PrivateKey)?;
    let key = items.iter().find_map(|item| match item {
        Item::Pkcs1Key(key) => Some(PrivateKeyDer::from(key.clone_key())),
        Item::Pkcs8Key(key) => Some(PrivateKeyDer::from(key.clone_key())),
        Item::Sec1Key(key) => Some(PrivateKeyDer::from(key.clone_key())),
        _ => None,
    });
    key.ok_or_else(|| {
        let found = items.first().map_or("PEM of another kind", describe);
        SecurityError::file(FileKind::PrivateKey, path, FileProblem::WrongContent { found })
    })
}

/// Checks that the key in `key_path` is the key of `chain`'s leaf (read
/// from `certificate`).
pub(super) fn key_matches(
    key_path: &Path,
    certificate: &Path,
    chain: &[CertificateDer<'static>],
) -> Result<(), SecurityError> {
    let key = private_key(key_path)?;
    let signing = rustls::crypto::ring::sign::any_supported_type(&key).map_err(|e| {
        SecurityError::file(
            FileKind::PrivateKey,
            key_path,
            FileProblem::Corrupt(e.to_string()),
        )
    })?;
    let certified = rustls::sign::CertifiedKey::new(chain.to_vec(), signing);
    match certified.keys_match() {
        Err(rustls::Error::InconsistentKeys(rustls::InconsistentKeys::KeyMismatch)) => {
            Err(SecurityError::file(
                FileKind::PrivateKey,
                key_path,
                FileProblem::KeyMismatch {
                    certificate: certificate.to_owned(),
                },
            ))
        }
        // A key type whose public key rustls cannot derive: TLS itself
        // will tell.
        _ => Ok(()),
    }
}

/// Checks that `chain` (from `certificate`) leads to one of `roots` (from
/// `ca`) and is for the server side if the node `listens`, the client side
/// otherwise.
pub(super) fn signed_by(
    certificate: &Path,
    chain: &[CertificateDer<'static>],
    ca: &Path,
    roots: &[CertificateDer<'static>],
    listens: bool,
) -> Result<(), SecurityError> {
    let problem = |problem| SecurityError::file(FileKind::Certificate, certificate, problem);
    let anchors: Vec<_> = roots
        .iter()
        .filter_map(|der| webpki::anchor_from_trusted_cert(der).ok())
        .map(|anchor| anchor.to_owned())
        .collect();
    let Some((leaf, intermediates)) = chain.split_first() else {
        return Ok(());
    };
    let leaf =
        webpki::EndEntityCert::try_from(leaf).map_err(|e| problem(FileProblem::Corrupt(e.to_string())))?;
    let (usage, side) = match listens {
        true => (webpki::KeyUsage::server_auth(), "server"),
        false => (webpki::KeyUsage::client_auth(), "client"),
    };
    let verified = leaf.verify_for_usage(
        webpki::ALL_VERIFICATION_ALGS,
        &anchors,
        intermediates,
        UnixTime::now(),
        usage,
        None,
        None,
    );
    match verified {
        Ok(_) => Ok(()),
        Err(e) if format!("{e:?}").starts_with("RequiredEkuNotFound") => {
            Err(problem(FileProblem::WrongUsage { side }))
        }
        Err(webpki::Error::UnknownIssuer) => Err(problem(FileProblem::NotSignedByCa {
            ca: ca.to_owned(),
            detail: "no chain from it to a certificate of that file".into(),
        })),
        Err(e) => Err(problem(FileProblem::NotSignedByCa {
            ca: ca.to_owned(),
            detail: format!("{e:?}"),
        })),
    }
}

/// Checks a users file: at least one line, every non-blank line
/// `user:password` with neither empty.
pub fn check_users_file(path: &Path) -> Result<(), SecurityError> {
    let kind = FileKind::UsersFile;
    let text = read_text(path, kind)?;
    let mut users = 0;
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let bad = |why| SecurityError::file(kind, path, FileProblem::BadLine { line: index + 1, why });
        let (user, password) = line.split_once(':').ok_or_else(|| bad("no `:`"))?;
        if user.trim().is_empty() {
            return Err(bad("empty user"));
        }
        if password.trim().is_empty() {
            return Err(bad("empty password"));
        }
        users += 1;
    }
    if users == 0 {
        return Err(SecurityError::file(kind, path, FileProblem::NoUsers));
    }
    Ok(())
}

/// The password on the first line of `path` (without its line ending).
pub fn read_password_file(path: &Path) -> Result<String, SecurityError> {
    let kind = FileKind::PasswordFile;
    let text = read_text(path, kind)?;
    let password = text.lines().next().unwrap_or("").trim_end_matches('\r');
    if password.is_empty() {
        return Err(SecurityError::file(kind, path, FileProblem::EmptyPassword));
    }
    Ok(password.to_owned())
}
