"""What every top-level message shares: the protocol version, the
:class:`Message` base class and enum discriminant helpers."""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, TypeVar

from .codec.jsonform import JsonReader
from .codec.postcard import Reader, Writer
from .enums import EnumTable
from .errors import EncodeError, UnsupportedVersion

PROTOCOL_VERSION = 1
"""The protocol version this package speaks; the value of every ``version`` field."""

M = TypeVar("M", bound="Message")


def write_enum(w: Writer, table: EnumTable, member: Any) -> None:
    """Writes an enum member's discriminant; a wire name is accepted for the member."""
    try:
        w.varint(table.index[member])
        return
    except (KeyError, TypeError):
        pass
    try:
        w.varint(table.index[table.cls(member)])
    except ValueError:
        names = ", ".join(m.value for m in table.members)
        raise EncodeError(f"{member!r} is not a {table.what}; use one of: {names}") from None


def read_enum(r: Reader, table: EnumTable) -> Any:
    """Reads an enum discriminant; an unknown one is malformed."""
    return table.members[r.enum(len(table.members), table.what)]


class Message:
    """Base of the top-level message types."""

    TYPE_NAME: ClassVar[str]
    version: int

    def _write(self, w: Writer) -> None:
        raise NotImplementedError

    @classmethod
    def _read(cls: type[M], r: Reader) -> M:
        """Reads the fields after ``version`` (already read and checked)."""
        raise NotImplementedError

    def _to_obj(self) -> dict[str, Any]:
        raise NotImplementedError

    @classmethod
    def _from_obj(cls: type[M], obj: Mapping[str, Any], jr: JsonReader) -> M:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """The JSON form as plain Python values (what ``json.loads`` would give)."""
        return self._to_obj()

    @classmethod
    def from_dict(cls: type[M], obj: Mapping[str, Any]) -> M:
        """Builds the message from its JSON form (as parsed by ``json.loads``);
        ``version`` may be left out here (it is 1).

        Raises :class:`~sideslip.errors.DecodeError` naming the bad field.
        """
        return cls._from_json_obj(obj, version_required=False)

    @classmethod
    def _from_json_obj(cls: type[M], obj: Any, version_required: bool = True) -> M:
        jr = JsonReader(cls.TYPE_NAME)
        obj = jr.obj(obj, "")
        if "version" in obj or version_required:
            version = jr.integer(jr.field(obj, "version", ""), "version", 0, (1 << 16) - 1)
            if version != PROTOCOL_VERSION:
                raise UnsupportedVersion(cls.TYPE_NAME, version)
        return cls._from_obj(obj, jr)
