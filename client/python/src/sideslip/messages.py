"""The messages of protocol version 1 as dataclasses (docs/PROTOCOL.md §4),
each with its postcard layout and JSON form.

Field order is the wire order. Every top-level message has a ``version``
field (always 1 here; keyword-only, so it can be left out when building a
message). Use :func:`sideslip.codec.encode` / :func:`sideslip.codec.decode`
to turn messages into payloads and back; the ``_write``/``_read``/``_to_obj``
/``_from_obj`` methods below are the per-type layouts they call.

>>> from sideslip.messages import Sample, SampleBatch
>>> batch = SampleBatch([Sample(t_us=10_000, steer=0.1, ax=-0.2, speed=20.0)])
>>> batch.samples[0].yaw_rate is None
True
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping, Optional

from .codec.jsonform import (
    I64_MAX,
    I64_MIN,
    U8_MAX,
    U32_MAX,
    U64_MAX,
    JsonReader,
    finite_or_none,
    required_finite,
)
from .codec.postcard import Reader, Writer
from .config import VehicleConfig
from .enums import (
    ERROR_CODES,
    EVENT_KINDS,
    FILTER_KINDS,
    REJECT_REASONS,
    ErrorCode,
    EventKind,
    FilterKind,
    RejectReason,
    flag_names,
)
from .errors import EncodeError
from .wire import PROTOCOL_VERSION, Message, read_enum, write_enum

_SAMPLE_FIXED = struct.Struct("<dd")  # steer, ax
_ESTIMATE_FIXED = struct.Struct("<9d")  # yaw_rate, beta, speed, covariance[6]
_F64 = struct.Struct("<d")
_U64_MAX = (1 << 64) - 1


# ---------------------------------------------------------------------------
# Samples


@dataclass(slots=True)
class Sample:
    """One raw sensor sample (SI units; time in integer microseconds).

    ``steer`` (hand-wheel angle, rad) and ``ax`` (m/s²) are required; the
    measurement channels ``yaw_rate`` (rad/s), ``ay`` (m/s²) and ``speed``
    (m/s) may be None (absent). The service treats a NaN channel as absent.
    """

    t_us: int
    steer: float
    ax: float
    yaw_rate: Optional[float] = None
    ay: Optional[float] = None
    speed: Optional[float] = None

    def _to_obj(self) -> dict[str, Any]:
        return {
            "t_us": self.t_us,
            "steer": required_finite(self.steer, f"steer of the sample at t_us={self.t_us}"),
            "ax": required_finite(self.ax, f"ax of the sample at t_us={self.t_us}"),
            "yaw_rate": finite_or_none(self.yaw_rate),
            "ay": finite_or_none(self.ay),
            "speed": finite_or_none(self.speed),
        }

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> Sample:
        obj = jr.obj(value, path)
        f = jr.field
        return cls(
            t_us=jr.integer(f(obj, "t_us", path), f"{path}.t_us", I64_MIN, I64_MAX),
            steer=jr.number(f(obj, "steer", path), f"{path}.steer"),
            ax=jr.number(f(obj, "ax", path), f"{path}.ax"),
            yaw_rate=jr.optional(f(obj, "yaw_rate", path, False), lambda v: jr.number(v, f"{path}.yaw_rate")),
            ay=jr.optional(f(obj, "ay", path, False), lambda v: jr.number(v, f"{path}.ay")),
            speed=jr.optional(f(obj, "speed", path, False), lambda v: jr.number(v, f"{path}.speed")),
        )


@dataclass(slots=True)
class SampleBatch(Message):
    """One or more samples of one vehicle, oldest first (on ``…/samples``)."""

    TYPE_NAME: ClassVar[str] = "SampleBatch"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    samples: list[Sample] = field(default_factory=list)

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        _write_samples(w, self.samples)

    @classmethod
    def _read(cls, r: Reader) -> SampleBatch:
        return cls(_read_samples(r))

    def _to_obj(self) -> dict[str, Any]:
        return {"version": self.version, "samples": [s._to_obj() for s in self.samples]}

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> SampleBatch:
        return cls(_samples_from_obj(obj, jr, ""))


def _write_samples(w: Writer, samples: list[Sample]) -> None:
    """A ``Vec<Sample>``: the length, then each sample (the hot path of a publisher)."""
    w.varint(len(samples))
    buf = w.buf
    pack_fixed = _SAMPLE_FIXED.pack
    pack = _F64.pack
    for s in samples:
        t = s.t_us
        if type(t) is int and 0 <= t < 1 << 62:  # the common case, inlined
            z = t << 1
            while z >= 0x80:
                buf.append((z & 0x7F) | 0x80)
                z >>= 7
            buf.append(z)
        else:
            w.i64(t)  # negative, huge or not an int: the checked path
        buf += pack_fixed(s.steer, s.ax)
        for channel in (s.yaw_rate, s.ay, s.speed):
            if channel is None:
                buf.append(0)
            else:
                buf.append(1)
                buf += pack(channel)


def _read_samples(r: Reader) -> list[Sample]:
    """A ``Vec<Sample>``."""
    samples = []
    for _ in range(r.length()):
        t_us = r.i64()
        steer = r.f64()
        ax = r.f64()
        samples.append(Sample(t_us, steer, ax, r.opt_f64(), r.opt_f64(), r.opt_f64()))
    return samples


def _samples_from_obj(obj: Mapping[str, Any], jr: JsonReader, path: str) -> list[Sample]:
    """The ``samples`` array of ``obj`` (at ``path``) in JSON form."""
    where = f"{path}.samples" if path else "samples"
    items = jr.field(obj, "samples", path)
    if not isinstance(items, list):
        raise jr.error(where, "expected an array of samples")
    return [Sample._from_obj(v, jr, f"{where}[{i}]") for i, v in enumerate(items)]


# ---------------------------------------------------------------------------
# Estimates


@dataclass(slots=True)
class Estimate:
    """The filter's estimate after one sample.

    ``covariance`` is the upper triangle of P for the state ``[r, β, u]``,
    row by row: ``(p11, p12, p13, p22, p23, p33)``; see
    :meth:`covariance_matrix`. ``nis`` is None when there was no update.
    """

    t_us: int
    yaw_rate: float
    beta: float
    speed: float
    covariance: tuple[float, float, float, float, float, float]
    nis: Optional[float]
    iterations: int
    flags: int

    def covariance_matrix(self) -> list[list[float]]:
        """The full symmetric 3×3 covariance, row-major."""
        p11, p12, p13, p22, p23, p33 = self.covariance
        return [[p11, p12, p13], [p12, p22, p23], [p13, p23, p33]]

    def flag_names(self) -> list[str]:
        """The names of the known flags set, e.g. ``['PARTIAL_UPDATE', 'OUTLIER']``."""
        return list(flag_names(self.flags))

    def _write(self, w: Writer) -> None:
        if len(self.covariance) != 6:
            raise EncodeError(f"covariance must have 6 elements, has {len(self.covariance)}")
        w.i64(self.t_us)
        w.buf += _ESTIMATE_FIXED.pack(self.yaw_rate, self.beta, self.speed, *self.covariance)
        w.opt_f64(self.nis)
        w.u8(self.iterations)
        w.u32(self.flags)

    @classmethod
    def _read(cls, r: Reader) -> Estimate:
        t_us = r.i64()
        pos = r.pos
        if pos + 72 > len(r.data):
            raise r.truncated()
        v = _ESTIMATE_FIXED.unpack_from(r.data, pos)
        r.pos = pos + 72
        return cls(t_us, v[0], v[1], v[2], v[3:], r.opt_f64(), r.u8(), r.u32())

    def _to_obj(self) -> dict[str, Any]:
        what = f"the estimate at t_us={self.t_us}"
        return {
            "t_us": self.t_us,
            "yaw_rate": required_finite(self.yaw_rate, f"yaw_rate of {what}"),
            "beta": required_finite(self.beta, f"beta of {what}"),
            "speed": required_finite(self.speed, f"speed of {what}"),
            "covariance": [required_finite(p, f"covariance of {what}") for p in self.covariance],
            "nis": finite_or_none(self.nis),
            "iterations": self.iterations,
            "flags": self.flags,
        }

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> Estimate:
        obj = jr.obj(value, path)
        f = jr.field
        cov = jr.array(f(obj, "covariance", path), f"{path}.covariance", 6)
        return cls(
            t_us=jr.integer(f(obj, "t_us", path), f"{path}.t_us", I64_MIN, I64_MAX),
            yaw_rate=jr.number(f(obj, "yaw_rate", path), f"{path}.yaw_rate"),
            beta=jr.number(f(obj, "beta", path), f"{path}.beta"),
            speed=jr.number(f(obj, "speed", path), f"{path}.speed"),
            covariance=(cov[0], cov[1], cov[2], cov[3], cov[4], cov[5]),
            nis=jr.optional(f(obj, "nis", path, False), lambda v: jr.number(v, f"{path}.nis")),
            iterations=jr.integer(f(obj, "iterations", path), f"{path}.iterations", 0, U8_MAX),
            flags=jr.integer(f(obj, "flags", path), f"{path}.flags", 0, U32_MAX),
        )


class _SlowPath(Exception):
    """Anything unusual in the fast decoder: the checked reader redoes the work and
    raises the precise error."""


def _read_estimates_fast(r: Reader, n: int) -> list[Estimate]:
    """``n`` estimates decoded with the per-field reader calls inlined (the hot path
    of a subscriber). Falls back to :meth:`Estimate._read` on any irregularity."""
    data = r.data
    pos = r.pos
    unpack_fixed = _ESTIMATE_FIXED.unpack_from
    unpack_f64 = _F64.unpack_from
    out: list[Estimate] = []
    append = out.append
    try:
        for _ in range(n):
            z = 0
            shift = 0
            while True:
                byte = data[pos]
                pos += 1
                z |= (byte & 0x7F) << shift
                if byte < 0x80:
                    break
                shift += 7
                if shift > 63:
                    raise _SlowPath
            v = unpack_fixed(data, pos)
            pos += 72
            tag = data[pos]
            if tag == 1:
                nis: Optional[float] = unpack_f64(data, pos + 1)[0]
                pos += 9
            elif tag == 0:
                nis = None
                pos += 1
            else:
                raise _SlowPath
            iterations = data[pos]
            pos += 1
            flags = 0
            shift = 0
            while True:
                byte = data[pos]
                pos += 1
                flags |= (byte & 0x7F) << shift
                if byte < 0x80:
                    break
                shift += 7
                if shift > 28:
                    raise _SlowPath
            if z >> 64 or flags >> 32:
                raise _SlowPath
            append(Estimate((z >> 1) ^ -(z & 1), v[0], v[1], v[2], v[3:], nis, iterations, flags))
    except (IndexError, struct.error):
        raise _SlowPath from None
    r.pos = pos
    return out


@dataclass(slots=True)
class EstimateBatch(Message):
    """The estimates for one ``SampleBatch``: one per accepted sample, same order."""

    TYPE_NAME: ClassVar[str] = "EstimateBatch"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    estimates: list[Estimate] = field(default_factory=list)

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        _write_estimates(w, self.estimates)

    @classmethod
    def _read(cls, r: Reader) -> EstimateBatch:
        return cls(_read_estimates(r))

    def _to_obj(self) -> dict[str, Any]:
        return {"version": self.version, "estimates": [e._to_obj() for e in self.estimates]}

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> EstimateBatch:
        return cls(_estimates_from_obj(obj, jr, ""))


def _read_estimates(r: Reader) -> list[Estimate]:
    """A ``Vec<Estimate>``: the fast decoder, or the checked one if anything is unusual."""
    n = r.length()
    start = r.pos
    try:
        return _read_estimates_fast(r, n)
    except _SlowPath:
        r.pos = start
        read = Estimate._read
        return [read(r) for _ in range(n)]


def _write_estimates(w: Writer, estimates: list[Estimate]) -> None:
    """A ``Vec<Estimate>``."""
    w.varint(len(estimates))
    for e in estimates:
        e._write(w)


def _estimates_from_obj(obj: Mapping[str, Any], jr: JsonReader, path: str) -> list[Estimate]:
    """The ``estimates`` array of ``obj`` (at ``path``) in JSON form."""
    where = f"{path}.estimates" if path else "estimates"
    items = jr.field(obj, "estimates", path)
    if not isinstance(items, list):
        raise jr.error(where, "expected an array of estimates")
    return [Estimate._from_obj(v, jr, f"{where}[{i}]") for i, v in enumerate(items)]


# ---------------------------------------------------------------------------
# Events


@dataclass(slots=True)
class Event(Message):
    """Something the service reports about one vehicle (on ``…/events``).

    On the wire ``reason`` is the payload of ``kind = sample_rejected``; here
    it is a separate field, set exactly when ``kind`` is
    ``EventKind.SAMPLE_REJECTED``.
    """

    TYPE_NAME: ClassVar[str] = "Event"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    vehicle_id: str = ""
    t_us: Optional[int] = None
    kind: EventKind = EventKind.FILTER_CREATED
    message: str = ""
    reason: Optional[RejectReason] = None

    def _check(self) -> None:
        if (self.kind is EventKind.SAMPLE_REJECTED) != (self.reason is not None):
            raise EncodeError(
                "Event.reason must be set exactly when kind is sample_rejected "
                f"(kind={self.kind}, reason={self.reason})"
            )

    def _write(self, w: Writer) -> None:
        self._check()
        w.u16(self.version)
        w.string(self.vehicle_id)
        if self.t_us is None:
            w.buf.append(0)
        else:
            w.buf.append(1)
            w.i64(self.t_us)
        write_enum(w, EVENT_KINDS, self.kind)
        if self.reason is not None:
            write_enum(w, REJECT_REASONS, self.reason)
        w.string(self.message)

    @classmethod
    def _read(cls, r: Reader) -> Event:
        vehicle_id = r.string()
        t_us = r.i64() if r.option() else None
        kind = read_enum(r, EVENT_KINDS)
        reason = read_enum(r, REJECT_REASONS) if kind is EventKind.SAMPLE_REJECTED else None
        return cls(vehicle_id, t_us, kind, r.string(), reason)

    def _to_obj(self) -> dict[str, Any]:
        self._check()
        kind: Any = self.kind.value
        if self.reason is not None:
            kind = {kind: {"reason": self.reason.value}}
        return {
            "version": self.version,
            "vehicle_id": self.vehicle_id,
            "t_us": self.t_us,
            "kind": kind,
            "message": self.message,
        }

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> Event:
        f = jr.field
        raw_kind = f(obj, "kind", "")
        reason = None
        if isinstance(raw_kind, dict):
            if len(raw_kind) != 1:
                raise jr.error("kind", "expected a name or an object with exactly one key")
            ((name, payload),) = raw_kind.items()
            kind = jr.enum(EventKind, name, "kind")
            if kind is EventKind.SAMPLE_REJECTED:
                body = jr.obj(payload, "kind.sample_rejected")
                reason = jr.enum(RejectReason, f(body, "reason", "kind.sample_rejected"), "kind.sample_rejected.reason")
            elif payload is not None:
                raise jr.error(f"kind.{name}", "this event kind carries no payload")
        else:
            kind = jr.enum(EventKind, raw_kind, "kind")
            if kind is EventKind.SAMPLE_REJECTED:
                raise jr.error("kind", 'sample_rejected needs its reason: {"sample_rejected": {"reason": …}}')
        return cls(
            vehicle_id=jr.string(f(obj, "vehicle_id", ""), "vehicle_id"),
            t_us=jr.optional(f(obj, "t_us", "", False), lambda v: jr.integer(v, "t_us", I64_MIN, I64_MAX)),
            kind=kind,
            message=jr.string(f(obj, "message", ""), "message"),
            reason=reason,
        )


# ---------------------------------------------------------------------------
# Vehicle state


@dataclass(slots=True)
class FilterHealth:
    """Health counters of one vehicle's filter, since it was created."""

    gap_resets: int = 0
    covariance_resets: int = 0
    non_finite_resets: int = 0
    low_speed_samples: int = 0
    outliers: int = 0
    jitter_events: int = 0
    adapting: bool = False
    mean_nis: Optional[float] = None

    _COUNTS: ClassVar[tuple[str, ...]] = (
        "gap_resets", "covariance_resets", "non_finite_resets",
        "low_speed_samples", "outliers", "jitter_events",
    )

    def _write(self, w: Writer) -> None:
        for name in self._COUNTS:
            w.u64(getattr(self, name))
        w.boolean(self.adapting)
        w.opt_f64(self.mean_nis)

    @classmethod
    def _read(cls, r: Reader) -> FilterHealth:
        c = [r.u64() for _ in cls._COUNTS]
        return cls(c[0], c[1], c[2], c[3], c[4], c[5], r.boolean(), r.opt_f64())

    def _to_obj(self) -> dict[str, Any]:
        obj: dict[str, Any] = {name: getattr(self, name) for name in self._COUNTS}
        obj["adapting"] = self.adapting
        obj["mean_nis"] = finite_or_none(self.mean_nis)
        return obj

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> FilterHealth:
        obj = jr.obj(value, path)
        c = [jr.integer(jr.field(obj, n, path), f"{path}.{n}", 0, U64_MAX) for n in cls._COUNTS]
        return cls(
            c[0], c[1], c[2], c[3], c[4], c[5],
            adapting=jr.boolean(jr.field(obj, "adapting", path), f"{path}.adapting"),
            mean_nis=jr.optional(jr.field(obj, "mean_nis", path, False), lambda v: jr.number(v, f"{path}.mean_nis")),
        )


@dataclass(slots=True)
class VehicleState(Message):
    """Latest estimate and filter health of one vehicle (reply on ``…/state``)."""

    TYPE_NAME: ClassVar[str] = "VehicleState"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    vehicle_id: str = ""
    last: Optional[Estimate] = None
    samples_accepted: int = 0
    samples_rejected: int = 0
    filter: FilterKind = FilterKind.IMCC_AICKF
    health: FilterHealth = field(default_factory=FilterHealth)

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        w.string(self.vehicle_id)
        if self.last is None:
            w.buf.append(0)
        else:
            w.buf.append(1)
            self.last._write(w)
        w.u64(self.samples_accepted)
        w.u64(self.samples_rejected)
        write_enum(w, FILTER_KINDS, self.filter)
        self.health._write(w)

    @classmethod
    def _read(cls, r: Reader) -> VehicleState:
        vehicle_id = r.string()
        last = Estimate._read(r) if r.option() else None
        return cls(vehicle_id, last, r.u64(), r.u64(), read_enum(r, FILTER_KINDS), FilterHealth._read(r))

    def _to_obj(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "vehicle_id": self.vehicle_id,
            "last": None if self.last is None else self.last._to_obj(),
            "samples_accepted": self.samples_accepted,
            "samples_rejected": self.samples_rejected,
            "filter": self.filter.value,
            "health": self.health._to_obj(),
        }

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> VehicleState:
        f = jr.field
        return cls(
            vehicle_id=jr.string(f(obj, "vehicle_id", ""), "vehicle_id"),
            last=jr.optional(f(obj, "last", "", False), lambda v: Estimate._from_obj(v, jr, "last")),
            samples_accepted=jr.integer(f(obj, "samples_accepted", ""), "samples_accepted", 0, U64_MAX),
            samples_rejected=jr.integer(f(obj, "samples_rejected", ""), "samples_rejected", 0, U64_MAX),
            filter=jr.enum(FilterKind, f(obj, "filter", ""), "filter"),
            health=FilterHealth._from_obj(f(obj, "health", ""), jr, "health"),
        )


# ---------------------------------------------------------------------------
# Service status and errors


@dataclass(slots=True)
class ServiceStatus(Message):
    """Counters, vehicles, version and uptime of one service instance."""

    TYPE_NAME: ClassVar[str] = "ServiceStatus"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    instance: str = ""
    version_string: str = ""
    uptime_s: float = 0.0
    vehicles: int = 0
    vehicles_checkpointed: int = 0
    workers: int = 0
    samples_in: int = 0
    estimates_out: int = 0
    events_out: int = 0
    counters: dict[RejectReason, int] = field(default_factory=dict)

    def counter(self, reason: RejectReason | str) -> int:
        """The count for one reason (0 if absent), by member or wire name."""
        return self.counters.get(RejectReason(reason), 0)

    @property
    def rejected_total(self) -> int:
        """All rejections over all reasons."""
        return sum(self.counters.values())

    def _sorted_counters(self) -> list[tuple[RejectReason, int]]:
        try:
            return sorted(self.counters.items(), key=lambda kv: REJECT_REASONS.index[kv[0]])
        except KeyError as exc:
            raise EncodeError(f"counters key {exc.args[0]!r} is not a reject reason") from None

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        w.string(self.instance)
        w.string(self.version_string)
        w.f64(self.uptime_s)
        w.u64(self.vehicles)
        w.u64(self.vehicles_checkpointed)
        w.u32(self.workers)
        w.u64(self.samples_in)
        w.u64(self.estimates_out)
        w.u64(self.events_out)
        items = self._sorted_counters()
        w.varint(len(items))
        for reason, count in items:
            write_enum(w, REJECT_REASONS, reason)
            w.u64(count)

    @classmethod
    def _read(cls, r: Reader) -> ServiceStatus:
        head = (r.string(), r.string(), r.f64(), r.u64(), r.u64(), r.u32(), r.u64(), r.u64(), r.u64())
        counters: dict[RejectReason, int] = {}
        for _ in range(r.length()):
            reason = read_enum(r, REJECT_REASONS)
            counters[reason] = r.u64()
        return cls(*head, counters)

    def _to_obj(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "instance": self.instance,
            "version_string": self.version_string,
            "uptime_s": required_finite(self.uptime_s, "uptime_s"),
            "vehicles": self.vehicles,
            "vehicles_checkpointed": self.vehicles_checkpointed,
            "workers": self.workers,
            "samples_in": self.samples_in,
            "estimates_out": self.estimates_out,
            "events_out": self.events_out,
            "counters": {reason.value: count for reason, count in self._sorted_counters()},
        }

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> ServiceStatus:
        f = jr.field

        def u64(name: str) -> int:
            return jr.integer(f(obj, name, ""), name, 0, U64_MAX)

        raw = jr.obj(f(obj, "counters", ""), "counters")
        counters = {
            jr.enum(RejectReason, k, "counters"): jr.integer(v, f"counters.{k}", 0, U64_MAX)
            for k, v in raw.items()
        }
        return cls(
            instance=jr.string(f(obj, "instance", ""), "instance"),
            version_string=jr.string(f(obj, "version_string", ""), "version_string"),
            uptime_s=jr.number(f(obj, "uptime_s", ""), "uptime_s"),
            vehicles=u64("vehicles"),
            vehicles_checkpointed=u64("vehicles_checkpointed"),
            workers=jr.integer(f(obj, "workers", ""), "workers", 0, U32_MAX),
            samples_in=u64("samples_in"),
            estimates_out=u64("estimates_out"),
            events_out=u64("events_out"),
            counters=counters,
        )


@dataclass(slots=True)
class ErrorReply(Message):
    """The payload of every error reply to a query."""

    TYPE_NAME: ClassVar[str] = "ErrorReply"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    code: ErrorCode = ErrorCode.INTERNAL
    message: str = ""

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        write_enum(w, ERROR_CODES, self.code)
        w.string(self.message)

    @classmethod
    def _read(cls, r: Reader) -> ErrorReply:
        return cls(read_enum(r, ERROR_CODES), r.string())

    def _to_obj(self) -> dict[str, Any]:
        return {"version": self.version, "code": self.code.value, "message": self.message}

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> ErrorReply:
        return cls(
            code=jr.enum(ErrorCode, jr.field(obj, "code", ""), "code"),
            message=jr.string(jr.field(obj, "message", ""), "message"),
        )


# ---------------------------------------------------------------------------
# Fleet batches on shard keys (docs/PROTOCOL.md, shard keys)


@dataclass(slots=True)
class VehicleSamples:
    """One vehicle's samples inside a :class:`FleetSampleBatch`, oldest first."""

    vehicle_id: str
    samples: list[Sample] = field(default_factory=list)

    def _write(self, w: Writer) -> None:
        w.string(self.vehicle_id)
        _write_samples(w, self.samples)

    @classmethod
    def _read(cls, r: Reader) -> VehicleSamples:
        return cls(r.string(), _read_samples(r))

    def _to_obj(self) -> dict[str, Any]:
        return {"vehicle_id": self.vehicle_id, "samples": [s._to_obj() for s in self.samples]}

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> VehicleSamples:
        obj = jr.obj(value, path)
        return cls(
            vehicle_id=jr.string(jr.field(obj, "vehicle_id", path), f"{path}.vehicle_id"),
            samples=_samples_from_obj(obj, jr, path),
        )


class _FleetBatch(Message):
    """What the two fleet batches share: ``version`` and one entry per
    vehicle (``_ENTRY``: :class:`VehicleSamples` or :class:`VehicleEstimates`),
    in postcard a length and the entries, in JSON the array ``vehicles``."""

    _ENTRY: ClassVar[Any]
    _ENTRY_SHAPE: ClassVar[str]
    vehicles: list[Any]

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        w.varint(len(self.vehicles))
        for v in self.vehicles:
            v._write(w)

    @classmethod
    def _read(cls, r: Reader) -> Any:
        return cls([cls._ENTRY._read(r) for _ in range(r.length())])

    def _to_obj(self) -> dict[str, Any]:
        return {"version": self.version, "vehicles": [v._to_obj() for v in self.vehicles]}

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> Any:
        items = jr.field(obj, "vehicles", "")
        if not isinstance(items, list):
            raise jr.error("vehicles", f"expected an array of {cls._ENTRY_SHAPE} objects")
        return cls([cls._ENTRY._from_obj(v, jr, f"vehicles[{i}]") for i, v in enumerate(items)])


@dataclass(slots=True)
class FleetSampleBatch(_FleetBatch):
    """Samples of several vehicles of one shard (on ``…/v1/shards/{s}/samples``).

    Its size for the service's batch limit is the total number of samples
    over all vehicles (:attr:`batch_len`).
    """

    TYPE_NAME: ClassVar[str] = "FleetSampleBatch"
    _ENTRY: ClassVar[Any] = VehicleSamples
    _ENTRY_SHAPE: ClassVar[str] = "{vehicle_id, samples}"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    vehicles: list[VehicleSamples] = field(default_factory=list)

    @property
    def batch_len(self) -> int:
        """Samples over all vehicles."""
        return sum(len(v.samples) for v in self.vehicles)


@dataclass(slots=True)
class VehicleEstimates:
    """One vehicle's estimates inside a :class:`FleetEstimateBatch`, in sample order."""

    vehicle_id: str
    estimates: list[Estimate] = field(default_factory=list)

    def _write(self, w: Writer) -> None:
        w.string(self.vehicle_id)
        _write_estimates(w, self.estimates)

    @classmethod
    def _read(cls, r: Reader) -> VehicleEstimates:
        return cls(r.string(), _read_estimates(r))

    def _to_obj(self) -> dict[str, Any]:
        return {"vehicle_id": self.vehicle_id, "estimates": [e._to_obj() for e in self.estimates]}

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> VehicleEstimates:
        obj = jr.obj(value, path)
        return cls(
            vehicle_id=jr.string(jr.field(obj, "vehicle_id", path), f"{path}.vehicle_id"),
            estimates=_estimates_from_obj(obj, jr, path),
        )


@dataclass(slots=True)
class FleetEstimateBatch(_FleetBatch):
    """Estimates of several vehicles of one shard (on ``…/v1/shards/{s}/estimates``).

    One ``FleetSampleBatch`` may be answered by several of these (one per
    service worker); each vehicle's estimates arrive in order.
    """

    TYPE_NAME: ClassVar[str] = "FleetEstimateBatch"
    _ENTRY: ClassVar[Any] = VehicleEstimates
    _ENTRY_SHAPE: ClassVar[str] = "{vehicle_id, estimates}"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    vehicles: list[VehicleEstimates] = field(default_factory=list)

    @property
    def batch_len(self) -> int:
        """Estimates over all vehicles."""
        return sum(len(v.estimates) for v in self.vehicles)


@dataclass(slots=True)
class ShardRange:
    """Shards ``first`` to ``last``, both inclusive."""

    first: int
    last: int

    def _write(self, w: Writer) -> None:
        w.u32(self.first)
        w.u32(self.last)

    @classmethod
    def _read(cls, r: Reader) -> ShardRange:
        return cls(r.u32(), r.u32())

    def _to_obj(self) -> dict[str, Any]:
        return {"first": self.first, "last": self.last}

    @classmethod
    def _from_obj(cls, value: Any, jr: JsonReader, path: str) -> ShardRange:
        obj = jr.obj(value, path)
        return cls(
            first=jr.integer(jr.field(obj, "first", path), f"{path}.first", 0, U32_MAX),
            last=jr.integer(jr.field(obj, "last", path), f"{path}.last", 0, U32_MAX),
        )


@dataclass(slots=True)
class ShardMap(Message):
    """Which of ``count`` shards an instance serves (reply on ``…/v1/service/{instance}/shards``)."""

    TYPE_NAME: ClassVar[str] = "ShardMap"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    instance: str = ""
    count: int = 0
    served: list[ShardRange] = field(default_factory=list)

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        w.string(self.instance)
        w.u32(self.count)
        w.varint(len(self.served))
        for r in self.served:
            r._write(w)

    @classmethod
    def _read(cls, r: Reader) -> ShardMap:
        instance = r.string()
        count = r.u32()
        return cls(instance, count, [ShardRange._read(r) for _ in range(r.length())])

    def _to_obj(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "instance": self.instance,
            "count": self.count,
            "served": [r._to_obj() for r in self.served],
        }

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> ShardMap:
        f = jr.field
        items = f(obj, "served", "")
        if not isinstance(items, list):
            raise jr.error("served", "expected an array of {first, last} objects")
        return cls(
            instance=jr.string(f(obj, "instance", ""), "instance"),
            count=jr.integer(f(obj, "count", ""), "count", 0, U32_MAX),
            served=[ShardRange._from_obj(v, jr, f"served[{i}]") for i, v in enumerate(items)],
        )


MESSAGE_TYPES: dict[str, type[Any]] = {
    cls.TYPE_NAME: cls
    for cls in (
        SampleBatch, EstimateBatch, Event, VehicleState, VehicleConfig, ServiceStatus, ErrorReply,
        FleetSampleBatch, FleetEstimateBatch, ShardMap,
    )
}
"""Every top-level message class by its wire type name."""
