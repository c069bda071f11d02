"""End-to-end tests against a real ``sideslip serve`` (fixtures in
``conftest.py``): estimates equal to the Rust batch engine's, one estimate
per accepted sample, rejections as events, state/config/status queries,
service error messages, invalid ids and garbage input.

They fail if the binary cannot be built or lacks ``serve``; set
``SIDESLIP_SKIP_E2E=1`` to skip them.
"""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import pytest

from conftest import Service
from sideslip import (
    Client,
    EstimateBatch,
    Event,
    EventKind,
    FilterKind,
    NoReply,
    RejectReason,
    Sample,
    SampleBatch,
    ServiceError,
    ServiceStatus,
    VehicleState,
    codec,
)
from sideslip.csvlog import read_estimates, read_sample_log

pytestmark = pytest.mark.e2e

TOL = 1e-12


def wait_until(what: str, condition: Callable[[], Optional[object]], timeout: float = 10.0) -> object:
    """Polls ``condition`` until it returns something truthy; fails naming ``what``."""
    deadline = time.monotonic() + timeout
    while True:
        result = condition()
        if result:
            return result
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def wait_for_counter(client: Client, reason: RejectReason, at_least: int) -> ServiceStatus:
    def check() -> Optional[ServiceStatus]:
        status = client.status()
        return status if status.counter(reason) >= at_least else None

    return wait_until(f"status counter {reason} >= {at_least}", check)  # type: ignore[return-value]


class EventLog:
    """Collects a vehicle's events from a callback subscription."""

    def __init__(self, client: Client, vehicle_id: str = "*") -> None:
        self.events: list[Event] = []
        self._lock = threading.Lock()
        client.events(vehicle_id, callback=self._on_event)

    def _on_event(self, vehicle_id: str, event: Event) -> None:
        with self._lock:
            self.events.append(event)

    def rejected(self, reason: RejectReason) -> list[Event]:
        with self._lock:
            return [e for e in self.events if e.kind is EventKind.SAMPLE_REJECTED and e.reason is reason]

    def of_kind(self, kind: EventKind) -> list[Event]:
        with self._lock:
            return [e for e in self.events if e.kind is kind]


def samples(n: int, start_us: int = 0, step_us: int = 10_000) -> list[Sample]:
    """A gentle, plausible drive: 20 m/s, small steering."""
    return [
        Sample(start_us + i * step_us, 0.02 * math.sin(i / 20), 0.1, 0.002 * math.sin(i / 20), 0.05, 20.0)
        for i in range(n)
    ]


def test_ready_line_and_liveliness(service: Service, client: Client) -> None:
    assert re.match(r"sideslip: serving instance pytest on .*tcp/127\.0\.0\.1:\d+", service.ready_line), service.ready_line
    assert client.instances() == ["pytest"]
    status = client.status()
    assert status.instance == "pytest" and status.version_string.startswith("sideslip")
    assert status.workers >= 1 and status.vehicles == 0


def test_estimates_equal_the_rust_batch_reference(
    service: Service, client: Client, simulated_log: Path, reference_estimates: Path
) -> None:
    fleet = read_sample_log(simulated_log)
    reference: dict[tuple[str, int], object] = {(vid, e.t_us): e for vid, e in read_estimates(reference_estimates)}
    total = sum(len(s) for s in fleet.values())
    assert len(reference) == total, "the reference has one estimate per sample"
    sub = client.estimates(timeout=30.0)
    for vehicle_id, vehicle_samples in fleet.items():
        client.publish(vehicle_id, vehicle_samples, batch_size=100)
    received: dict[tuple[str, int], object] = {}
    for vehicle_id, batch in sub:
        for e in batch.estimates:
            received[(vehicle_id, e.t_us)] = e
        if len(received) >= total:
            break
    sub.close()
    assert len(received) == total, f"{len(received)} of {total} estimates arrived"
    worst = 0.0
    for key, ref in reference.items():
        got = received[key]
        for name in ("yaw_rate", "beta", "speed"):
            worst = max(worst, abs(getattr(got, name) - getattr(ref, name)))
        for g, r in zip(got.covariance, ref.covariance):  # type: ignore[attr-defined]
            assert math.isclose(g, r, rel_tol=TOL, abs_tol=TOL), (key, got, ref)
        assert (got.nis is None) == (ref.nis is None), key  # type: ignore[attr-defined]
        if got.nis is not None:  # type: ignore[attr-defined]
            assert math.isclose(got.nis, ref.nis, rel_tol=TOL, abs_tol=TOL), key  # type: ignore[attr-defined]
        assert (got.iterations, got.flags) == (ref.iterations, ref.flags), key  # type: ignore[attr-defined]
    assert worst <= TOL, f"largest state difference {worst}"


def test_one_estimate_per_accepted_sample_and_rejections_as_events(client: Client) -> None:
    events = EventLog(client, "car-1")
    sub = client.estimates("car-1", timeout=10.0)
    s = samples(4)
    batch = [s[0], s[1], s[1], Sample(5_000, 0.0, 0.0, None, None, 20.0), s[2], s[3]]
    assert client.publish("car-1", batch) == 1
    vehicle_id, estimates = next(sub)
    assert vehicle_id == "car-1"
    assert [e.t_us for e in estimates.estimates] == [0, 10_000, 20_000, 30_000]
    assert "INITIALISED" in estimates.estimates[0].flag_names()
    for e in estimates.estimates:
        assert all(math.isfinite(v) for v in (e.yaw_rate, e.beta, e.speed, *e.covariance))
    dup = wait_until("a duplicate event", lambda: events.rejected(RejectReason.DUPLICATE))
    old = wait_until("an out_of_order event", lambda: events.rejected(RejectReason.OUT_OF_ORDER))
    assert dup[0].t_us == 10_000 and old[0].t_us == 5_000  # type: ignore[index]
    assert dup[0].vehicle_id == "car-1" and dup[0].message  # type: ignore[index]
    wait_until("a filter_created event", lambda: events.of_kind(EventKind.FILTER_CREATED))
    state = client.state("car-1")
    assert state.samples_accepted == 4 and state.samples_rejected == 2
    assert state.last is not None and state.last == estimates.estimates[-1]
    assert state.filter is FilterKind.IMCC_AICKF
    assert set(client.states()) == {"car-1"}


def test_json_and_postcard_clients_get_identical_estimates(service: Service, client: Client) -> None:
    with Client(connect=[service.endpoint], codec="json", timeout=10.0) as json_client:
        subs = {vid: client.estimates(vid, timeout=10.0) for vid in ("pc-1", "js-1")}
        client.publish("pc-1", samples(150))
        json_client.publish("js-1", samples(150))
        got = {}
        for vid, sub in subs.items():
            got[vid] = [e for _, b in (next(sub), next(sub)) for e in b.estimates]
        assert len(got["pc-1"]) == 150 and got["pc-1"] == got["js-1"]
        assert json_client.state("js-1").samples_accepted == 150  # reply asked for with ?encoding=json
        assert json_client.config("js-1").is_complete()


def test_unknown_vehicle_and_no_reply(service: Service, client: Client) -> None:
    with pytest.raises(ServiceError) as info:
        client.state("nobody")
    assert info.value.code == "unknown_vehicle" and info.value.message
    with Client(connect=[service.endpoint], prefix="elsewhere", timeout=1.0) as other:
        with pytest.raises(NoReply):
            other.state("car-1")


def test_config_get_set_and_invalid_config(client: Client) -> None:
    events = EventLog(client, "car-c")
    before = client.config("car-c")
    assert before.is_complete(), "a config reply has every field set"
    applied = client.set_config("car-c", {"filter": {"kind": "ckf", "max_gap": 0.25}})
    assert applied.is_complete()
    assert applied.filter.kind is FilterKind.CKF and applied.filter.max_gap == 0.25
    assert applied.filter.window == before.filter.window, "a partial config keeps the other fields"
    assert client.config("car-c") == applied
    with pytest.raises(ServiceError) as info:
        client.set_config("car-c", {"filter": {"window": 0}})
    assert info.value.code == "invalid_config"
    assert "window" in info.value.message, info.value.message
    assert str(info.value).startswith("invalid_config: ")
    assert client.config("car-c") == applied, "nothing changes after a rejected config"
    wait_for_counter(client, RejectReason.INVALID_CONFIG, 1)
    client.publish("car-c", samples(3))
    wait_until("a config_changed event", lambda: events.of_kind(EventKind.CONFIG_CHANGED))
    assert client.state("car-c").filter is FilterKind.CKF


def test_invalid_vehicle_ids(client: Client) -> None:
    long_id = "a" * 129
    with pytest.raises(ValueError, match="129 bytes long: it must be 1 to 128 bytes"):
        client.publish(long_id, samples(1))
    with pytest.raises(ValueError, match="' ' at byte 3"):
        client.state("car 1")
    # Bypassing the client's check: the service rejects and counts it.
    data, encoding = codec.encode(SampleBatch(samples(2)))
    client.put_raw(f"sideslip/v1/vehicles/{long_id}/samples", data, encoding)
    wait_for_counter(client, RejectReason.INVALID_VEHICLE_ID, 1)
    with pytest.raises(ServiceError) as info:
        client.query(f"sideslip/v1/vehicles/{long_id}/state", VehicleState)
    assert info.value.code == "invalid_vehicle_id" and info.value.message


def test_service_survives_garbage(client: Client) -> None:
    events = EventLog(client, "car-g")
    key = "sideslip/v1/vehicles/car-g/samples"
    postcard = codec.encoding_string("SampleBatch")
    valid, _ = codec.encode(SampleBatch(samples(3)))
    client.put_raw(key, b"\x01\x05\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff", postcard)  # bad varint
    client.put_raw(key, valid[:-3], postcard)  # truncated
    client.put_raw(key, b"\x02" + valid[1:], postcard)  # version 2
    client.put_raw(key, valid, None)  # no encoding (zenoh/bytes)
    client.put_raw(key, b"{not json", "application/json")
    status = wait_for_counter(client, RejectReason.MALFORMED_PAYLOAD, 2)
    for reason in (RejectReason.TRUNCATED, RejectReason.UNSUPPORTED_VERSION, RejectReason.WRONG_ENCODING):
        status = wait_for_counter(client, reason, 1)
    assert status.vehicles == 0, "no filter was created from garbage"
    wait_until("a malformed_payload event", lambda: events.rejected(RejectReason.MALFORMED_PAYLOAD))
    sub = client.estimates("car-g", timeout=10.0)
    client.publish("car-g", samples(3))
    _, batch = next(sub)
    assert [e.t_us for e in batch.estimates] == [0, 10_000, 20_000]


def test_sigterm_shuts_down_cleanly(service: Service, client: Client) -> None:
    sub = client.estimates("car-s", timeout=10.0)
    client.publish("car-s", samples(10))
    assert next(sub)[1].estimates
    assert service.stop() == 0, f"exit code after SIGTERM; stderr:\n{service.stderr_tail()}"
    assert service.db.exists(), "the checkpoint database was written"
