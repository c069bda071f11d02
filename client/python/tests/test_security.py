"""Transport security: each bad TLS file gets a message naming it
(:func:`sideslip.check_tls_files`), and end to end against a real
``sideslip serve`` over TLS, with mTLS and with a users file. The
certificates are made at test time with the ``openssl`` commands of
docs/DEPLOY.md, "TLS, step by step" (the tests are skipped without
``openssl``)."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

from conftest import start_service
from sideslip import Client, ConnectError, Sample, TlsFileError, check_tls_files

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def openssl(cwd: Path, *args: str) -> None:
    run = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    assert run.returncode == 0, f"openssl {' '.join(args)}: {run.stderr}"


@dataclass
class Pki:
    dir: Path

    def path(self, name: str) -> str:
        return str(self.dir / name)


def make_ca(dir: Path, name: str) -> None:
    openssl(dir, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
            "-keyout", f"{name}.key", "-out", f"{name}.pem", "-days", "3650", "-subj", f"/CN={name}")


def issue(dir: Path, ca: str, name: str, usage: str) -> None:
    openssl(dir, "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
            "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
    (dir / f"{name}.ext").write_text(f"subjectAltName = DNS:localhost, IP:127.0.0.1\nextendedKeyUsage = {usage}\n")
    openssl(dir, "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
            "-CAcreateserial", "-days", "365", "-extfile", f"{name}.ext", "-out", f"{name}.pem")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pki]:
    """A CA, a server and a client certificate, and a stranger CA's client certificate."""
    dir = tmp_path_factory.mktemp("pki")
    make_ca(dir, "ca")
    issue(dir, "ca", "server", "serverAuth")
    issue(dir, "ca", "client", "clientAuth")
    make_ca(dir, "stranger")
    issue(dir, "stranger", "foreign", "clientAuth")
    yield Pki(dir)


def test_good_client_files_pass(pki: Pki) -> None:
    check_tls_files(pki.path("ca.pem"), pki.path("client.pem"), pki.path("client.key"))
    check_tls_files(pki.path("ca.pem"), None, None)


def refused(root_ca: str, certificate: str, key: str, named: str, why: str) -> str:
    with pytest.raises(TlsFileError) as caught:
        check_tls_files(root_ca, certificate, key)
    message = str(caught.value)
    assert named in message and why in message, message
    return message


def test_missing_unreadable_and_non_pem_files_are_named(pki: Pki, tmp_path: Path) -> None:
    absent = str(tmp_path / "absent.pem")
    refused(absent, pki.path("client.pem"), pki.path("client.key"), absent, "no such file")
    # Tests may run as root, who reads any file: a directory is unreadable for everyone.
    refused(str(tmp_path), pki.path("client.pem"), pki.path("client.key"), str(tmp_path), "cannot be read")
    der = tmp_path / "client.der"
    der.write_bytes(bytes([0x30, 0x82, 0x01, 0x0A, 0x02, 0x82]))
    refused(pki.path("ca.pem"), str(der), pki.path("client.key"), str(der), "is not PEM")


def test_swapped_and_encrypted_files_are_named(pki: Pki, tmp_path: Path) -> None:
    refused(pki.path("ca.pem"), pki.path("client.key"), pki.path("client.pem"), pki.path("client.key"),
            "holds a private key")
    openssl(tmp_path, "pkey", "-in", pki.path("client.key"), "-aes256", "-passout", "pass:secret",
            "-out", "encrypted.key")
    encrypted = str(tmp_path / "encrypted.key")
    refused(pki.path("ca.pem"), pki.path("client.pem"), encrypted, encrypted, "encrypted key")


def test_an_expired_certificate_is_named(pki: Pki, tmp_path: Path) -> None:
    conf = tmp_path / "ca.cnf"
    conf.write_text("[ca]\ndefault_ca = d\n[d]\ndatabase = index.txt\nnew_certs_dir = .\nserial = serial\n"
                    "default_md = sha256\npolicy = p\ncopy_extensions = copy\n[p]\ncommonName = supplied\n")
    (tmp_path / "index.txt").write_text("")
    (tmp_path / "serial").write_text("01\n")
    openssl(tmp_path, "ca", "-batch", "-config", str(conf), "-cert", pki.path("ca.pem"), "-keyfile",
            pki.path("ca.key"), "-in", pki.path("client.csr"), "-out", "old.pem", "-startdate",
            "200101000000Z", "-enddate", "210101000000Z", "-notext")
    old = str(tmp_path / "old.pem")
    message = refused(pki.path("ca.pem"), old, pki.path("client.key"), old, "expired on")
    assert "2021" in message, message


def test_a_key_of_another_certificate_is_named(pki: Pki) -> None:
    message = refused(pki.path("ca.pem"), pki.path("client.pem"), pki.path("server.key"), pki.path("server.key"),
                      "is not the key of the certificate")
    assert pki.path("client.pem") in message, message


def test_a_certificate_of_another_ca_is_named(pki: Pki) -> None:
    message = refused(pki.path("ca.pem"), pki.path("foreign.pem"), pki.path("foreign.key"), pki.path("foreign.pem"),
                      "is not signed by the CA")
    assert pki.path("ca.pem") in message, message


def samples(n: int) -> list[Sample]:
    return [Sample(t_us=k * 10_000, steer=0.02, ax=0.1, yaw_rate=0.01, ay=0.3, speed=20.0) for k in range(n)]


def an_estimate_comes_back(client: Client) -> None:
    sub = client.estimates("py-tls", timeout=20.0)
    client.publish("py-tls", samples(5))
    got = next(iter(sub), None)
    sub.close()
    assert got is not None and got[0] == "py-tls" and got[1].estimates


@pytest.mark.e2e
def test_tls_and_mtls_end_to_end(sideslip_bin: Path, pki: Pki, tmp_path: Path) -> None:
    service = start_service(sideslip_bin, tmp_path, protocol="tls", extra=[
        "--tls-certificate", pki.path("server.pem"), "--tls-private-key", pki.path("server.key"),
        "--tls-root-ca", pki.path("ca.pem"), "--mtls", "true",
    ])
    try:
        with pytest.raises(ConnectError):
            Client(connect=[service.endpoint], tls_root_ca=pki.path("ca.pem"), timeout=10.0)
        with Client(connect=[service.endpoint], tls_root_ca=pki.path("ca.pem"), tls_certificate=pki.path("client.pem"),
                    tls_private_key=pki.path("client.key"), timeout=10.0) as client:
            an_estimate_comes_back(client)
    finally:
        service.stop()


@pytest.mark.e2e
def test_a_wrong_password_is_refused_and_the_right_one_admitted(sideslip_bin: Path, tmp_path: Path) -> None:
    users = tmp_path / "users"
    users.write_text("fleet:right-password\n")
    service = start_service(sideslip_bin, tmp_path, extra=["--users-file", str(users)])
    try:
        with pytest.raises(ConnectError):
            Client(connect=[service.endpoint], user="fleet", password="wrong", timeout=10.0)
        with Client(connect=[service.endpoint], user="fleet", password="right-password", timeout=10.0) as client:
            an_estimate_comes_back(client)
    finally:
        service.stop()
