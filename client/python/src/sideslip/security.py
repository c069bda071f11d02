"""Transport security of the client's Zenoh session: TLS files and
user/password (docs/DEPLOY.md, "TLS, step by step").

:func:`check_tls_files` checks the files before the session opens, because
Zenoh's own errors do not say which file is wrong: each problem raises
:class:`TlsFileError` naming the file, why, and what to do. The checks
mirror the Rust ones (``sideslip_proto::security``) with the standard
library's :mod:`ssl`: missing, unreadable, not PEM, the wrong kind of PEM,
an encrypted key, an expired certificate, a key that is not the
certificate's, a certificate not signed by the CA.

>>> zenoh_settings("ca.pem", None, None, True, "fleet", "s3cret")[0]
('transport/link/tls/root_ca_certificate', '"ca.pem"')
"""

from __future__ import annotations

import json
import os
import ssl
import time
from typing import Optional

from .errors import SideslipError

GUIDE = 'docs/DEPLOY.md, "TLS, step by step"'


class TlsFileError(SideslipError, ValueError):
    """A TLS file that cannot be used.

    Attributes:
        path: the file as given.
        option: the :class:`~sideslip.Client` argument that named it.
    """

    def __init__(self, option: str, path: str, problem: str) -> None:
        super().__init__(f"TLS file {path} ({option}): {problem}")
        self.option = option
        self.path = path


def _read(option: str, path: str) -> bytes:
    if not os.path.lexists(path):
        raise TlsFileError(option, path, "no such file; check the path (a relative path is taken "
                                         "from the working directory)")
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as exc:
        raise TlsFileError(option, path, f"cannot be read ({exc.strerror or exc}); make it readable "
                                         "by the user this program runs as (chmod, chown)") from None


def _pem(option: str, path: str, wanted: str) -> bytes:
    """The file's bytes, checked to hold PEM of the ``wanted`` kind
    (``certificate`` or ``key``)."""
    data = _read(option, path)
    if b"-----BEGIN " not in data:
        raise TlsFileError(option, path, "is not PEM (no -----BEGIN ...----- block); convert a DER file "
                                         "with `openssl x509 -inform der -in FILE -out FILE.pem` (a certificate) "
                                         "or `openssl pkey -inform der -in FILE -out FILE.pem` (a key)")
    has_certificate = b"-----BEGIN CERTIFICATE-----" in data
    has_key = b"PRIVATE KEY-----" in data
    if wanted == "key" and b"-----BEGIN ENCRYPTED PRIVATE KEY-----" in data:
        raise TlsFileError(option, path, "is an encrypted key; Zenoh needs it unencrypted: "
                                         "`openssl pkey -in FILE -out FILE.plain`, readable by this "
                                         "program's user only (chmod 600)")
    if wanted == "certificate" and not has_certificate:
        found = "a private key" if has_key else "PEM of another kind"
        raise TlsFileError(option, path, f"holds {found}, not a certificate; are the certificate and key "
                                         "files swapped?")
    if wanted == "key" and not has_key:
        found = "a certificate" if has_certificate else "PEM of another kind"
        raise TlsFileError(option, path, f"holds {found}, not a private key; are the certificate and key "
                                         "files swapped?")
    return data


def _check_validity(option: str, path: str) -> None:
    """The first certificate of the file is in its validity period."""
    decode = getattr(getattr(ssl, "_ssl", None), "_test_decode_cert", None)
    if decode is None:  # not in this Python: the TLS handshake will tell
        return
    try:
        info = decode(path)
        not_before = ssl.cert_time_to_seconds(info["notBefore"])
        not_after = ssl.cert_time_to_seconds(info["notAfter"])
    except (ssl.SSLError, KeyError, ValueError) as exc:
        raise TlsFileError(option, path, f"has a broken certificate ({exc}); copy the file again "
                                         "from where it was made") from None
    now = time.time()
    if now > not_after:
        raise TlsFileError(option, path, f"expired on {info['notAfter']}; issue a new certificate ({GUIDE})")
    if now < not_before:
        raise TlsFileError(option, path, f"is not valid before {info['notBefore']}; check this host's "
                                         "clock, or issue a new certificate")


def _handshake(server: ssl.SSLContext, client: ssl.SSLContext) -> None:
    """A TLS handshake in memory; raises the side's verification error."""
    c_in, c_out, s_in, s_out = (ssl.MemoryBIO() for _ in range(4))
    c = client.wrap_bio(c_in, c_out, server_side=False)
    s = server.wrap_bio(s_in, s_out, server_side=True)
    done = [False, False]
    for _ in range(20):
        for i, side in enumerate((c, s)):
            if not done[i]:
                try:
                    side.do_handshake()
                    done[i] = True
                except ssl.SSLWantReadError:
                    pass
        if c_out.pending:
            s_in.write(c_out.read())
        if s_out.pending:
            c_in.write(s_out.read())
        if all(done):
            return


def _check_signed_by(ca: str, certificate: str, key: str) -> None:
    """The client certificate is signed by the CA: a TLS handshake in memory
    in which a server that trusts ``ca`` asks for the certificate."""
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(certificate, key)
    server.verify_mode = ssl.CERT_REQUIRED
    server.load_verify_locations(ca)
    client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client.check_hostname = False
    client.verify_mode = ssl.CERT_NONE
    client.load_cert_chain(certificate, key)
    try:
        _handshake(server, client)
    except ssl.SSLCertVerificationError as exc:
        raise TlsFileError("tls_certificate", certificate,
                           f"is not signed by the CA in {ca} ({exc.verify_message}); issue it from that CA, "
                           "or give the CA that signed it (a CA file may hold several CA certificates)") from None
    except ssl.SSLError:
        return  # not a verification problem: Zenoh's handshake will tell


def check_tls_files(
    root_ca: Optional[str], certificate: Optional[str], private_key: Optional[str]
) -> None:
    """Checks the client's TLS files; raises :class:`TlsFileError` naming
    the first bad one."""
    if (certificate is None) != (private_key is None):
        missing = "tls_private_key" if private_key is None else "tls_certificate"
        raise ValueError(f"give {missing} too: a client certificate needs its key and the reverse")
    if root_ca is not None:
        _pem("tls_root_ca", root_ca, "certificate")
        _check_validity("tls_root_ca", root_ca)
        try:
            ssl.create_default_context(cafile=root_ca)
        except ssl.SSLError as exc:
            raise TlsFileError("tls_root_ca", root_ca, f"is not a usable CA file ({exc.reason})") from None
    if certificate is None or private_key is None:
        return
    _pem("tls_certificate", certificate, "certificate")
    _pem("tls_private_key", private_key, "key")
    _check_validity("tls_certificate", certificate)
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_cert_chain(certificate, private_key)
    except ssl.SSLError as exc:
        if "KEY_VALUES_MISMATCH" in str(exc) or "key values mismatch" in str(exc):
            raise TlsFileError("tls_private_key", private_key,
                               f"is not the key of the certificate {certificate}; give the key the certificate "
                               f"was issued for, or issue a certificate for this key ({GUIDE})") from None
        raise TlsFileError("tls_private_key", private_key, f"cannot be used with {certificate} ({exc.reason})") from None
    if root_ca is not None:
        _check_signed_by(root_ca, certificate, private_key)


def zenoh_settings(
    root_ca: Optional[str],
    certificate: Optional[str],
    private_key: Optional[str],
    verify_name: bool,
    user: Optional[str],
    password: Optional[str],
) -> list[tuple[str, str]]:
    """The Zenoh configuration keys and JSON5 values of a client's security
    options (the same as the Rust client's): a client certificate is always
    presented (mTLS)."""
    settings: list[tuple[str, str]] = []
    if root_ca is not None:
        settings.append(("transport/link/tls/root_ca_certificate", json.dumps(root_ca)))
    if certificate is not None and private_key is not None:
        settings.append(("transport/link/tls/connect_certificate", json.dumps(certificate)))
        settings.append(("transport/link/tls/connect_private_key", json.dumps(private_key)))
    if root_ca is not None or certificate is not None or not verify_name:
        settings.append(("transport/link/tls/enable_mtls", json.dumps(certificate is not None)))
        settings.append(("transport/link/tls/verify_name_on_connect", json.dumps(verify_name)))
    if user is not None or password is not None:
        if not user or not password or ":" in user:
            raise ValueError("give both user and password (a user name without `:`), or neither")
        settings.append(("transport/auth/usrpwd/user", json.dumps(user)))
        settings.append(("transport/auth/usrpwd/password", json.dumps(password)))
    return settings


__all__ = ["TlsFileError", "check_tls_files", "zenoh_settings"]
