"""Fixtures for the end-to-end tests: the real ``sideslip serve`` on a free
loopback port, a client connected to it, and a simulated sample log.

The binary is ``$SIDESLIP_BIN`` if set, else ``target/debug/sideslip`` built
by ``cargo build -p sideslip`` at the repository root. If it cannot be
built, or has no ``serve`` subcommand, the end-to-end tests *fail* (they are
part of the suite); ``SIDESLIP_SKIP_E2E=1`` skips them.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Sequence

import pytest

from sideslip import Client

REPO_ROOT = Path(__file__).resolve().parents[3]
READY_PREFIX = "sideslip: serving"
READY_TIMEOUT_S = 60.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _run(cmd: list[str], **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, **kwargs)  # type: ignore[call-overload,no-any-return]


@pytest.fixture(scope="session")
def sideslip_bin() -> Path:
    """The ``sideslip`` binary, checked to have the ``serve`` subcommand."""
    if os.environ.get("SIDESLIP_SKIP_E2E") == "1":
        pytest.skip("end-to-end tests disabled by SIDESLIP_SKIP_E2E=1")
    given = os.environ.get("SIDESLIP_BIN")
    if given:
        path = Path(given)
        if not path.is_file():
            pytest.fail(f"SIDESLIP_BIN={given} is not a file; build it or unset SIDESLIP_BIN")
    else:
        try:
            build = _run(["cargo", "build", "-p", "sideslip"], cwd=REPO_ROOT)
        except FileNotFoundError:
            pytest.fail("cargo not found: install a Rust toolchain, set SIDESLIP_BIN, or SIDESLIP_SKIP_E2E=1")
        if build.returncode != 0:
            pytest.fail(f"`cargo build -p sideslip` failed:\n{build.stderr[-4000:]}")
        path = REPO_ROOT / "target" / "debug" / "sideslip"
    probe = _run([str(path), "serve", "--help"])
    if probe.returncode != 0:
        pytest.fail(
            f"{path} has no working `serve` subcommand (`serve --help` exited {probe.returncode}: "
            f"{(probe.stderr or probe.stdout).strip()[:500]}); the end-to-end tests need the service"
        )
    return path


@dataclass
class Service:
    """A running ``sideslip serve`` process."""

    process: subprocess.Popen[str]
    endpoint: str
    instance: str
    db: Path
    stderr_path: Path
    ready_line: str
    stdout_lines: list[str] = field(default_factory=list)

    def stderr_tail(self, n: int = 4000) -> str:
        """The end of the service's log, for failure messages."""
        try:
            return self.stderr_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def stop(self, timeout: float = 30.0) -> Optional[int]:
        """SIGTERM, then wait; SIGKILL if it does not exit. Returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


def start_service(
    binary: Path, workdir: Path, instance: str = "pytest", protocol: str = "tcp", extra: Sequence[str] = ()
) -> Service:
    """Starts ``sideslip serve`` on a free port (``protocol`` ``tcp`` or
    ``tls``, ``extra`` flags) and waits for its readiness line."""
    port = free_port()
    endpoint = f"{protocol}/127.0.0.1:{port}"
    db = workdir / "x.redb"
    stderr_path = workdir / "serve.stderr"
    stderr = open(stderr_path, "w")
    process = subprocess.Popen(
        [str(binary), "serve", "--listen", endpoint, "--db", str(db), "--instance", instance, *extra],
        stdout=subprocess.PIPE, stderr=stderr, text=True, cwd=workdir,
        env={**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "info")},
    )
    stderr.close()
    ready = threading.Event()
    lines: list[str] = []

    def pump() -> None:  # keeps reading stdout so the pipe never fills
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line.rstrip("\n"))
            if line.startswith(READY_PREFIX):
                ready.set()

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not ready.wait(0.05):
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            process.wait()
            log = stderr_path.read_text(errors="replace")[-4000:]
            pytest.fail(
                f"`sideslip serve` did not print {READY_PREFIX!r} within {READY_TIMEOUT_S} s "
                f"(exit code {process.returncode}); stdout {lines!r}; stderr:\n{log}"
            )
    ready_line = next(line for line in lines if line.startswith(READY_PREFIX))
    return Service(process, endpoint, instance, db, stderr_path, ready_line, lines)


@pytest.fixture
def service(sideslip_bin: Path, tmp_path: Path) -> Iterator[Service]:
    """A fresh service per test (its own port and database), stopped with SIGTERM."""
    svc = start_service(sideslip_bin, tmp_path)
    try:
        yield svc
    finally:
        svc.stop()


@pytest.fixture
def client(service: Service) -> Iterator[Client]:
    """A client connected to the test's service."""
    with Client(connect=[service.endpoint], timeout=10.0) as c:
        yield c


@pytest.fixture(scope="session")
def simulated_log(sideslip_bin: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-vehicle sample log from ``sideslip simulate`` (double lane change, contaminated noise)."""
    out = tmp_path_factory.mktemp("sim") / "log.csv"
    run = _run([str(sideslip_bin), "simulate", "--vehicles", "2", "--id-prefix", "sim", "--out", str(out)])
    if run.returncode != 0:
        pytest.fail(f"`sideslip simulate` failed: {run.stderr.strip()}")
    return out


@pytest.fixture(scope="session")
def reference_estimates(sideslip_bin: Path, simulated_log: Path) -> Path:
    """The Rust in-process estimates for ``simulated_log`` from ``sideslip batch``, if it exists."""
    if _run([str(sideslip_bin), "batch", "--help"]).returncode != 0:
        pytest.skip(
            f"{sideslip_bin} has no `batch` subcommand yet, so there is no Rust reference estimate "
            "log to compare with (the comparison runs once `sideslip batch --input --output --filter` exists)"
        )
    out = simulated_log.with_name("ref.csv")
    run = _run([str(sideslip_bin), "batch", "--input", str(simulated_log), "--output", str(out),
                "--filter", "imcc-aickf"])
    if run.returncode != 0:
        pytest.fail(f"`sideslip batch` failed: {run.stderr.strip()}")
    return out
