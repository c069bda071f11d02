"""Helpers for the JSON forms of the messages (docs/PROTOCOL.md §6).

Readers take the parsed JSON value (``json.loads``) and a dotted ``path``
for error messages; they check types the way the Rust reader does: integers
must be JSON integers (``1.0`` is not a ``t_us``), floats may be written as
integers, ``bool`` is never a number. Writers turn non-finite floats into
``null`` (JSON has no NaN).
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Any, Callable, Mapping, Optional, Sequence, TypeVar

from ..errors import EncodeError, Malformed

T = TypeVar("T")
E = TypeVar("E", bound=Enum)

U8_MAX = 255
U16_MAX = (1 << 16) - 1
U32_MAX = (1 << 32) - 1
U64_MAX = (1 << 64) - 1
I64_MIN = -(1 << 63)
I64_MAX = (1 << 63) - 1


class JsonReader:
    """Reads fields of one message's JSON form; errors name the message type and field path."""

    __slots__ = ("type_name",)

    def __init__(self, type_name: str) -> None:
        self.type_name = type_name

    def error(self, path: str, detail: str) -> Malformed:
        """A malformed-payload error at ``path``."""
        return Malformed(self.type_name, f"field `{path}`: {detail}" if path else detail)

    def obj(self, value: Any, path: str) -> Mapping[str, Any]:
        """A JSON object."""
        if not isinstance(value, dict):
            raise self.error(path, f"expected an object, found {_kind(value)}")
        return value

    def field(self, obj: Mapping[str, Any], name: str, path: str, required: bool = True) -> Any:
        """``obj[name]``; a missing required field is an error, a missing optional one is None."""
        if name in obj:
            return obj[name]
        if required:
            raise self.error(_join(path, name), "missing field")
        return None

    def deny_unknown(self, obj: Mapping[str, Any], allowed: Sequence[str], path: str) -> None:
        """Rejects fields not in ``allowed`` (VehicleConfig and its parts: a typo must not pass)."""
        for key in obj:
            if key not in allowed:
                raise self.error(
                    _join(path, key), f"unknown field; expected one of: {', '.join(allowed)}"
                )

    def integer(self, value: Any, path: str, lo: int, hi: int) -> int:
        """A JSON integer in ``[lo, hi]``."""
        if type(value) is not int:
            raise self.error(path, f"expected an integer, found {_kind(value)}")
        if not lo <= value <= hi:
            raise self.error(path, f"{value} is out of range [{lo}, {hi}]")
        return value

    def number(self, value: Any, path: str) -> float:
        """A JSON number as a float."""
        if type(value) is float:
            return value
        if type(value) is int:
            return float(value)
        raise self.error(path, f"expected a number, found {_kind(value)}")

    def boolean(self, value: Any, path: str) -> bool:
        """``true`` or ``false``."""
        if type(value) is not bool:
            raise self.error(path, f"expected true or false, found {_kind(value)}")
        return value

    def string(self, value: Any, path: str) -> str:
        """A JSON string."""
        if type(value) is not str:
            raise self.error(path, f"expected a string, found {_kind(value)}")
        return value

    def array(self, value: Any, path: str, n: int) -> tuple[float, ...]:
        """An array of exactly ``n`` numbers."""
        if not isinstance(value, list):
            raise self.error(path, f"expected an array of {n} numbers, found {_kind(value)}")
        if len(value) != n:
            raise self.error(path, f"expected exactly {n} elements, found {len(value)}")
        return tuple(self.number(v, f"{path}[{i}]") for i, v in enumerate(value))

    def optional(self, value: Any, read: Callable[[Any], T]) -> Optional[T]:
        """``null`` → None, else ``read(value)``."""
        return None if value is None else read(value)

    def enum(self, cls: type[E], value: Any, path: str) -> E:
        """An enum member by wire name."""
        if type(value) is str:
            try:
                return cls(value)
            except ValueError:
                pass
        names = ", ".join(m.value for m in cls)
        raise self.error(path, f"unknown {_enum_what(cls)} {value!r}; expected one of: {names}")


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "an object"}.get(type(value), type(value).__name__)


def _enum_what(cls: type[Enum]) -> str:
    return "".join(f" {c.lower()}" if c.isupper() else c for c in cls.__name__).strip()


def finite_or_none(value: Optional[float]) -> Optional[float]:
    """A float for JSON output: non-finite values become ``null``."""
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def required_finite(value: float, what: str) -> float:
    """A required float for JSON output; JSON cannot carry NaN or ±Inf in it."""
    if not math.isfinite(value):
        raise EncodeError(
            f"{what} is {value}, which JSON cannot carry (it has no NaN or Inf); "
            "fix or drop the value, or use the postcard codec"
        )
    return float(value)
