"""The fleet gateway against a stand-in service: a Python Zenoh router on a
free loopback port that subscribes to ``sideslip/v1/shards/*/samples``,
checks how the client grouped the samples, and answers with
``FleetEstimateBatch``es on ``…/shards/{s}/estimates`` the way the service
does. Also shard_of, ShardSet and the shard keys. The real service is
tested in ``test_e2e.py``."""

from __future__ import annotations

import json
import threading
import time
from typing import Callable, Iterator

import pytest
import zenoh

from conftest import free_port
from sideslip import (
    Client,
    Estimate,
    Event,
    EventKind,
    FleetEvents,
    FleetEstimateBatch,
    FleetPublisher,
    FleetSampleBatch,
    FleetSubscriber,
    Sample,
    ShardMap,
    ShardRange,
    ShardSet,
    VehicleEstimates,
    codec,
    shard_of,
)
from sideslip.keys import Keys
from sideslip.shards import fnv1a64

DEADLINE_S = 10.0
NEVER_MS = 3_600_000  # a tick that does not fire during a test: flushes are explicit


def wait_until(what: str, condition: Callable[[], bool], timeout: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def estimate_for(sample: Sample) -> Estimate:
    return Estimate(sample.t_us, 0.0, 0.001 * sample.steer, 20.0, (1.0, 0.0, 0.0, 1.0, 0.0, 1.0), None, 1, 1)


class FleetStandIn:
    """A router with the service's fleet intake: records every fleet batch and,
    if ``echo``, answers each with two FleetEstimateBatches (as two workers would), with
    congestion control BLOCK like the service (Zenoh's default DROP may lose messages under load)."""

    def __init__(self, echo: bool = False) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.echo = echo
        self.puts: list[tuple[str, str, FleetSampleBatch]] = []
        self.lock = threading.Lock()
        self._decls = [
            self.session.declare_subscriber("sideslip/v1/shards/*/samples/**", self._on_samples),
            self.session.declare_queryable("sideslip/v1/service/standin/shards", self._on_shard_map),
            self.session.liveliness().declare_token("sideslip/v1/service/standin"),
        ]

    def _on_samples(self, sample: zenoh.Sample) -> None:
        key, enc = str(sample.key_expr), str(sample.encoding)
        batch = codec.decode(FleetSampleBatch, sample.payload.to_bytes(), enc)
        with self.lock:
            self.puts.append((key, enc, batch))
        if self.echo:
            answer = [VehicleEstimates(v.vehicle_id, [estimate_for(s) for s in v.samples]) for v in batch.vehicles]
            half = len(answer) // 2
            shard = Keys().shard_of_key(key)
            assert shard is not None, key
            out_key = Keys().shard(shard, "estimates")
            for part in (answer[:half], answer[half:]):
                data, out_enc = codec.encode(FleetEstimateBatch(part), codec.parse_encoding(enc)[0])
                self.session.put(out_key, data, encoding=out_enc, congestion_control=zenoh.CongestionControl.BLOCK)

    def _on_shard_map(self, query: zenoh.Query) -> None:
        which = "json" if query.parameters.get("encoding") == "json" else "postcard"
        data, enc = codec.encode(ShardMap(instance="standin", count=64, served=[ShardRange(0, 63)]), which)  # type: ignore[arg-type]
        query.reply(str(query.key_expr), data, encoding=enc)

    def samples_received(self) -> int:
        with self.lock:
            return sum(b.batch_len for _, _, b in self.puts)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def standin() -> Iterator[FleetStandIn]:
    s = FleetStandIn()
    yield s
    s.close()


@pytest.fixture(params=["postcard", "json"])
def client(request: pytest.FixtureRequest, standin: FleetStandIn) -> Iterator[Client]:
    with Client(connect=[standin.endpoint], codec=request.param, timeout=5.0) as c:
        yield c


def fleet_samples(vehicles: int, per_vehicle: int) -> dict[str, list[Sample]]:
    return {
        f"car-{v}": [Sample(t_us=k * 10_000, steer=0.001 * v + 0.01 * k, ax=0.0, speed=20.0) for k in range(per_vehicle)]
        for v in range(vehicles)
    }


def regroup(puts: list[tuple[str, str, FleetSampleBatch]]) -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = {}
    for _, _, batch in puts:
        for entry in batch.vehicles:
            out.setdefault(entry.vehicle_id, []).extend(entry.samples)
    return out


# -- shards and keys ----------------------------------------------------------


def test_fnv1a64_reference_vectors_and_shard_of() -> None:
    # The vectors proto/src/partition.rs checks, so Python and Rust hash alike.
    assert fnv1a64(b"") == 0xCBF29CE484222325
    assert fnv1a64(b"a") == 0xAF63DC4C8601EC8C
    assert fnv1a64(b"foobar") == 0x85944171F73967E8
    assert shard_of("foobar", 256) == 0x85944171F73967E8 % 256
    assert shard_of("foobar", 1) == 0
    counts = [0] * 16
    for k in range(1600):
        counts[shard_of(f"car-{k}", 16)] += 1
    assert min(counts) > 50, f"shards badly unbalanced: {counts}"
    with pytest.raises(ValueError, match="shard count"):
        shard_of("car-1", 0)


@pytest.mark.parametrize(
    ("text", "count", "expected", "display"),
    [
        ("all", 4, [0, 1, 2, 3], "0-3"),
        ("0-127", 256, list(range(128)), "0-127"),
        ("5", 8, [5], "5"),
        ("1/2", 256, list(range(128, 256)), "128-255"),
        ("0/3,2/3", 10, [0, 1, 2, 6, 7, 8, 9], "0-2,6-9"),
        ("3-4,200,4-6", 256, [3, 4, 5, 6, 200], "3-6,200"),
    ],
)
def test_shard_set_parse(text: str, count: int, expected: list[int], display: str) -> None:
    parsed = ShardSet.parse(text, count)
    assert list(parsed) == expected and str(parsed) == display
    assert ShardSet.parse(str(parsed), count) == parsed


@pytest.mark.parametrize("bad", ["", "256", "5-3", "2/2", "0/0", "x", "1-", "-1"])
def test_shard_set_parse_errors_name_the_part_and_the_rule(bad: str) -> None:
    with pytest.raises(ValueError, match="use all, A-B, A or i/N"):
        ShardSet.parse(bad, 256)


def test_shard_keys() -> None:
    keys = Keys("fleet/eu")
    assert keys.shard(0, "samples") == "fleet/eu/v1/shards/0/samples"
    assert keys.shard("*", "estimates") == "fleet/eu/v1/shards/*/estimates"
    assert keys.shard_map("a") == "fleet/eu/v1/service/a/shards"
    assert keys.shard_of_key("fleet/eu/v1/shards/17/events") == 17
    for bad in ("fleet/eu/v1/shards/017/samples", "fleet/eu/v1/shards/x/samples", "fleet/eu/v1/shards/1/state"):
        assert keys.shard_of_key(bad) is None
    with pytest.raises(ValueError, match="shard must be"):
        keys.shard(-1, "samples")


# -- FleetPublisher --------------------------------------------------------------


def test_one_put_per_shard_each_vehicle_in_its_shard_and_in_order(standin: FleetStandIn, client: Client) -> None:
    fleet = fleet_samples(vehicles=300, per_vehicle=3)
    shard_count = 16
    with FleetPublisher(client, shard_count=shard_count, period_ms=NEVER_MS, max_samples=10_000) as pub:
        for k in range(3):  # interleaved, as a gateway receives them
            for vehicle_id, samples in fleet.items():
                pub.add(vehicle_id, samples[k])
        assert pub.pending == 900
        puts = pub.flush()
        assert pub.pending == 0
    used = {shard_of(v, shard_count) for v in fleet}
    assert puts == len(used)
    wait_until("900 samples at the stand-in", lambda: standin.samples_received() >= 900)
    keys = Keys()
    assert sorted(keys.shard_of_key(key) for key, _, _ in standin.puts) == sorted(used)
    for key, enc, batch in standin.puts:
        assert enc == codec.encoding_string("FleetSampleBatch", client.codec)
        shard = keys.shard_of_key(key)
        ids = [entry.vehicle_id for entry in batch.vehicles]
        assert len(ids) == len(set(ids)), "a vehicle appears once per batch"
        assert all(shard_of(v, shard_count) == shard for v in ids), f"a vehicle outside shard {shard} in {key}"
    assert regroup(standin.puts) == fleet


def test_a_gateway_id_puts_on_its_own_shard_keys_only(standin: FleetStandIn, client: Client) -> None:
    fleet = fleet_samples(vehicles=12, per_vehicle=3)
    with FleetPublisher(client, shard_count=4, period_ms=NEVER_MS, gateway="gw-north") as pub:
        for vehicle, samples in fleet.items():
            pub.add(vehicle, samples)
        pub.flush()
        wait_until("every sample at the stand-in", lambda: standin.samples_received() == 36)
    keys = Keys()
    assert standin.puts, "puts"
    for key, _, batch in standin.puts:
        shard = keys.shard_of_key(key)
        assert shard is not None, key
        assert key == keys.shard_samples(shard, "gw-north") == f"sideslip/v1/shards/{shard}/samples/gw-north"
        assert all(shard_of(v.vehicle_id, 4) == shard for v in batch.vehicles)
    assert regroup(standin.puts) == fleet
    for bad in ["gw north", "gw/a", "", "*"]:
        with pytest.raises(ValueError, match="gateway id"):
            FleetPublisher(client, period_ms=NEVER_MS, gateway=bad)
    assert keys.shard_of_key("sideslip/v1/shards/3/samples/gw+a") is None
    assert keys.shard_of_key("sideslip/v1/shards/3/estimates/gw-a") is None


def test_a_full_shard_goes_out_before_the_tick_and_batches_never_exceed_max_samples(
    standin: FleetStandIn, client: Client
) -> None:
    samples = fleet_samples(vehicles=2, per_vehicle=12)
    with FleetPublisher(client, shard_count=1, period_ms=NEVER_MS, max_samples=5) as pub:
        pub.add("car-0", samples["car-0"][:3])
        assert pub.pending == 3 and pub.batches_put == 0
        pub.add("car-1", samples["car-1"])  # 15 pending: three full batches go at once
        assert pub.batches_put == 3 and pub.pending == 0
        pub.add("car-0", samples["car-0"][3:])  # 9 more: one full batch, 4 left
        assert pub.batches_put == 4 and pub.pending == 4
    # close() flushed the last 4
    wait_until("24 samples", lambda: standin.samples_received() >= 24)
    sizes = [batch.batch_len for _, _, batch in standin.puts]
    assert sizes == [5, 5, 5, 5, 4]
    assert regroup(standin.puts) == samples


def test_the_tick_flushes_without_a_call(standin: FleetStandIn, client: Client) -> None:
    pub = FleetPublisher(client, period_ms=20, max_samples=1000)
    pub.add("car-1", Sample(0, 0.0, 0.0, speed=20.0))
    wait_until("the tick to put car-1's sample", lambda: standin.samples_received() == 1)
    assert pub.pending == 0 and pub.batches_put == 1
    pub.close()


def test_publishers_grow_with_the_shards_not_with_the_fleet(standin: FleetStandIn, client: Client) -> None:
    with FleetPublisher(client, shard_count=8, period_ms=NEVER_MS) as pub:
        for k in range(2000):
            pub.add(f"veh-{k}", Sample(0, 0.0, 0.0))
        pub.flush()
        assert pub.shards_used == list(range(8))
    wait_until("2000 samples", lambda: standin.samples_received() >= 2000)
    assert len(standin.puts) == 8


def test_non_finite_channels_go_as_absent(standin: FleetStandIn, client: Client) -> None:
    with FleetPublisher(client, period_ms=NEVER_MS) as pub:
        pub.add("car-1", [Sample(0, 0.1, 0.2, yaw_rate=float("nan"), ay=1.0, speed=float("inf"))])
    wait_until("the sample", lambda: standin.samples_received() == 1)
    assert standin.puts[0][2].vehicles[0].samples == [Sample(0, 0.1, 0.2, None, 1.0, None)]


def test_bad_arguments_are_refused(client: Client) -> None:
    for kwargs, match in [
        ({"max_samples": 0}, "max_samples must be in 1..10000"),
        ({"max_samples": 10_001}, "max_samples must be in 1..10000"),
        ({"period_ms": 0}, "period_ms must be a positive"),
        ({"shard_count": 0}, "shard count"),
        ({"publisher_cache": -1}, "publisher_cache"),
    ]:
        with pytest.raises(ValueError, match=match):
            FleetPublisher(client, **kwargs)  # type: ignore[arg-type]
    with FleetPublisher(client, period_ms=NEVER_MS) as pub:
        with pytest.raises(ValueError, match="1 to 128 bytes"):
            pub.add("car/1", Sample(0, 0.0, 0.0))
        with pytest.raises(TypeError, match="expected Sample objects"):
            pub.add("car-1", [(0, 0.0, 0.0)])  # type: ignore[list-item]
        assert pub.pending == 0
    with pytest.raises(RuntimeError, match="closed"):
        pub.add("car-1", Sample(0, 0.0, 0.0))


def test_client_close_flushes_its_fleet_publisher(standin: FleetStandIn) -> None:
    with Client(connect=[standin.endpoint]) as c:
        FleetPublisher(c, period_ms=NEVER_MS).add("car-1", Sample(0, 0.0, 0.0))
    wait_until("the flushed sample", lambda: standin.samples_received() == 1)


# -- FleetSubscriber -------------------------------------------------------------


def put_estimates(standin: FleetStandIn, shard: int, entries: list[tuple[str, list[int]]], which: str = "postcard") -> None:
    batch = FleetEstimateBatch([VehicleEstimates(v, [estimate_for(Sample(t, 0.0, 0.0)) for t in ts]) for v, ts in entries])
    data, enc = codec.encode(batch, which)  # type: ignore[arg-type]
    standin.session.put(
        f"sideslip/v1/shards/{shard}/estimates", data, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK
    )


def test_subscriber_hands_out_estimates_by_vehicle_in_order(standin: FleetStandIn, client: Client) -> None:
    sub = FleetSubscriber(client, timeout=DEADLINE_S, limit=5)
    put_estimates(standin, 3, [("car-1", [0, 10]), ("car-2", [0])], client.codec)
    standin.session.put("sideslip/v1/shards/4/estimates", b"garbage", encoding="application/json")
    put_estimates(standin, 4, [("car-3", [0]), ("car-1", [20])], client.codec)
    got = [(v, e.t_us) for v, e in sub]
    assert got == [("car-1", 0), ("car-1", 10), ("car-2", 0), ("car-3", 0), ("car-1", 20)]
    assert sub.undecodable == 1
    sub.close()


def test_subscriber_vehicle_filter_and_shards(standin: FleetStandIn, client: Client) -> None:
    wanted = "car-7"
    home = shard_of(wanted, 256)
    other = (home + 1) % 256
    sub = FleetSubscriber(client, vehicles=[wanted], timeout=DEADLINE_S)
    assert sub.keys == [f"sideslip/v1/shards/{home}/estimates"]
    by_shard = FleetSubscriber(client, shards=f"{other}", timeout=DEADLINE_S)
    assert by_shard.keys == [f"sideslip/v1/shards/{other}/estimates"]
    # In order over one link: what is put before the sentinel arrives before it, if at all.
    put_estimates(standin, home, [("car-8", [0]), (wanted, [1])])
    put_estimates(standin, home, [(wanted, [2])])
    put_estimates(standin, other, [("sentinel", [3])])
    assert [(v, e.t_us) for v, e in [sub.recv(DEADLINE_S), sub.recv(DEADLINE_S)]] == [(wanted, 1), (wanted, 2)]  # type: ignore[misc]
    assert by_shard.recv(DEADLINE_S) is not None
    assert sub.recv(0.0) is None and by_shard.recv(0.0) is None
    sub.close()
    by_shard.close()


def test_subscriber_callback(standin: FleetStandIn, client: Client) -> None:
    seen: list[tuple[str, int]] = []
    done = threading.Event()

    def on_estimate(vehicle_id: str, estimate: Estimate) -> None:
        seen.append((vehicle_id, estimate.t_us))
        if len(seen) == 2:
            done.set()

    with FleetSubscriber(client, callback=on_estimate) as sub:
        put_estimates(standin, 0, [("a", [1, 2])])
        assert done.wait(DEADLINE_S)
        with pytest.raises(TypeError):
            sub.recv()
    assert seen == [("a", 1), ("a", 2)]


# -- the loop: publisher → stand-in service → subscriber ---------------------------


@pytest.mark.parametrize("which", ["postcard", "json"])
def test_every_sample_comes_back_as_its_vehicles_estimate_in_order(which: str) -> None:
    standin = FleetStandIn(echo=True)
    try:
        with Client(connect=[standin.endpoint], codec=which) as c:  # type: ignore[arg-type]
            fleet = fleet_samples(vehicles=200, per_vehicle=20)
            total = 200 * 20
            sub = FleetSubscriber(c, timeout=DEADLINE_S, limit=total)
            with FleetPublisher(c, shard_count=256, period_ms=5, max_samples=300) as pub:
                for k in range(20):
                    for vehicle_id, samples in fleet.items():
                        pub.add(vehicle_id, samples[k])
            got: dict[str, list[int]] = {}
            for vehicle_id, estimate in sub:
                got.setdefault(vehicle_id, []).append(estimate.t_us)
            assert got == {v: [s.t_us for s in samples] for v, samples in fleet.items()}
            assert all(b.batch_len <= 300 for _, _, b in standin.puts)
    finally:
        standin.close()


def test_fleet_events_name_their_vehicle_and_filter(standin: FleetStandIn, client: Client) -> None:
    events = FleetEvents(client, vehicles=["car-1"], timeout=DEADLINE_S)
    for vehicle_id, shard in (("car-2", 1), ("car-1", 2)):
        data, enc = codec.encode(Event(vehicle_id=vehicle_id, t_us=0, kind=EventKind.FILTER_CREATED, message="new"))
        standin.session.put(f"sideslip/v1/shards/{shard}/events", data, encoding=enc)
    vehicle_id, event = events.recv(DEADLINE_S)  # type: ignore[misc]
    assert (vehicle_id, event.kind) == ("car-1", EventKind.FILTER_CREATED)
    events.close()


def test_shard_maps(client: Client) -> None:
    maps = client.shard_maps()
    assert list(maps) == ["standin"]
    assert maps["standin"].count == 64 and maps["standin"].served == [ShardRange(0, 63)]
