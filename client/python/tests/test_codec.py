"""Codec round trips and the errors a decoder must raise (docs/PROTOCOL.md
§5, §6, §12): truncated payloads, unknown enum discriminants and names,
wrong versions, bad tags, trailing bytes, wrong encodings."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest

from sideslip import (
    Augmentation,
    AdaptiveWidth,
    ErrorCode,
    ErrorReply,
    Estimate,
    EstimateBatch,
    Event,
    EventKind,
    FilterConfig,
    FilterHealth,
    FilterKind,
    FixedWidth,
    FleetEstimateBatch,
    FleetSampleBatch,
    KernelKind,
    Malformed,
    RejectReason,
    Sample,
    SampleBatch,
    SageHusaMemory,
    ServiceStatus,
    ShardMap,
    ShardRange,
    Truncated,
    TyreModel,
    UnsupportedVersion,
    VehicleConfig,
    VehicleEstimates,
    VehicleParamsConfig,
    VehicleSamples,
    VehicleState,
    WindowMemory,
    WrongEncoding,
    codec,
)
from sideslip.codec.postcard import Reader, Writer
from sideslip.errors import EncodeError
from sideslip.messages import MESSAGE_TYPES

VECTORS = Path(__file__).resolve().parents[3] / "proto" / "vectors"
I64_MIN, I64_MAX, U64_MAX = -(1 << 63), (1 << 63) - 1, (1 << 64) - 1


def golden(type_name: str) -> bytes:
    return (VECTORS / f"{type_name}.bin").read_bytes()


def pc(cls: type, data: bytes) -> object:
    return codec.decode(cls, data, codec.encoding_string(cls.TYPE_NAME))


# -- primitives ---------------------------------------------------------------


@pytest.mark.parametrize(
    "n, hex_bytes",
    [(0, "00"), (-1, "01"), (1, "02"), (-250, "f3 03"), (9750, "ac 98 01"), (I64_MAX, "fe ff ff ff ff ff ff ff ff 01"),
     (I64_MIN, "ff ff ff ff ff ff ff ff ff 01")],
)
def test_zigzag_varints(n: int, hex_bytes: str) -> None:
    w = Writer()
    w.i64(n)
    assert bytes(w.buf) == bytes.fromhex(hex_bytes)
    assert Reader(bytes(w.buf), "t").i64() == n


def test_u64_extremes_round_trip() -> None:
    w = Writer()
    w.u64(U64_MAX)
    w.u16(65535)
    r = Reader(bytes(w.buf), "t")
    assert (r.u64(), r.u16()) == (U64_MAX, 65535)
    r.finish()


@pytest.mark.parametrize("data", ["ff ff 7f", "ff ff ff 01"])
def test_u16_varint_out_of_range_is_malformed(data: str) -> None:
    with pytest.raises(Malformed):
        Reader(bytes.fromhex(data), "t").u16()


def test_encoder_rejects_out_of_range_integers() -> None:
    est = Estimate(0, 0.0, 0.0, 0.0, (0.0,) * 6, None, 256, 0)
    with pytest.raises(EncodeError, match="u8"):
        codec.encode(EstimateBatch([est]))
    with pytest.raises(EncodeError, match="i64"):
        codec.encode(SampleBatch([Sample(I64_MAX + 1, 0.0, 0.0)]))
    with pytest.raises(EncodeError, match="integer"):
        codec.encode(SampleBatch([Sample(1.5, 0.0, 0.0)]))  # type: ignore[arg-type]


# -- round trips ---------------------------------------------------------------


def full_config() -> VehicleConfig:
    return VehicleConfig(
        vehicle=VehicleParamsConfig(1500.0, 2500.0, 1.2, 1.4, 80_000.0, 90_000.0, 16.0, TyreModel.FIALA, 0.9, 0.008,
            Augmentation.STIFFNESS_SCALE,
        ),
        filter=FilterConfig(
            kind=FilterKind.UKF, process_noise=(1e-4, 1e-6, 1e-2), measurement_noise=(2.5e-5, 2.5e-3, 2.5e-3),
            initial_covariance=(0.01, 0.001, 1.0), initial_speed=10.0, low_speed=2.0, max_gap=0.5,
            max_substep=0.02, max_iterations=3, tolerance=1e-6, lambda_min=1.0, lambda_max=1e8,
            kernel=KernelKind.JOINT, kernel_width=FixedWidth(3.0), adapt_r=False, adapt_q=True, window=30,
            weighted=False, memory=WindowMemory(), r_floor=(0.0, 0.0, 0.0), r_ceiling=(1.0, 1.0, 1.0),
            q_floor=(0.0, 0.0, 0.0), q_ceiling=(1.0, 2.0, 3.0),
        ),
    )


MESSAGES = [
    SampleBatch([Sample(I64_MIN, -0.0, 1e300), Sample(I64_MAX, 5e-324, -2.5, 0.1, None, 99.0)]),
    SampleBatch([]),
    EstimateBatch([Estimate(-1, 0.1, -0.2, 30.0, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), 1.5, 255, (1 << 32) - 1)]),
    Event(vehicle_id="a" * 128, t_us=None, kind=EventKind.VEHICLE_EVICTED, message="évincé ✓"),
    Event(vehicle_id="v", t_us=-7, kind=EventKind.SAMPLE_REJECTED, message="", reason=RejectReason.VEHICLE_LIMIT),
    Event(vehicle_id="v", t_us=1, kind=EventKind.SAMPLE_REJECTED, message="m", reason=RejectReason.IMPLAUSIBLE_INPUT),
    VehicleState(vehicle_id="x", last=None, samples_accepted=U64_MAX, samples_rejected=0, filter=FilterKind.UKF,
                 health=FilterHealth(1, 2, 3, 4, 5, 6, False, None)),
    VehicleConfig(),
    full_config(),
    VehicleConfig(filter=FilterConfig(kernel_width=AdaptiveWidth(1.5, 1.0), memory=SageHusaMemory(0.97))),
    VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0, tyre=TyreModel.LINEAR)),
    ServiceStatus(instance="i", version_string="sideslip 9", uptime_s=0.0, vehicles=0, vehicles_checkpointed=0,
                  workers=1, samples_in=0, estimates_out=0, events_out=0,
                  counters={r: i for i, r in enumerate(RejectReason)}),
    ErrorReply(code=ErrorCode.INTERNAL, message=""),
    FleetSampleBatch([VehicleSamples("car-1", [Sample(I64_MIN, -0.0, 1e300)]), VehicleSamples("é" * 3, [])]),
    FleetSampleBatch([]),
    FleetEstimateBatch([VehicleEstimates("v", [Estimate(-1, 0.1, -0.2, 30.0, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), None, 0, 7)])]),
    ShardMap(instance="a", count=256, served=[ShardRange(0, 127), ShardRange(200, 200)]),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("which", ["postcard", "json"])
def test_round_trip(msg: object, which: codec.Codec) -> None:
    data, encoding = codec.encode(msg, which)
    assert codec.decode(type(msg), data, encoding) == msg


def test_status_counters_are_written_in_discriminant_order() -> None:
    status = ServiceStatus(counters={RejectReason.OUT_OF_ORDER: 17, RejectReason.MALFORMED_PAYLOAD: 2})
    assert codec.to_postcard(status).endswith(bytes([2, 0, 2, 6, 17]))
    assert list(json.loads(codec.to_json(status))["counters"]) == ["malformed_payload", "out_of_order"]


def test_event_kinds_as_json() -> None:
    rejected = Event(vehicle_id="v", kind=EventKind.SAMPLE_REJECTED, reason=RejectReason.DUPLICATE)
    assert json.loads(codec.to_json(rejected))["kind"] == {"sample_rejected": {"reason": "duplicate"}}
    assert json.loads(codec.to_json(Event(vehicle_id="v", kind=EventKind.GAP_RESET)))["kind"] == "gap_reset"
    with pytest.raises(EncodeError, match="reason"):
        codec.encode(Event(vehicle_id="v", kind=EventKind.SAMPLE_REJECTED))


def test_json_non_finite_channels_become_null_and_required_ones_are_refused() -> None:
    batch = SampleBatch([Sample(0, 0.1, 0.2, math.nan, math.inf, None)])
    assert json.loads(codec.to_json(batch))["samples"][0]["yaw_rate"] is None
    back = codec.from_json(SampleBatch, codec.to_json(batch))
    assert back.samples[0] == Sample(0, 0.1, 0.2, None, None, None)
    with pytest.raises(EncodeError, match="steer .* JSON cannot carry"):
        codec.to_json(SampleBatch([Sample(0, math.nan, 0.0)]))


def test_json_absent_optional_fields_read_as_none_and_unknown_fields_are_ignored() -> None:
    doc = b'{"version": 1, "samples": [{"t_us": 5, "steer": 1, "ax": 0.5, "extra": true}], "more": 1}'
    assert codec.from_json(SampleBatch, doc) == SampleBatch([Sample(5, 1.0, 0.5)])


def test_json_t_us_beyond_2_53_is_exact() -> None:
    doc = json.dumps({"version": 1, "samples": [{"t_us": I64_MAX, "steer": 0, "ax": 0}]}).encode()
    assert codec.from_json(SampleBatch, doc).samples[0].t_us == I64_MAX


# -- decode errors -------------------------------------------------------------


@pytest.mark.parametrize("type_name", sorted(MESSAGE_TYPES))
def test_every_truncation_of_a_vector_is_truncated(type_name: str) -> None:
    data = golden(type_name)
    for cut in range(len(data)):
        with pytest.raises(Truncated):
            pc(MESSAGE_TYPES[type_name], data[:cut])


@pytest.mark.parametrize("type_name", sorted(MESSAGE_TYPES))
def test_trailing_bytes_are_malformed(type_name: str) -> None:
    # Bytes after a VehicleConfig start its model extension (two blocks,
    # of three Options and one): the byte after a complete (empty) extension
    # is the trailing one.
    extension = b"\x00\x00\x00\x00" if type_name == "VehicleConfig" else b""
    with pytest.raises(Malformed, match="1 trailing bytes"):
        pc(MESSAGE_TYPES[type_name], golden(type_name) + extension + b"\x00")


@pytest.mark.parametrize("type_name", sorted(MESSAGE_TYPES))
@pytest.mark.parametrize("version", [0, 2, 300])
def test_wrong_version_is_unsupported(type_name: str, version: int) -> None:
    w = Writer()
    w.u16(version)
    body = golden(type_name)[1:]
    with pytest.raises(UnsupportedVersion) as info:
        pc(MESSAGE_TYPES[type_name], bytes(w.buf) + body)
    assert info.value.found == version and info.value.reason == "unsupported_version"
    twin = json.loads((VECTORS / f"{type_name}.json").read_text())
    twin["version"] = version
    with pytest.raises(UnsupportedVersion):
        codec.decode(MESSAGE_TYPES[type_name], json.dumps(twin).encode(), "application/json")


def test_unknown_error_code_is_malformed() -> None:
    data = bytearray(golden("ErrorReply"))
    assert data[1] == 7  # invalid_config
    data[1] = len(ErrorCode)
    with pytest.raises(Malformed, match="unknown error code discriminant 11"):
        pc(ErrorReply, bytes(data))


def test_unknown_event_kind_and_reject_reason_are_malformed() -> None:
    data = golden("Event")
    at = data.index(bytes([3, 6]))
    with pytest.raises(Malformed, match=f"event kind discriminant {len(EventKind)}"):
        pc(Event, data[:at] + bytes([len(EventKind)]) + data[at + 1:])
    with pytest.raises(Malformed, match=f"reject reason discriminant {len(RejectReason)}"):
        pc(Event, data[: at + 1] + bytes([len(RejectReason)]) + data[at + 2:])
    # The appended reasons decode.
    for reason in (11, 12, 13):
        ev = pc(Event, data[: at + 1] + bytes([reason]) + data[at + 2:])
        assert ev.reason is list(RejectReason)[reason]  # type: ignore[attr-defined]


def test_unknown_filter_kind_is_malformed() -> None:
    data = golden("VehicleState")
    state = pc(VehicleState, data)
    health = Writer()
    state.health._write(health)  # type: ignore[attr-defined]
    at = len(data) - len(health.buf) - 1
    assert data[at] == 5  # imcc-aickf
    with pytest.raises(Malformed, match="filter kind discriminant 9"):
        pc(VehicleState, data[:at] + bytes([9]) + data[at + 1:])


def test_bad_option_and_bool_tags_are_malformed() -> None:
    # SampleBatch sample 0: 01 03 f3 03 (t_us) + 16 bytes (steer, ax), then the yaw_rate tag.
    data = bytearray(golden("SampleBatch"))
    data[4 + 16] = 2
    with pytest.raises(Malformed, match="Option tag 0x02"):
        pc(SampleBatch, bytes(data))
    state = bytearray(golden("VehicleState"))
    state[-10] = 7  # health.adapting, before mean_nis = Some(f64)
    with pytest.raises(Malformed, match="bool"):
        pc(VehicleState, bytes(state))


def test_invalid_utf8_is_malformed() -> None:
    w = Writer()
    w.u16(1)
    w.varint(7)
    w.varint(2)
    w.buf += b"\xff\xfe"
    with pytest.raises(Malformed, match="UTF-8"):
        pc(ErrorReply, bytes(w.buf))


def test_garbage_is_an_error_never_a_crash() -> None:
    for data in (b"", b"\x01", b"\xff" * 20, bytes(range(256)), b'{"version": 1'):
        for cls in MESSAGE_TYPES.values():
            for encoding in ("application/x-postcard", "application/json"):
                with pytest.raises((Truncated, Malformed, UnsupportedVersion)):
                    codec.decode(cls, data, encoding)


@pytest.mark.parametrize(
    "encoding",
    ["zenoh/bytes", "", "text/plain", "application/x-postcard;sideslip.v1.Event",
     "application/x-postcard;sideslip.v2.SampleBatch", "application/json;foo"],
)
def test_wrong_encodings(encoding: str) -> None:
    with pytest.raises(WrongEncoding):
        codec.decode(SampleBatch, golden("SampleBatch"), encoding)


@pytest.mark.parametrize(
    "encoding", ["application/x-postcard", "APPLICATION/X-POSTCARD;sideslip.v1.SampleBatch"]
)
def test_accepted_postcard_encodings(encoding: str) -> None:
    assert codec.decode(SampleBatch, golden("SampleBatch"), encoding).samples[0].t_us == -250


@pytest.mark.parametrize("encoding", ["application/json", "application/json;charset=utf-8"])
def test_accepted_json_encodings(encoding: str) -> None:
    doc = (VECTORS / "SampleBatch.json").read_bytes()
    assert codec.decode(SampleBatch, doc, encoding) == pc(SampleBatch, golden("SampleBatch"))


def test_json_errors() -> None:
    with pytest.raises(Truncated):
        codec.from_json(ErrorReply, b'{"version": 1, "code": "internal"')
    with pytest.raises(Malformed, match="field `code`: unknown error code 'nope'"):
        codec.from_json(ErrorReply, b'{"version": 1, "code": "nope", "message": ""}')
    with pytest.raises(Malformed, match="field `samples\\[0\\].t_us`: expected an integer"):
        codec.from_json(SampleBatch, b'{"version": 1, "samples": [{"t_us": 1.0, "steer": 0, "ax": 0}]}')
    with pytest.raises(Malformed, match="field `samples\\[0\\].ax`: missing field"):
        codec.from_json(SampleBatch, b'{"version": 1, "samples": [{"t_us": 1, "steer": 0}]}')
    with pytest.raises(Malformed, match="field `version`: missing"):
        codec.from_json(SampleBatch, b'{"samples": []}')
    with pytest.raises(Malformed, match="expected a JSON object"):
        codec.from_json(SampleBatch, b"[1, 2]")
    with pytest.raises(Malformed, match="sample_rejected needs its reason"):
        codec.from_json(Event, b'{"version": 1, "vehicle_id": "v", "t_us": null, "kind": "sample_rejected", "message": ""}')


def test_config_json_rejects_unknown_fields_and_bad_modes() -> None:
    with pytest.raises(Malformed, match="field `filter.max_gapp`: unknown field"):
        VehicleConfig.from_dict({"filter": {"max_gapp": 0.5}})
    with pytest.raises(Malformed, match="field `colour`: unknown field"):
        VehicleConfig.from_dict({"colour": "red"})
    with pytest.raises(Malformed, match="filter.kernel_width.mode"):
        VehicleConfig.from_dict({"filter": {"kernel_width": {"mode": "wide"}}})
    with pytest.raises(Malformed, match="filter.memory.extra"):
        VehicleConfig.from_dict({"filter": {"memory": {"mode": "window", "extra": 1}}})
    with pytest.raises(Malformed, match="unknown filter kind 'kalman'"):
        VehicleConfig.from_dict({"filter": {"kind": "kalman"}})
    with pytest.raises(Malformed, match="exactly 3 elements"):
        VehicleConfig.from_dict({"filter": {"process_noise": [1, 2]}})


def test_the_model_extension_follows_the_filter_only_when_set() -> None:
    base = VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0), filter=FilterConfig(kind=FilterKind.CKF))
    base_bytes, _ = codec.encode(base, "postcard")
    assert b"tyre" not in codec.encode(base, "json")[0]
    extended = VehicleConfig(
        vehicle=VehicleParamsConfig(mass=1500.0, tyre=TyreModel.FIALA, friction=0.9, roll_gradient=0.008),
        filter=FilterConfig(kind=FilterKind.CKF),
    )
    data, encoding = codec.encode(extended, "postcard")
    tail = bytes([1, 1, 1]) + struct.pack("<d", 0.9) + bytes([1]) + struct.pack("<d", 0.008)
    assert data == base_bytes + tail, "the same layout as the Rust codec's test"
    assert codec.decode(VehicleConfig, data, encoding) == extended
    with pytest.raises(Truncated):
        codec.decode(VehicleConfig, data[:-3], encoding)
    cfg = VehicleConfig.from_dict({"vehicle": {"tyre": "fiala", "friction": 0.8}})
    assert (cfg.vehicle.tyre, cfg.vehicle.friction) == (TyreModel.FIALA, 0.8)
    with pytest.raises(Malformed, match="magic"):
        VehicleConfig.from_dict({"vehicle": {"tyre": "magic"}})


def test_augment_is_the_second_block_of_the_model_extension() -> None:
    base = VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0))
    base_bytes, _ = codec.encode(base, "postcard")
    only_augment = VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0, augment=Augmentation.NONE))
    data, encoding = codec.encode(only_augment, "postcard")
    # An empty block 1, then block 2: Some(none).
    assert data == base_bytes + bytes([0, 0, 0, 1, 0]), "the same layout as the Rust codec's test"
    assert codec.decode(VehicleConfig, data, encoding) == only_augment
    with pytest.raises(Truncated):
        codec.decode(VehicleConfig, data[:-1], encoding)
    cfg = VehicleConfig.from_dict({"vehicle": {"augment": "stiffness-scale"}})
    assert cfg.vehicle.augment is Augmentation.STIFFNESS_SCALE
    assert json.loads(codec.encode(cfg, "json")[0])["vehicle"]["augment"] == "stiffness-scale"
    assert b"augment" not in codec.encode(base, "json")[0]
    with pytest.raises(Malformed, match="mu"):
        VehicleConfig.from_dict({"vehicle": {"augment": "mu"}})


def test_ay_bias_is_augmentation_discriminant_2() -> None:
    """``ay-bias`` (SPEC §1.7) was appended to the enum: discriminant 2, the
    earlier two keep theirs, and the name round-trips through JSON."""
    base = VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0))
    base_bytes, _ = codec.encode(base, "postcard")
    for discriminant, augment in enumerate(Augmentation):
        cfg = VehicleConfig(vehicle=VehicleParamsConfig(mass=1500.0, augment=augment))
        data, encoding = codec.encode(cfg, "postcard")
        assert data == base_bytes + bytes([0, 0, 0, 1, discriminant])
        assert codec.decode(VehicleConfig, data, encoding) == cfg
    assert [a.value for a in Augmentation] == ["none", "stiffness-scale", "ay-bias"]
    cfg = VehicleConfig.from_dict({"vehicle": {"augment": "ay-bias"}})
    assert cfg.vehicle.augment is Augmentation.AY_BIAS
    assert json.loads(codec.encode(cfg, "json")[0])["vehicle"]["augment"] == "ay-bias"


def test_minimal_config_set_from_the_protocol() -> None:
    cfg = codec.from_json(VehicleConfig, b'{"version": 1, "filter": {"kind": "ckf"}}')
    assert cfg.filter.kind is FilterKind.CKF and cfg.vehicle == VehicleParamsConfig()
    assert not cfg.is_complete() and full_config().is_complete()


@pytest.mark.parametrize("t_us", [0, 1, -1, 127, 128, I64_MIN, I64_MAX])
@pytest.mark.parametrize("flags", [0, 672, (1 << 32) - 1])
def test_estimate_batch_fast_decoder_agrees_with_the_checked_one(t_us: int, flags: int) -> None:
    est = Estimate(t_us, 0.1, -0.2, 30.0, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), None if flags else 2.5, 7, flags)
    batch = EstimateBatch([est, est])
    data = codec.to_postcard(batch)
    assert codec.from_postcard(EstimateBatch, data) == batch
    r = Reader(data, "EstimateBatch")
    r.u16()
    n = r.length()
    assert [Estimate._read(r) for _ in range(n)] == batch.estimates  # type: ignore[attr-defined]


def test_estimate_batch_bad_bytes_give_the_checked_errors() -> None:
    good = codec.to_postcard(EstimateBatch([Estimate(5, 0.0, 0.0, 0.0, (0.0,) * 6, None, 0, 0)]))
    with pytest.raises(Malformed, match="varint longer than 10 bytes"):
        codec.from_postcard(EstimateBatch, good[:2] + b"\xff" * 10 + good[3:])
    at_tag = 2 + 1 + 72
    with pytest.raises(Malformed, match="Option tag 0x05"):
        codec.from_postcard(EstimateBatch, good[:at_tag] + b"\x05" + good[at_tag + 1:])
    with pytest.raises(Malformed, match="exceeds 4294967295"):
        codec.from_postcard(EstimateBatch, good[:-1] + b"\xff\xff\xff\xff\x1f")
