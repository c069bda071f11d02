//! Throwaway certificate authorities and certificates made at run time
//! (feature `throwaway-certs`, rcgen on ring): for the TLS tests and
//! `sideslip bench --tls`, never for a deployment (their keys sit
//! unprotected in a temporary directory).
//!
//! ```
//! use sideslip_proto::security::throwaway::{Authority, Usage};
//! let dir = std::env::temp_dir().join(format!("sideslip-doc-pki-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let ca = Authority::new("doc CA").unwrap();
//! let ca_file = ca.write(&dir.join("ca.pem")).unwrap();
//! let server = ca.issue(&dir, "server", Usage::Server).unwrap();
//! assert!(server.certificate.exists() && server.private_key.exists() && ca_file.exists());
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};

/// What a certificate is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Usage {
    /// A TLS server (the service): names `localhost` and `127.0.0.1`.
    Server,
    /// A TLS client (mTLS).
    Client,
    /// A TLS server whose validity ended in 2021.
    ExpiredServer,
}

/// A certificate file and its key file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Issued {
    /// The certificate (PEM).
    pub certificate: PathBuf,
    /// Its private key (PEM, PKCS#8).
    pub private_key: PathBuf,
}

/// A self-signed CA that issues certificates.
pub struct Authority {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

fn failed(what: &str, e: impl std::fmt::Display) -> String {
    format!("cannot make the {what}: {e}")
}

impl Authority {
    /// A new CA whose subject's common name is `name`.
    pub fn new(name: &str) -> Result<Self, String> {
        let mut params = CertificateParams::new(Vec::<String>::new()).map_err(|e| failed("CA", e))?;
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        params.distinguished_name.push(DnType::CommonName, name);
        let key = KeyPair::generate().map_err(|e| failed("CA key", e))?;
        let issuer = CertifiedIssuer::self_signed(params, key).map_err(|e| failed("CA", e))?;
        Ok(Self { issuer })
    }

    /// Writes the CA's certificate to `path`; returns the path.
    pub fn write(&self, path: &Path) -> Result<PathBuf, String> {
        write(path, &self.issuer.pem())?;
        Ok(path.to_owned())
    }

    /// Issues a certificate for `usage` with a new key, written to
    /// `dir/{name}.pem` and `dir/{name}.key`.
    pub fn issue(&self, dir: &Path, name: &str, usage: Usage) -> Result<Issued, String> {
        let names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
        let mut params = CertificateParams::new(names).map_err(|e| failed(name, e))?;
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![match usage {
            Usage::Server | Usage::ExpiredServer => ExtendedKeyUsagePurpose::ServerAuth,
            Usage::Client => ExtendedKeyUsagePurpose::ClientAuth,
        }];
        if usage == Usage::ExpiredServer {
            params.not_before = rcgen::date_time_ymd(2020, 1, 1);
            params.not_after = rcgen::date_time_ymd(2021, 1, 1);
        }
        let key = KeyPair::generate().map_err(|e| failed("key", e))?;
        let certificate = params
            .signed_by(&key, &*self.issuer)
            .map_err(|e| failed(name, e))?;
        let issued = Issued {
            certificate: dir.join(format!("{name}.pem")),
            private_key: dir.join(format!("{name}.key")),
        };
        write(&issued.certificate, &certificate.pem())?;
        write(&issued.private_key, &key.serialize_pem())?;
        Ok(issued)
    }
}

fn write(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A CA, a server certificate for `localhost`/`127.0.0.1` and a client
/// certificate, in `dir`.
#[derive(Debug, Clone)]
pub struct Pki {
    /// The CA certificate.
    pub ca: PathBuf,
    /// The server's certificate and key.
    pub server: Issued,
    /// The client's certificate and key.
    pub client: Issued,
}

impl Pki {
    /// Makes the files in `dir` (which must exist).
    pub fn generate(dir: &Path) -> Result<Self, String> {
        let authority = Authority::new("sideslip throwaway CA")?;
        Ok(Self {
            ca: authority.write(&dir.join("ca.pem"))?,
            server: authority.issue(dir, "server", Usage::Server)?,
            client: authority.issue(dir, "client", Usage::Client)?,
        })
    }
}
