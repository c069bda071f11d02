"""postcard 1.x primitives (docs/PROTOCOL.md §5): varints, zigzag, floats,
options, strings, sequences.

:class:`Writer` appends encoded values to a buffer and :class:`Reader`
takes them from a byte string, checking every rule a postcard decoder must
(no reading past the end, no over-long varints, valid ``Option``/``bool``
tags, valid UTF-8). The message layouts themselves live in
:mod:`sideslip.messages`; this module knows nothing about them.

>>> w = Writer()
>>> w.i64(-250); w.opt_f64(None); w.string("car-1")
>>> bytes(w.buf).hex(" ")
'f3 03 00 05 63 61 72 2d 31'
>>> r = Reader(bytes(w.buf), "Example")
>>> r.i64(), r.opt_f64(), r.string()
(-250, None, 'car-1')
"""

from __future__ import annotations

import struct
from typing import Optional

from ..errors import EncodeError, Malformed, Truncated

_F64 = struct.Struct("<d")
_U16_MAX = (1 << 16) - 1
_U32_MAX = (1 << 32) - 1
_U64_MAX = (1 << 64) - 1
_I64_MIN = -(1 << 63)
_I64_MAX = (1 << 63) - 1


def _check_int(value: object, lo: int, hi: int, what: str) -> int:
    if type(value) is not int:  # bool is an int subclass and is rejected too
        raise EncodeError(f"{what} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise EncodeError(f"{what} {value} is out of range [{lo}, {hi}]")
    return value


class Writer:
    """An append-only postcard encoder; the result is ``bytes(writer.buf)``."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray()

    def varint(self, value: int) -> None:
        """Unsigned LEB128: 7 bits per byte, least significant group first."""
        buf = self.buf
        while value >= 0x80:
            buf.append((value & 0x7F) | 0x80)
            value >>= 7
        buf.append(value)

    def u8(self, value: int) -> None:
        """One raw byte."""
        self.buf.append(_check_int(value, 0, 255, "u8"))

    def u16(self, value: int) -> None:
        """A varint in the u16 range."""
        self.varint(_check_int(value, 0, _U16_MAX, "u16"))

    def u32(self, value: int) -> None:
        """A varint in the u32 range."""
        self.varint(_check_int(value, 0, _U32_MAX, "u32"))

    def u64(self, value: int) -> None:
        """A varint in the u64 range."""
        self.varint(_check_int(value, 0, _U64_MAX, "u64"))

    def i64(self, value: int) -> None:
        """Zigzag (``(n << 1) ^ (n >> 63)``), then a varint."""
        _check_int(value, _I64_MIN, _I64_MAX, "i64")
        self.varint((value << 1) ^ (value >> 63))

    def f64(self, value: float) -> None:
        """8 bytes, IEEE 754, little endian."""
        self.buf += _F64.pack(value)

    def boolean(self, value: bool) -> None:
        """``00`` or ``01``."""
        if not isinstance(value, bool):
            raise EncodeError(f"bool expected, got {value!r}")
        self.buf.append(1 if value else 0)

    def opt_f64(self, value: Optional[float]) -> None:
        """``00`` for None, else ``01`` and the f64."""
        if value is None:
            self.buf.append(0)
        else:
            self.buf.append(1)
            self.buf += _F64.pack(value)

    def string(self, value: str) -> None:
        """Varint byte length, then UTF-8."""
        data = value.encode("utf-8")
        self.varint(len(data))
        self.buf += data


class Reader:
    """A postcard decoder over one payload.

    ``type_name`` names the message being decoded, for error messages.
    Call :meth:`finish` at the end: trailing bytes are an error.
    """

    __slots__ = ("data", "pos", "type_name")

    def __init__(self, data: bytes, type_name: str) -> None:
        self.data = data
        self.pos = 0
        self.type_name = type_name

    def truncated(self) -> Truncated:
        """The error for a payload that ended early."""
        return Truncated(
            self.type_name, f"{len(self.data)} bytes end before the message is complete"
        )

    def malformed(self, detail: str) -> Malformed:
        """The error for an invalid encoding, with the byte offset."""
        return Malformed(self.type_name, f"{detail} (at byte {self.pos})")

    def varint(self, max_bytes: int, max_value: int) -> int:
        """An unsigned varint of at most ``max_bytes`` bytes and ``max_value``."""
        data = self.data
        pos = self.pos
        value = 0
        shift = 0
        for _ in range(max_bytes):
            if pos >= len(data):
                raise self.truncated()
            byte = data[pos]
            pos += 1
            value |= (byte & 0x7F) << shift
            if byte < 0x80:
                if value > max_value:
                    raise self.malformed(f"varint {value} exceeds {max_value}")
                self.pos = pos
                return value
            shift += 7
        raise self.malformed(f"varint longer than {max_bytes} bytes")

    def u8(self) -> int:
        """One raw byte."""
        if self.pos >= len(self.data):
            raise self.truncated()
        value = self.data[self.pos]
        self.pos += 1
        return value

    def u16(self) -> int:
        """A u16 varint (at most 3 bytes)."""
        return self.varint(3, _U16_MAX)

    def u32(self) -> int:
        """A u32 varint (at most 5 bytes)."""
        return self.varint(5, _U32_MAX)

    def u64(self) -> int:
        """A u64 varint (at most 10 bytes)."""
        return self.varint(10, _U64_MAX)

    def i64(self) -> int:
        """A zigzag varint."""
        z = self.varint(10, _U64_MAX)
        return (z >> 1) ^ -(z & 1)

    def f64(self) -> float:
        """8 bytes, little endian."""
        pos = self.pos
        if pos + 8 > len(self.data):
            raise self.truncated()
        self.pos = pos + 8
        value: float = _F64.unpack_from(self.data, pos)[0]
        return value

    def boolean(self) -> bool:
        """``00`` or ``01``; anything else is malformed."""
        byte = self.u8()
        if byte > 1:
            self.pos -= 1
            raise self.malformed(f"invalid bool byte 0x{byte:02x}")
        return byte == 1

    def option(self) -> bool:
        """An Option tag: True if a value follows."""
        tag = self.u8()
        if tag > 1:
            self.pos -= 1
            raise self.malformed(f"invalid Option tag 0x{tag:02x}")
        return tag == 1

    def opt_f64(self) -> Optional[float]:
        """An ``Option<f64>``."""
        return self.f64() if self.option() else None

    def length(self) -> int:
        """A sequence length or byte count (varint, u32 range in practice)."""
        n = self.varint(10, _U64_MAX)
        if n > len(self.data) - self.pos:
            # Every element takes at least one byte: the payload cannot hold it.
            raise self.truncated()
        return n

    def string(self) -> str:
        """Varint length, then UTF-8."""
        n = self.length()
        raw = self.data[self.pos : self.pos + n]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise self.malformed(f"invalid UTF-8 in a string: {exc.reason}") from None
        self.pos += n
        return text

    def enum(self, count: int, what: str) -> int:
        """An enum discriminant (u32 varint) below ``count``."""
        disc = self.u32()
        if disc >= count:
            raise self.malformed(f"unknown {what} discriminant {disc}")
        return disc

    def finish(self) -> None:
        """Raises unless every byte was consumed."""
        rest = len(self.data) - self.pos
        if rest:
            raise Malformed(
                self.type_name, f"{rest} trailing bytes after the end of the message"
            )
