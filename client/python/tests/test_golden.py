"""The codec against every golden vector in proto/vectors/ (docs/PROTOCOL.md
§13): decoding each ``.bin`` gives the value of its ``.json`` twin (floats
compared exactly), and encoding that value gives the ``.bin`` bytes again.
A vector ``<Type>.<case>.bin`` is a further value of ``<Type>``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sideslip import codec
from sideslip.messages import MESSAGE_TYPES

VECTORS = Path(__file__).resolve().parents[3] / "proto" / "vectors"
TYPES = sorted(MESSAGE_TYPES)
VECTOR_NAMES = sorted(p.stem for p in VECTORS.glob("*.bin"))


def _type_of(vector: str) -> str:
    return vector.split(".")[0]


def test_every_vector_file_has_a_message_type() -> None:
    assert sorted({_type_of(name) for name in VECTOR_NAMES}) == TYPES, (
        "a golden vector without a Python message type (or the reverse)"
    )
    assert set(TYPES) <= set(VECTOR_NAMES), "every message type has its own vector"
    assert all((VECTORS / f"{name}.json").is_file() for name in VECTOR_NAMES)


@pytest.mark.parametrize("vector", VECTOR_NAMES)
def test_decode_bin_equals_json_twin(vector: str) -> None:
    type_name = _type_of(vector)
    cls = MESSAGE_TYPES[type_name]
    from_bin = codec.decode(cls, (VECTORS / f"{vector}.bin").read_bytes(), codec.encoding_string(type_name))
    from_json = codec.decode(cls, (VECTORS / f"{vector}.json").read_bytes(), "application/json")
    assert from_bin == from_json


@pytest.mark.parametrize("vector", VECTOR_NAMES)
def test_encode_json_twin_gives_identical_bytes(vector: str) -> None:
    type_name = _type_of(vector)
    cls = MESSAGE_TYPES[type_name]
    value = codec.from_json(cls, (VECTORS / f"{vector}.json").read_bytes())
    data, encoding = codec.encode(value)
    assert encoding == f"application/x-postcard;sideslip.v1.{type_name}"
    assert data == (VECTORS / f"{vector}.bin").read_bytes()


@pytest.mark.parametrize("vector", VECTOR_NAMES)
def test_json_output_parses_to_the_twin(vector: str) -> None:
    """Our JSON writer's output is the same JSON value as the vector's (field for field)."""
    cls = MESSAGE_TYPES[_type_of(vector)]
    twin = json.loads((VECTORS / f"{vector}.json").read_text())
    value = codec.from_json(cls, json.dumps(twin).encode())
    ours = json.loads(codec.to_json(value))
    assert ours == twin
    assert list(ours) == list(twin), "top-level fields must be written in wire order"


def test_protocol_doc_fragments() -> None:
    """The byte fragments PROTOCOL.md §5 quotes are where it says."""
    event = (VECTORS / "Event.bin").read_bytes()
    assert bytes([3, 6]) in event  # sample_rejected { out_of_order }
    status = (VECTORS / "ServiceStatus.bin").read_bytes()
    assert status.endswith(bytes([0x02, 0x00, 0x02, 0x06, 0x11]))


def test_the_model_vector_sets_the_augmentation() -> None:
    """``VehicleConfig.model`` carries both blocks of the model extension;
    without ``augment`` its bytes are those of block 1 only, as the build
    before ``augment`` wrote them, and they still decode."""
    from sideslip import Augmentation, TyreModel, VehicleConfig

    data = (VECTORS / "VehicleConfig.model.bin").read_bytes()
    cfg = codec.decode(VehicleConfig, data, codec.encoding_string("VehicleConfig"))
    assert (cfg.vehicle.tyre, cfg.vehicle.friction, cfg.vehicle.augment) == (
        TyreModel.FIALA,
        1.5,
        Augmentation.STIFFNESS_SCALE,
    )
    cfg.vehicle.augment = None
    first_block_only, _ = codec.encode(cfg)
    assert first_block_only == data[:-2]
    assert codec.decode(VehicleConfig, first_block_only, codec.encoding_string("VehicleConfig")) == cfg
