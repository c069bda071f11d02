"""Shards of a fleet (docs/PROTOCOL.md, shard keys): which shard a vehicle id
belongs to and sets of shards as an instance or a subscriber names them.

A vehicle's shard is ``fnv1a64(id bytes) mod count``, the same hash as the
service's worker partition (``sideslip_proto::partition::fnv1a64``), with
``count`` fixed per deployment (default 256).

>>> fnv1a64(b"a") == 0xAF63DC4C8601EC8C
True
>>> shard_of("car-1", 256) == fnv1a64(b"car-1") % 256
True
>>> str(ShardSet.parse("0-3,10,2/4", 16))
'0-3,8-11'
"""

from __future__ import annotations

from typing import Iterable, Iterator

DEFAULT_SHARD_COUNT = 256
"""Shards of a deployment unless the service is told otherwise."""

MAX_SHARD_COUNT = 65_536
"""The largest shard count the protocol accepts."""

_FNV_OFFSET = 0xCBF29CE484222325
_FNV_PRIME = 0x100000001B3
_U64 = (1 << 64) - 1


def fnv1a64(data: bytes) -> int:
    """64-bit FNV-1a of ``data``."""
    h = _FNV_OFFSET
    for byte in data:
        h = ((h ^ byte) * _FNV_PRIME) & _U64
    return h


def check_count(count: int) -> int:
    """``count`` if it is a usable shard count (1 to 65 536); otherwise ValueError."""
    if type(count) is not int or not 1 <= count <= MAX_SHARD_COUNT:
        raise ValueError(
            f"shard count must be an integer from 1 to {MAX_SHARD_COUNT} (default {DEFAULT_SHARD_COUNT}, "
            f"the same in every instance and gateway of a deployment), not {count!r}"
        )
    return count


def shard_of(vehicle_id: str, count: int = DEFAULT_SHARD_COUNT) -> int:
    """The shard of ``vehicle_id`` out of ``count``: ``fnv1a64(id) mod count``."""
    return fnv1a64(vehicle_id.encode("utf-8")) % check_count(count)


class ShardSet:
    """A set of shards out of ``count``, as ``sideslip serve --shards`` takes it.

    :meth:`parse` accepts ``all``, ``A-B`` (inclusive), ``A`` and ``i/N``
    (the i-th of N contiguous near-equal blocks, shards
    ``[i*count//N, (i+1)*count//N)``), several joined by ``,``.
    """

    __slots__ = ("count", "_shards")

    def __init__(self, shards: Iterable[int], count: int = DEFAULT_SHARD_COUNT) -> None:
        self.count = check_count(count)
        chosen = set()
        for s in shards:
            if type(s) is not int or not 0 <= s < count:
                raise ValueError(f"shard {s!r} is not in 0..{count - 1} (the deployment has {count} shards)")
            chosen.add(s)
        self._shards = frozenset(chosen)

    @classmethod
    def all(cls, count: int = DEFAULT_SHARD_COUNT) -> ShardSet:
        """Every shard."""
        return cls(range(check_count(count)), count)

    @classmethod
    def parse(cls, text: str, count: int = DEFAULT_SHARD_COUNT) -> ShardSet:
        """Parses ``all``, ``A-B``, ``A``, ``i/N`` joined by ``,``; ValueError names the bad part."""
        check_count(count)
        rule = f"use all, A-B, A or i/N joined by ',' with shards in 0..{count - 1}"
        shards: set[int] = set()
        for part in text.split(","):
            part = part.strip()
            try:
                if part == "all":
                    shards.update(range(count))
                elif "/" in part:
                    i_text, n_text = part.split("/", 1)
                    i, n = int(i_text), int(n_text)
                    if not (1 <= n <= count and 0 <= i < n):
                        raise ValueError
                    shards.update(range(i * count // n, (i + 1) * count // n))
                elif "-" in part:
                    a_text, b_text = part.split("-", 1)
                    a, b = int(a_text), int(b_text)
                    if not 0 <= a <= b < count:
                        raise ValueError
                    shards.update(range(a, b + 1))
                else:
                    a = int(part)
                    if not 0 <= a < count:
                        raise ValueError
                    shards.add(a)
            except ValueError:
                raise ValueError(f"shard set {text!r}: cannot use {part!r}; {rule}") from None
        return cls(shards, count)

    def __contains__(self, shard: object) -> bool:
        return shard in self._shards

    def __iter__(self) -> Iterator[int]:
        return iter(sorted(self._shards))

    def __len__(self) -> int:
        return len(self._shards)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ShardSet) and (self.count, self._shards) == (other.count, other._shards)

    def __hash__(self) -> int:
        return hash((self.count, self._shards))

    def is_all(self) -> bool:
        """Whether every shard is in the set."""
        return len(self._shards) == self.count

    def ranges(self) -> list[tuple[int, int]]:
        """The set as sorted, merged inclusive ``(first, last)`` ranges."""
        out: list[tuple[int, int]] = []
        for s in sorted(self._shards):
            if out and out[-1][1] + 1 == s:
                out[-1] = (out[-1][0], s)
            else:
                out.append((s, s))
        return out

    def __str__(self) -> str:
        return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in self.ranges())

    def __repr__(self) -> str:
        return f"ShardSet.parse({str(self)!r}, {self.count})"
