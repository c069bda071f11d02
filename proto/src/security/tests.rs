//! Each bad security file gets a message that names the file and the
//! problem: certificates made at test time with [`super::throwaway`].

use std::path::{Path, PathBuf};

use super::throwaway::{Authority, Issued, Usage};
use super::*;

/// A fresh directory for one test, removed on drop.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let dir = std::env::temp_dir().join(format!("sideslip-security-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Dir(dir)
    }

    fn write(&self, name: &str, text: &[u8]) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A CA file and a server certificate it signed.
fn pki(dir: &Dir) -> (Authority, PathBuf, Issued) {
    let ca = Authority::new("test CA").unwrap();
    let ca_file = ca.write(&dir.0.join("ca.pem")).unwrap();
    let server = ca.issue(&dir.0, "server", Usage::Server).unwrap();
    (ca, ca_file, server)
}

fn server_tls(ca: &Path, issued: &Issued) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(ca.to_owned()),
        certificate: Some(issued.certificate.clone()),
        private_key: Some(issued.private_key.clone()),
        ..TlsConfig::default()
    }
}

const LISTEN: &[&str] = &["tls/127.0.0.1:7447"];

/// The check's message for a listener with `tls`; asserts it names `file`
/// and says `why`.
fn refused(tls: &TlsConfig, file: &Path, why: &str) -> String {
    let listen: Vec<String> = LISTEN.iter().map(|e| e.to_string()).collect();
    let message = check_tls(tls, &listen, &[])
        .expect_err("the check refuses")
        .to_string();
    assert!(
        message.contains(&file.display().to_string()),
        "does not name {}: {message}",
        file.display()
    );
    assert!(message.contains(why), "does not say `{why}`: {message}");
    message
}

#[test]
fn good_files_pass_for_a_listener_and_a_client() {
    let dir = Dir::new("good");
    let (ca, ca_file, server) = pki(&dir);
    let listen: Vec<String> = LISTEN.iter().map(|e| e.to_string()).collect();
    check_tls(&server_tls(&ca_file, &server), &listen, &[]).unwrap();
    let client = ca.issue(&dir.0, "client", Usage::Client).unwrap();
    let tls = TlsConfig {
        mtls: true,
        ..server_tls(&ca_file, &client)
    };
    check_tls(&tls, &[], &listen).unwrap();
}

#[test]
fn a_missing_file_is_named() {
    let dir = Dir::new("missing");
    let (_, ca_file, server) = pki(&dir);
    let absent = dir.0.join("absent.pem");
    let tls = TlsConfig {
        certificate: Some(absent.clone()),
        ..server_tls(&ca_file, &server)
    };
    let message = refused(&tls, &absent, "no such file");
    assert!(message.contains("--tls-certificate"), "{message}");
}

#[test]
fn an_unreadable_file_is_named() {
    // Tests may run as root, who reads any file whatever its mode: a
    // directory is unreadable as a file for everyone.
    let dir = Dir::new("unreadable");
    let (_, ca_file, server) = pki(&dir);
    let tls = TlsConfig {
        root_ca_certificate: Some(dir.0.clone()),
        ..server_tls(&ca_file, &server)
    };
    refused(&tls, &dir.0, "cannot be read");
}

#[test]
fn a_non_pem_file_is_named() {
    let dir = Dir::new("notpem");
    let (_, ca_file, server) = pki(&dir);
    let der = dir.write("server.der", &[0x30, 0x82, 0x01, 0x0a, 0x02, 0x82]);
    let tls = TlsConfig {
        certificate: Some(der.clone()),
        ..server_tls(&ca_file, &server)
    };
    refused(&tls, &der, "is not PEM");
    let encrypted = dir.write(
        "encrypted.key",
        b"-----BEGIN ENCRYPTED PRIVATE KEY-----\nMIIBvTBXBgkqhkiG9w0BBQ0wSjApBgkqhkiG9w0BBQwwHAQI\n-----END ENCRYPTED PRIVATE KEY-----\n",
    );
    let tls = TlsConfig {
        private_key: Some(encrypted.clone()),
        ..server_tls(&ca_file, &server)
    };
    refused(&tls, &encrypted, "encrypted key");
}

#[test]
fn swapped_certificate_and_key_are_named() {
    let dir = Dir::new("swapped");
    let (_, ca_file, server) = pki(&dir);
    let tls = TlsConfig {
        certificate: Some(server.private_key.clone()),
        private_key: Some(server.certificate.clone()),
        ..server_tls(&ca_file, &server)
    };
    refused(&tls, &server.private_key, "holds a private key");
}

#[test]
fn an_expired_certificate_is_named() {
    let dir = Dir::new("expired");
    let (ca, ca_file, _) = pki(&dir);
    let old = ca.issue(&dir.0, "old", Usage::ExpiredServer).unwrap();
    let message = refused(&server_tls(&ca_file, &old), &old.certificate, "expired on");
    assert!(message.contains("2021"), "{message}");
}

#[test]
fn a_key_of_another_certificate_is_named() {
    let dir = Dir::new("mismatch");
    let (ca, ca_file, server) = pki(&dir);
    let other = ca.issue(&dir.0, "other", Usage::Server).unwrap();
    let tls = TlsConfig {
        private_key: Some(other.private_key.clone()),
        ..server_tls(&ca_file, &server)
    };
    let message = refused(&tls, &other.private_key, "is not the key of the certificate");
    assert!(
        message.contains(&server.certificate.display().to_string()),
        "{message}"
    );
}

#[test]
fn a_certificate_of_another_ca_is_named() {
    let dir = Dir::new("otherca");
    let (_, ca_file, _) = pki(&dir);
    let stranger = Authority::new("another CA").unwrap();
    let foreign = stranger.issue(&dir.0, "foreign", Usage::Server).unwrap();
    let message = refused(
        &server_tls(&ca_file, &foreign),
        &foreign.certificate,
        "is not signed by the CA",
    );
    assert!(message.contains(&ca_file.display().to_string()), "{message}");
}

#[test]
fn a_leaf_given_as_the_ca_and_a_client_certificate_on_a_listener_are_named() {
    let dir = Dir::new("notca");
    let (ca, ca_file, server) = pki(&dir);
    refused(
        &server_tls(&server.certificate, &server),
        &server.certificate,
        "holds no CA certificate",
    );
    let client = ca.issue(&dir.0, "client", Usage::Client).unwrap();
    refused(&server_tls(&ca_file, &client), &client.certificate, "serverAuth");
}

#[test]
fn bad_users_and_password_files_are_named() {
    let dir = Dir::new("users");
    let users = dir.write("users", b"fleet:s3cret\nbackend\n");
    let message = check_users_file(&users).unwrap_err().to_string();
    assert!(
        message.contains(&users.display().to_string()) && message.contains("line 2"),
        "{message}"
    );
    let empty = dir.write("empty-users", b"\n\n");
    let message = check_users_file(&empty).unwrap_err().to_string();
    assert!(message.contains("every client in"), "{message}");
    check_users_file(&dir.write("good-users", b"fleet:s3cret\n\nbackend: pw2\n")).unwrap();
    let password = dir.write("password", b"\nsecond line\n");
    let auth = AuthConfig {
        user: Some("fleet".into()),
        password_file: Some(password.clone()),
        ..AuthConfig::default()
    };
    let message = auth.resolve().unwrap_err().to_string();
    assert!(
        message.contains(&password.display().to_string()) && message.contains("empty first line"),
        "{message}"
    );
    std::fs::write(&password, "s3cret\r\n").unwrap();
    let credentials = auth.resolve().unwrap().expect("credentials");
    assert_eq!(credentials, Credentials::new("fleet", "s3cret").unwrap());
}
