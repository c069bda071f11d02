"""Payload codecs chosen by the Zenoh encoding string (docs/PROTOCOL.md §3):
postcard (``application/x-postcard;sideslip.v1.<Type>``, the default) and
JSON (``application/json``).

>>> from sideslip.messages import ErrorReply
>>> from sideslip.enums import ErrorCode
>>> data, enc = encode(ErrorReply(code=ErrorCode.UNKNOWN_VEHICLE, message="no car-9"))
>>> enc
'application/x-postcard;sideslip.v1.ErrorReply'
>>> decode(ErrorReply, data, enc).message
'no car-9'
>>> decode(ErrorReply, *encode(ErrorReply(message="x"), "json")).code
<ErrorCode.INTERNAL: 'internal'>

Decoding checks, in order: the encoding string and the type it names, the
``version`` (first field in both codecs; anything but 1 is
:class:`~sideslip.errors.UnsupportedVersion`), the body, trailing bytes.
"""

from __future__ import annotations

import json
import struct
from typing import Any, Literal, Optional, TypeVar

from ..errors import EncodeError, Malformed, Truncated, UnsupportedVersion, WrongEncoding
from .postcard import Reader, Writer

Codec = Literal["postcard", "json"]
"""A payload format name."""

POSTCARD_ENCODING = "application/x-postcard"
JSON_ENCODING = "application/json"
SCHEMA_PREFIX = "sideslip.v1."
CODECS: tuple[Codec, ...] = ("postcard", "json")

M = TypeVar("M")


def check_codec(codec: str) -> Codec:
    """``codec`` if it is ``"postcard"`` or ``"json"``; otherwise ValueError."""
    if codec not in CODECS:
        raise ValueError(f"unknown codec {codec!r}; use 'postcard' or 'json'")
    return codec


def encoding_string(type_name: str, codec: Codec = "postcard") -> str:
    """The encoding string senders give: ``application/x-postcard;sideslip.v1.<Type>`` or
    ``application/json``."""
    if check_codec(codec) == "postcard":
        return f"{POSTCARD_ENCODING};{SCHEMA_PREFIX}{type_name}"
    return JSON_ENCODING


def parse_encoding(encoding: str) -> tuple[Codec, Optional[str]]:
    """The codec and (if named) the message type of an encoding string.

    Raises ValueError with what is wrong for anything that is not one of the
    protocol's encodings (e.g. Zenoh's default ``zenoh/bytes``).
    """
    mime, sep, schema = encoding.partition(";")
    mime = mime.strip().lower()
    schema = schema.strip()
    codec: Codec
    if mime == POSTCARD_ENCODING:
        codec = "postcard"
    elif mime == JSON_ENCODING:
        codec = "json"
    elif not mime:
        raise ValueError("no encoding given")
    else:
        raise ValueError(f"unknown MIME type {mime!r}")
    if not schema:
        return codec, None
    if schema.startswith(SCHEMA_PREFIX):
        name = schema[len(SCHEMA_PREFIX):]
        if not name or not name.isascii() or not name.isalnum():
            raise ValueError("the schema's type name is empty or not alphanumeric")
        return codec, name
    if codec == "json" and schema.lower() == "charset=utf-8":
        return codec, None
    if schema.startswith("sideslip."):
        raise ValueError("schema of another protocol version")
    raise ValueError(f"unknown schema {schema!r}")


def to_postcard(msg: Any) -> bytes:
    """The postcard bytes of a top-level message."""
    w = Writer()
    try:
        msg._write(w)
    except (struct.error, TypeError, AttributeError) as exc:
        raise EncodeError(f"cannot encode {type(msg).__name__}: {exc}") from None
    return bytes(w.buf)


def from_postcard(cls: type[M], data: bytes) -> M:
    """Decodes a ``cls`` from postcard bytes."""
    r = Reader(bytes(data), cls.TYPE_NAME)  # type: ignore[attr-defined]
    version = r.u16()
    if version != 1:
        raise UnsupportedVersion(r.type_name, version)
    msg = cls._read(r)  # type: ignore[attr-defined]
    r.finish()
    return msg  # type: ignore[no-any-return]


def to_json(msg: Any) -> bytes:
    """The JSON bytes of a top-level message (fields in wire order, UTF-8)."""
    try:
        return json.dumps(msg._to_obj(), allow_nan=False, ensure_ascii=False).encode("utf-8")
    except (TypeError, ValueError, AttributeError) as exc:
        if isinstance(exc, EncodeError):
            raise
        raise EncodeError(f"cannot encode {type(msg).__name__} as JSON: {exc}") from None


def from_json(cls: type[M], data: bytes) -> M:
    """Decodes a ``cls`` from JSON bytes."""
    type_name: str = cls.TYPE_NAME  # type: ignore[attr-defined]
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise Malformed(type_name, f"invalid UTF-8: {exc.reason}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        if exc.pos >= len(text.rstrip()):
            raise Truncated(type_name, f"{len(data)} bytes end before the JSON value is complete") from None
        raise Malformed(type_name, f"invalid JSON: {exc}") from None
    except RecursionError:
        raise Malformed(type_name, "JSON nested too deeply") from None
    if not isinstance(obj, dict):
        raise Malformed(type_name, "expected a JSON object")
    return cls._from_json_obj(obj)  # type: ignore[attr-defined,no-any-return]


def encode(msg: Any, codec: Codec = "postcard") -> tuple[bytes, str]:
    """Encodes a top-level message; returns the payload and its encoding string."""
    data = to_postcard(msg) if check_codec(codec) == "postcard" else to_json(msg)
    return data, encoding_string(msg.TYPE_NAME, codec)


def decode(cls: type[M], data: bytes, encoding: str) -> M:
    """Decodes a ``cls`` from a payload labelled with the encoding string ``encoding``.

    Raises a :class:`~sideslip.errors.DecodeError` subclass (``WrongEncoding``,
    ``UnsupportedVersion``, ``Truncated``, ``Malformed``).
    """
    type_name: str = cls.TYPE_NAME  # type: ignore[attr-defined]
    try:
        codec, named = parse_encoding(encoding)
    except ValueError as exc:
        raise WrongEncoding(
            type_name,
            f"`{encoding}` ({exc}); use `{POSTCARD_ENCODING};{SCHEMA_PREFIX}{type_name}` or `{JSON_ENCODING}`",
        ) from None
    if named is not None and named != type_name:
        raise WrongEncoding(type_name, f"`{encoding}` labels a {named}")
    return from_postcard(cls, data) if codec == "postcard" else from_json(cls, data)
