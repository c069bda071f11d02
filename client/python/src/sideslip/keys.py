"""Key expressions of protocol version 1 (docs/PROTOCOL.md §2) and the rules
for vehicle ids, instance names and prefixes.

>>> Keys("sideslip").vehicle("car-1", "samples")
'sideslip/v1/vehicles/car-1/samples'
>>> check_vehicle_id("car 1")
Traceback (most recent call last):
...
ValueError: vehicle id 'car 1' has ' ' at byte 3: it must be 1 to 128 bytes of A-Z, a-z, 0-9, '.', '_' or '-'
"""

from __future__ import annotations

from typing import Literal, Optional, Union

MAX_ID_LEN = 128
"""Longest vehicle id or instance name, bytes."""

ID_RULE = "it must be 1 to 128 bytes of A-Z, a-z, 0-9, '.', '_' or '-'"
_ID_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")

Channel = Literal["samples", "estimates", "events", "state", "config"]
ShardChannel = Literal["samples", "estimates", "events"]
SHARD_CHANNELS: tuple[ShardChannel, ...] = ("samples", "estimates", "events")
CHANNELS: tuple[Channel, ...] = ("samples", "estimates", "events", "state", "config")

ALL = "*"
"""The wildcard that stands for every vehicle or instance in subscriptions and queries."""


def id_error(value: object, what: str = "vehicle id") -> Optional[str]:
    """Why ``value`` is not a valid vehicle id (or instance name), or None if it is."""
    if not isinstance(value, str):
        return f"{what} must be a str, got {type(value).__name__}"
    if not value:
        return f"empty {what}: {ID_RULE}"
    for at, ch in enumerate(value):
        if ch not in _ID_CHARS:
            offset = len(value[:at].encode("utf-8"))
            return f"{what} {value!r} has {ch!r} at byte {offset}: {ID_RULE}"
    if len(value) > MAX_ID_LEN:
        return f"{what} is {len(value)} bytes long: {ID_RULE}"
    return None


def check_vehicle_id(value: str, what: str = "vehicle id") -> str:
    """``value`` if it is a valid vehicle id; otherwise ValueError naming the rule."""
    problem = id_error(value, what)
    if problem:
        raise ValueError(problem)
    return value


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid key prefix; otherwise ValueError saying what is wrong."""
    if not isinstance(prefix, str) or not prefix:
        raise ValueError("the prefix must be a non-empty string such as 'sideslip' or 'fleet/eu/sideslip'")
    for chunk in prefix.split("/"):
        if not chunk:
            raise ValueError(f"prefix {prefix!r} has an empty chunk: no leading, trailing or doubled '/'")
        bad = next((c for c in "*$?#" if c in chunk), None)
        if bad:
            raise ValueError(f"prefix {prefix!r} contains {bad!r}; a prefix is literal chunks only")
    return prefix


class Keys:
    """Builds and parses the keys under one prefix."""

    __slots__ = ("prefix",)

    def __init__(self, prefix: str = "sideslip") -> None:
        self.prefix = check_prefix(prefix)

    def vehicle(self, vehicle_id: str, channel: Channel) -> str:
        """``{prefix}/v1/vehicles/{id}/{channel}``; ``id`` may be :data:`ALL`."""
        return f"{self.prefix}/v1/vehicles/{vehicle_id}/{channel}"

    def shard(self, shard: Union[int, str], channel: ShardChannel) -> str:
        """``{prefix}/v1/shards/{s}/{channel}``; ``shard`` may be :data:`ALL`.

        >>> Keys().shard(7, "samples")
        'sideslip/v1/shards/7/samples'
        """
        if shard != ALL and (type(shard) is not int or not 0 <= shard <= 0xFFFF_FFFF):
            raise ValueError(f"shard must be an integer from 0 to 4294967295 or '*', not {shard!r}")
        return f"{self.prefix}/v1/shards/{shard}/{channel}"

    def shard_samples(self, shard: int, gateway: Optional[str] = None) -> str:
        """The key a gateway puts shard ``shard``'s fleet batches on:
        ``{prefix}/v1/shards/{s}/samples/{gateway}`` with a gateway id (checked
        like a vehicle id), the plain ``{prefix}/v1/shards/{s}/samples`` without.

        >>> Keys().shard_samples(7, "gw-a")
        'sideslip/v1/shards/7/samples/gw-a'
        >>> Keys().shard_samples(7)
        'sideslip/v1/shards/7/samples'
        """
        plain = self.shard(shard, "samples")
        if gateway is None:
            return plain
        return f"{plain}/{check_vehicle_id(gateway, 'gateway id')}"

    def shard_map(self, instance: str = ALL) -> str:
        """``{prefix}/v1/service/{instance}/shards``, the queryable answering a ``ShardMap``."""
        return f"{self.prefix}/v1/service/{instance}/shards"

    def shard_of_key(self, key: str) -> Optional[int]:
        """The shard number in a ``…/v1/shards/{s}/{channel}`` or
        ``…/v1/shards/{s}/samples/{gateway}`` key, or None.

        >>> Keys().shard_of_key("sideslip/v1/shards/7/samples/gw-a")
        7
        """
        parts = key.rsplit("/", 5)
        if len(parts) == 6 and parts[4] == "samples" and id_error(parts[5]) is None:
            parts = parts[:5]  # a gateway's own shard samples key
        else:
            parts = key.rsplit("/", 4)
        if len(parts) == 5 and parts[1] == "v1" and parts[2] == "shards" and parts[4] in SHARD_CHANNELS:
            digits = parts[3]
            if digits.isascii() and digits.isdigit() and (digits == "0" or digits[0] != "0"):
                return int(digits)
        return None

    def status(self, instance: str = ALL) -> str:
        """``{prefix}/v1/service/{instance}/status``."""
        return f"{self.prefix}/v1/service/{instance}/status"

    def liveliness(self, instance: str = ALL) -> str:
        """``{prefix}/v1/service/{instance}``, the service's liveliness token."""
        return f"{self.prefix}/v1/service/{instance}"

    def vehicle_of(self, key: str) -> Optional[str]:
        """The vehicle id in a ``…/v1/vehicles/{id}/{channel}`` key, or None."""
        parts = key.rsplit("/", 4)
        if len(parts) == 5 and parts[1] == "v1" and parts[2] == "vehicles" and parts[4] in CHANNELS:
            return parts[3]
        return None

    def instance_of(self, key: str) -> Optional[str]:
        """The instance name in a ``…/v1/service/{instance}[/status]`` key, or None."""
        parts = key.split("/")
        if parts[-1] == "status":
            parts = parts[:-1]
        if len(parts) >= 3 and parts[-3] == "v1" and parts[-2] == "service":
            return parts[-1]
        return None
