"""The codec against every golden vector in proto/vectors/ (docs/PROTOCOL.md
§13): decoding each ``.bin`` gives the value of its ``.json`` twin (floats
compared exactly), and encoding that value gives the ``.bin`` bytes again."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sideslip import codec
from sideslip.messages import MESSAGE_TYPES

VECTORS = Path(__file__).resolve().parents[3] / "proto" / "vectors"
TYPES = sorted(MESSAGE_TYPES)


def test_every_vector_file_has_a_message_type() -> None:
    on_disk = sorted(p.stem for p in VECTORS.glob("*.bin"))
    assert on_disk == TYPES, "a golden vector without a Python message type (or the reverse)"
    assert all((VECTORS / f"{name}.json").is_file() for name in on_disk)


@pytest.mark.parametrize("type_name", TYPES)
def test_decode_bin_equals_json_twin(type_name: str) -> None:
    cls = MESSAGE_TYPES[type_name]
    from_bin = codec.decode(cls, (VECTORS / f"{type_name}.bin").read_bytes(), codec.encoding_string(type_name))
    from_json = codec.decode(cls, (VECTORS / f"{type_name}.json").read_bytes(), "application/json")
    assert from_bin == from_json


@pytest.mark.parametrize("type_name", TYPES)
def test_encode_json_twin_gives_identical_bytes(type_name: str) -> None:
    cls = MESSAGE_TYPES[type_name]
    value = codec.from_json(cls, (VECTORS / f"{type_name}.json").read_bytes())
    data, encoding = codec.encode(value)
    assert encoding == f"application/x-postcard;sideslip.v1.{type_name}"
    assert data == (VECTORS / f"{type_name}.bin").read_bytes()


@pytest.mark.parametrize("type_name", TYPES)
def test_json_output_parses_to_the_twin(type_name: str) -> None:
    """Our JSON writer's output is the same JSON value as the vector's (field for field)."""
    cls = MESSAGE_TYPES[type_name]
    twin = json.loads((VECTORS / f"{type_name}.json").read_text())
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
