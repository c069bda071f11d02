"""End-to-end tests of the fleet gateway against a real ``sideslip serve``
(fixtures in ``conftest.py``): samples through :class:`FleetPublisher` on
the shard keys come back through :class:`FleetSubscriber` as the same
estimates the Rust batch engine computes, every one, each vehicle's in order.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sideslip import Client, FleetPublisher, FleetSubscriber, shard_of
from sideslip.csvlog import read_estimates, read_sample_log

from test_e2e import TOL, samples, wait_until

pytestmark = pytest.mark.e2e


def test_fleet_estimates_equal_the_rust_batch_reference(
    client: Client, simulated_log: Path, reference_estimates: Path
) -> None:
    fleet = read_sample_log(simulated_log)
    reference = {(vid, e.t_us): e for vid, e in read_estimates(reference_estimates)}
    total = sum(len(s) for s in fleet.values())
    sub = FleetSubscriber(client, timeout=30.0, limit=total)
    with FleetPublisher(client, period_ms=10, max_samples=1000) as pub:
        longest = max(len(s) for s in fleet.values())
        for k in range(0, longest, 10):  # interleaved, ten samples a vehicle at a time
            for vehicle_id, vehicle_samples in fleet.items():
                pub.add(vehicle_id, vehicle_samples[k : k + 10])
    received = {(vid, e.t_us): e for vid, e in sub}
    assert len(received) == total, f"{len(received)} of {total} estimates arrived"
    for key, ref in reference.items():
        got = received[key]
        for name in ("yaw_rate", "beta", "speed"):
            assert math.isclose(getattr(got, name), getattr(ref, name), rel_tol=TOL, abs_tol=TOL), (key, name)
        assert (got.iterations, got.flags) == (ref.iterations, ref.flags), key


def test_fleet_every_sample_is_answered_in_order(client: Client) -> None:
    vehicles = [f"gw-{k}" for k in range(300)]
    per_vehicle = 30
    sub = FleetSubscriber(client, timeout=30.0, limit=len(vehicles) * per_vehicle)
    drive = samples(per_vehicle)
    with FleetPublisher(client, period_ms=10, max_samples=500) as pub:
        for s in drive:
            for vehicle_id in vehicles:
                pub.add(vehicle_id, s)
        assert len(pub.shards_used) <= 256
    got: dict[str, list[int]] = {}
    for vehicle_id, estimate in sub:
        got.setdefault(vehicle_id, []).append(estimate.t_us)
    expected = [s.t_us for s in drive]
    assert {v: got.get(v) for v in vehicles} == {v: expected for v in vehicles}
    wait_until("status to count the fleet's samples",
               lambda: client.status().samples_in >= len(vehicles) * per_vehicle)
    assert len({shard_of(v) for v in vehicles}) > 100  # the test really spans many shards


def test_fleet_gateway_keys_and_the_fleet_file_keep_a_gateway_to_its_own_vehicles(
    sideslip_bin: Path, tmp_path: Path
) -> None:
    """With ``sideslip serve --fleet``: gw-a's publisher (``gateway="gw-a"``) gets its own
    vehicles estimated; its entries for gw-b's vehicle in a shard both share are counted as
    ``not_owned`` and never estimated; gw-b's vehicle from gw-b's publisher is estimated."""
    from conftest import start_service

    from sideslip import RejectReason

    shards = 4
    own = [v for v in (f"a-{k}" for k in range(40)) if shard_of(v, shards) == 1][:2]
    other = next(v for v in (f"b-{k}" for k in range(40)) if shard_of(v, shards) == 1)
    fleet = tmp_path / "fleet.csv"
    fleet.write_text("vehicle_id,gateway\n" + "".join(f"{v},gw-a\n" for v in own) + f"{other},gw-b\n")
    svc = start_service(sideslip_bin, tmp_path, extra=["--fleet", str(fleet), "--shard-count", str(shards)])
    try:
        with Client(connect=[svc.endpoint], timeout=10.0) as client:
            drive = samples(20)
            sub = FleetSubscriber(client, shard_count=shards, timeout=30.0, limit=3 * len(drive))
            with FleetPublisher(client, shard_count=shards, period_ms=10, gateway="gw-a") as gw_a:
                for vehicle_id in [*own, other]:
                    gw_a.add(vehicle_id, drive)
            with FleetPublisher(client, shard_count=shards, period_ms=10, gateway="gw-b") as gw_b:
                gw_b.add(other, drive)
            got: dict[str, int] = {}
            for vehicle_id, _ in sub:
                got[vehicle_id] = got.get(vehicle_id, 0) + 1
            assert got == {own[0]: 20, own[1]: 20, other: 20}
            wait_until("not_owned to be counted",
                       lambda: client.status().counters.get(RejectReason.NOT_OWNED, 0) >= 20)
            status = client.status()
            assert status.counters.get(RejectReason.NOT_OWNED) == 20
            assert status.samples_in == 80
    finally:
        svc.stop()
