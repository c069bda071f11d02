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
