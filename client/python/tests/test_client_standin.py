"""The client's own behaviour against a stand-in service: a Python Zenoh
router on a free loopback port with queryables that answer as PROTOCOL.md §9
says. These tests check the client side only (batching, encodings, selector
parameters, error and timeout mapping, subscriptions); the real service is
tested in ``test_e2e.py``."""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Iterator

import pytest
import zenoh

from conftest import free_port
from sideslip import (
    Client,
    ConnectError,
    ErrorCode,
    ErrorReply,
    Estimate,
    EstimateBatch,
    FilterKind,
    NoReply,
    Sample,
    SampleBatch,
    ServiceError,
    ServiceStatus,
    VehicleConfig,
    VehicleState,
    codec,
)


class StandIn:
    """A router session with the service's keys, recording what it receives."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.batches: list[tuple[str, str, bytes]] = []
        self.selectors: list[str] = []
        self.arrived = threading.Condition()
        s = self.session
        self._decls = [
            s.declare_subscriber("sideslip/v1/vehicles/*/samples", self._on_samples),
            s.declare_queryable("sideslip/v1/vehicles/*/state", self._on_state),
            s.declare_queryable("sideslip/v1/vehicles/*/config", self._on_config),
            s.declare_queryable("sideslip/v1/service/standin/status", self._on_status),
            s.liveliness().declare_token("sideslip/v1/service/standin"),
        ]

    def _on_samples(self, sample: zenoh.Sample) -> None:
        with self.arrived:
            self.batches.append((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
            self.arrived.notify_all()

    def _answer_codec(self, query: zenoh.Query) -> codec.Codec:
        self.selectors.append(str(query.selector))
        return "json" if query.parameters.get("encoding") == "json" else "postcard"

    def _on_state(self, query: zenoh.Query) -> None:
        which = self._answer_codec(query)
        vehicle = str(query.key_expr).split("/")[3]
        if vehicle == "silent":
            return
        if vehicle != "car-1":
            data, enc = codec.encode(ErrorReply(code=ErrorCode.UNKNOWN_VEHICLE, message=f"no vehicle {vehicle} here"), which)
            query.reply_err(data, encoding=enc)
            return
        state = VehicleState(vehicle_id="car-1", samples_accepted=3, filter=FilterKind.CKF)
        data, enc = codec.encode(state, which)
        query.reply(str(query.key_expr).replace("*", "car-1"), data, encoding=enc)

    def _on_config(self, query: zenoh.Query) -> None:
        which = self._answer_codec(query)
        if query.payload is None:
            reply = VehicleConfig()
        else:
            enc_in = str(query.encoding)
            sent = codec.decode(VehicleConfig, query.payload.to_bytes(), enc_in)
            which = codec.parse_encoding(enc_in)[0]  # answer in the codec addressed in
            if sent.filter.window == 0:
                data, enc = codec.encode(ErrorReply(code=ErrorCode.INVALID_CONFIG, message="filter.window must be at least 1"), which)
                query.reply_err(data, encoding=enc)
                return
            reply = sent
        data, enc = codec.encode(reply, which)
        query.reply(str(query.key_expr), data, encoding=enc)

    def _on_status(self, query: zenoh.Query) -> None:
        data, enc = codec.encode(ServiceStatus(instance="standin", workers=2), self._answer_codec(query))
        query.reply(str(query.key_expr), data, encoding=enc)

    def wait_batches(self, n: int, timeout: float = 5.0) -> list[tuple[str, str, bytes]]:
        with self.arrived:
            self.arrived.wait_for(lambda: len(self.batches) >= n, timeout)
            return list(self.batches)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def standin() -> Iterator[StandIn]:
    s = StandIn()
    yield s
    s.close()


@pytest.fixture(params=["postcard", "json"])
def standin_client(request: pytest.FixtureRequest, standin: StandIn) -> Iterator[Client]:
    with Client(connect=[standin.endpoint], codec=request.param, timeout=2.0) as c:
        yield c


def test_publish_splits_into_batches_with_the_protocol_encoding(standin: StandIn, standin_client: Client) -> None:
    samples = [Sample(t_us=i * 10_000, steer=0.01 * i, ax=0.0, speed=20.0) for i in range(250)]
    assert standin_client.publish("car-1", samples) == 3
    got = standin.wait_batches(3)
    assert [key for key, _, _ in got] == ["sideslip/v1/vehicles/car-1/samples"] * 3
    expected_enc = codec.encoding_string("SampleBatch", standin_client.codec)
    assert {enc for _, enc, _ in got} == {expected_enc}
    decoded = [codec.decode(SampleBatch, data, enc) for _, enc, data in got]
    assert [len(b.samples) for b in decoded] == [100, 100, 50]
    assert [s for b in decoded for s in b.samples] == samples


def test_publish_columns_treats_none_and_nan_as_absent(standin: StandIn, standin_client: Client) -> None:
    n = standin_client.publish_columns(
        "car-1", t_us=[0, 10_000, 20_000], steer=[0.1, 0.2, 0.3], ax=[0.0, 1.0, 2.0],
        yaw_rate=[0.01, math.nan, None], speed=[20.0, 21.0, math.inf],
    )
    assert n == 1
    (_, enc, data), = standin.wait_batches(1)
    assert codec.decode(SampleBatch, data, enc).samples == [
        Sample(0, 0.1, 0.0, 0.01, None, 20.0),
        Sample(10_000, 0.2, 1.0, None, None, 21.0),
        Sample(20_000, 0.3, 2.0, None, None, None),
    ]


def test_publish_columns_checks_lengths_and_times(standin_client: Client) -> None:
    with pytest.raises(ValueError, match="column ax has 1 values but t_us has 2"):
        standin_client.publish_columns("car-1", t_us=[0, 1], steer=[0, 0], ax=[0])
    with pytest.raises(ValueError, match="whole number of microseconds"):
        standin_client.publish_columns("car-1", t_us=[0.5], steer=[0], ax=[0])


def test_state_reply_and_json_selector(standin: StandIn, standin_client: Client) -> None:
    state = standin_client.state("car-1")
    assert state.vehicle_id == "car-1" and state.samples_accepted == 3 and state.filter is FilterKind.CKF
    wants_json = standin_client.codec == "json"
    assert standin.selectors[-1].endswith("?encoding=json") == wants_json


def test_error_reply_is_a_service_error_with_the_service_message(standin_client: Client) -> None:
    with pytest.raises(ServiceError) as info:
        standin_client.state("car-2")
    assert info.value.code == "unknown_vehicle"
    assert info.value.message == "no vehicle car-2 here"


def test_set_config_sends_the_config_and_maps_rejection(standin_client: Client) -> None:
    applied = standin_client.set_config("car-1", {"filter": {"kind": "ekf", "window": 12}})
    assert applied.filter.kind is FilterKind.EKF and applied.filter.window == 12
    with pytest.raises(ServiceError, match="invalid_config: filter.window must be at least 1") as info:
        standin_client.set_config("car-1", VehicleConfig.from_dict({"filter": {"window": 0}}))
    assert info.value.code == "invalid_config"


def test_no_reply_is_a_timeout(standin_client: Client) -> None:
    t0 = time.monotonic()
    with pytest.raises(NoReply, match="no reply to the query on sideslip/v1/vehicles/silent/state"):
        standin_client.query("sideslip/v1/vehicles/silent/state", VehicleState, timeout=0.5)
    assert time.monotonic() - t0 < 5.0
    assert isinstance(NoReply("x"), TimeoutError)


def test_status_and_instances(standin_client: Client) -> None:
    assert standin_client.status().instance == "standin"
    assert standin_client.status("standin").workers == 2
    assert standin_client.instances() == ["standin"]
    assert standin_client.wait_for_service(timeout=1.0) == ["standin"]


@pytest.mark.parametrize("bad", ["", "car 1", "car/1", "car*", "ca$r", "a" * 129, "é"])
def test_invalid_ids_are_refused_before_sending(standin_client: Client, bad: str) -> None:
    with pytest.raises(ValueError, match="1 to 128 bytes of A-Z, a-z, 0-9"):
        standin_client.publish(bad, Sample(0, 0.0, 0.0))
    with pytest.raises(ValueError, match="1 to 128 bytes"):
        standin_client.state(bad)
    with pytest.raises(ValueError, match="1 to 128 bytes"):
        standin_client.estimates(bad)


def test_subscription_iterator_timeout_limit_and_close(standin: StandIn, standin_client: Client) -> None:
    batch = EstimateBatch([Estimate(1, 0.1, 0.2, 20.0, (1.0, 0, 0, 1.0, 0, 1.0), None, 0, 1)])
    data, enc = codec.encode(batch, "json")
    sub = standin_client.estimates(timeout=1.0, limit=2)
    for vid in ("car-1", "car-2", "car-3"):
        standin.session.put(f"sideslip/v1/vehicles/{vid}/estimates", data, encoding=enc)
    standin.session.put("sideslip/v1/vehicles/car-4/estimates", b"garbage", encoding=enc)
    got = list(sub)
    assert got == [("car-1", batch), ("car-2", batch)]
    t0 = time.monotonic()
    assert sub.recv(timeout=0.3) == ("car-3", batch)
    assert sub.recv(timeout=0.3) is None and time.monotonic() - t0 >= 0.3
    assert sub.undecodable == 1
    sub.close()
    assert list(sub) == []


def test_subscription_callback(standin: StandIn, standin_client: Client) -> None:
    seen: list[str] = []
    done = threading.Event()

    def on_batch(vehicle_id: str, batch: EstimateBatch) -> None:
        seen.append(vehicle_id)
        done.set()

    with standin_client.estimates("car-7", callback=on_batch) as sub:
        data, enc = codec.encode(EstimateBatch([]))
        standin.session.put("sideslip/v1/vehicles/car-8/estimates", data, encoding=enc)
        standin.session.put("sideslip/v1/vehicles/car-7/estimates", data, encoding=enc)
        assert done.wait(5.0)
        with pytest.raises(TypeError):
            next(iter(sub))
    assert seen == ["car-7"]


def test_connect_error_names_the_endpoint() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(ConnectError, match=f"cannot connect to {endpoint}"):
        Client(connect=endpoint)
