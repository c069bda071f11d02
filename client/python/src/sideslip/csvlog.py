"""Sample and estimate logs as CSV (SPEC §7, docs/PROTOCOL.md §14).

Columns are found by name in any order; unknown columns are ignored. Time
``t`` is decimal seconds, converted to integer microseconds by rounding the
*decimal text* exactly (ties away from zero), as the Rust reader does:

>>> seconds_to_micros("0.0079195"), seconds_to_micros("-0.0000005"), seconds_to_micros("1.5e-3")
(7920, -1, 1500)
>>> micros_to_seconds(1_234_568), micros_to_seconds(2_000_000), micros_to_seconds(-1)
('1.234568', '2.0', '-0.000001')

Errors name the file, line (the header is line 1) and column.
"""

from __future__ import annotations

import math
from decimal import ROUND_HALF_UP, Decimal, InvalidOperation
from pathlib import Path
from typing import IO, Iterable, Iterator, Optional, Union

from .keys import id_error
from .messages import Estimate, Sample

SAMPLE_COLUMNS = ("vehicle_id", "t", "steer", "ax", "yaw_rate", "ay", "speed")
ESTIMATE_COLUMNS = (
    "vehicle_id", "t", "yaw_rate", "beta", "speed",
    "p11", "p12", "p13", "p22", "p23", "p33", "nis", "iterations", "flags",
)


class CsvError(ValueError):
    """A problem in a CSV log, with where it is."""


def seconds_to_micros(text: str) -> Optional[int]:
    """Decimal seconds to integer microseconds (exact, ties away from zero);
    None if ``text`` is not a finite decimal number or overflows an i64."""
    s = text.strip()
    if not s or any(c not in "0123456789+-.eE" for c in s):
        return None
    try:
        value = Decimal(s)
    except InvalidOperation:
        return None
    if not value.is_finite():
        return None
    try:
        us = int(value.scaleb(6).quantize(Decimal(1), rounding=ROUND_HALF_UP))
    except InvalidOperation:
        return None
    return us if -(1 << 63) <= us < (1 << 63) else None


def micros_to_seconds(us: int) -> str:
    """Integer microseconds as exact decimal seconds: ``1234568`` → ``"1.234568"``."""
    sign = "-" if us < 0 else ""
    secs, frac = divmod(abs(us), 1_000_000)
    frac_s = f"{frac:06d}".rstrip("0") or "0"
    return f"{sign}{secs}.{frac_s}"


def _lines(source: IO[str]) -> Iterator[tuple[int, list[str]]]:
    for number, line in enumerate(source, start=1):
        if number == 1:
            line = line.lstrip("\ufeff")
        line = line.rstrip("\r\n")
        if not line.strip():
            continue
        fields = [f.strip() for f in line.split(",")]
        yield number, [f[1:-1] if len(f) >= 2 and f[0] == f[-1] == '"' else f for f in fields]


class _Table:
    def __init__(self, name: str, source: IO[str], required: Iterable[str]) -> None:
        self.name = name
        self.rows = _lines(source)
        try:
            _, header = next(self.rows)
        except StopIteration:
            raise CsvError(f"{name}: empty file; expected a header line") from None
        self.index: dict[str, int] = {}
        for i, col in enumerate(header):
            if col in self.index:
                raise CsvError(f"{name}:1: column {col!r} appears twice")
            self.index[col] = i
        missing = [c for c in required if c not in self.index]
        if missing:
            raise CsvError(f"{name}:1: missing column(s) {', '.join(missing)}")

    def get(self, row: list[str], line: int, col: str) -> str:
        i = self.index.get(col)
        return "" if i is None or i >= len(row) else row[i]

    def err(self, line: int, col: str, detail: str) -> CsvError:
        return CsvError(f"{self.name}:{line}: column {col}: {detail}")

    def number(self, row: list[str], line: int, col: str, optional: bool) -> Optional[float]:
        text = self.get(row, line, col)
        if not text:
            if optional:
                return None
            raise self.err(line, col, "empty; a number is required")
        try:
            value = float(text)
        except ValueError:
            raise self.err(line, col, f"{text!r} is not a number") from None
        if optional and not math.isfinite(value):
            return None
        return value

    def time(self, row: list[str], line: int) -> int:
        text = self.get(row, line, "t")
        us = seconds_to_micros(text)
        if us is None:
            raise self.err(line, "t", f"{text!r} is not a time in decimal seconds")
        return us

    def vehicle_id(self, row: list[str], line: int) -> str:
        vid = self.get(row, line, "vehicle_id")
        problem = id_error(vid)
        if problem:
            raise self.err(line, "vehicle_id", problem)
        return vid


Source = Union[str, Path, IO[str]]


def _open(source: Source) -> tuple[str, IO[str], bool]:
    if isinstance(source, (str, Path)):
        return str(source), open(source, encoding="utf-8", newline=""), True
    return getattr(source, "name", "<stream>"), source, False


def read_samples(source: Source) -> Iterator[tuple[str, Sample]]:
    """Yields ``(vehicle_id, Sample)`` for each record of a sample log, in file order.

    Raises :class:`CsvError` at the first bad record (naming line and column).
    """
    name, stream, owned = _open(source)
    try:
        table = _Table(name, stream, SAMPLE_COLUMNS)
        for line, row in table.rows:
            steer = table.number(row, line, "steer", False)
            ax = table.number(row, line, "ax", False)
            assert steer is not None and ax is not None
            for col, v in (("steer", steer), ("ax", ax)):
                if not math.isfinite(v):
                    raise table.err(line, col, f"{v} is not finite")
            yield table.vehicle_id(row, line), Sample(
                table.time(row, line), steer, ax,
                table.number(row, line, "yaw_rate", True),
                table.number(row, line, "ay", True),
                table.number(row, line, "speed", True),
            )
    finally:
        if owned:
            stream.close()


def read_sample_log(source: Source) -> dict[str, list[Sample]]:
    """A whole sample log grouped by vehicle (vehicles in order of first appearance)."""
    fleet: dict[str, list[Sample]] = {}
    for vid, sample in read_samples(source):
        fleet.setdefault(vid, []).append(sample)
    return fleet


def read_estimates(source: Source) -> Iterator[tuple[str, Estimate]]:
    """Yields ``(vehicle_id, Estimate)`` for each record of an estimate log."""
    name, stream, owned = _open(source)
    try:
        table = _Table(name, stream, ESTIMATE_COLUMNS)
        for line, row in table.rows:
            def req(col: str) -> float:
                v = table.number(row, line, col, False)
                assert v is not None
                return v

            def integer(col: str, hi: int) -> int:
                text = table.get(row, line, col)
                if not text.isdigit() or int(text) > hi:
                    raise table.err(line, col, f"{text!r} is not an integer in 0..{hi}")
                return int(text)

            cov = tuple(req(c) for c in ("p11", "p12", "p13", "p22", "p23", "p33"))
            yield table.vehicle_id(row, line), Estimate(
                table.time(row, line), req("yaw_rate"), req("beta"), req("speed"),
                cov,  # type: ignore[arg-type]
                table.number(row, line, "nis", True), integer("iterations", 255), integer("flags", (1 << 32) - 1),
            )
    finally:
        if owned:
            stream.close()


def write_estimate_header(out: IO[str]) -> None:
    """Writes the estimate log's header line."""
    out.write(",".join(ESTIMATE_COLUMNS) + "\n")


def write_estimate(out: IO[str], vehicle_id: str, e: Estimate) -> None:
    """Writes one estimate-log record (floats in shortest round-trip form)."""
    nis = "" if e.nis is None or not math.isfinite(e.nis) else repr(e.nis)
    fields = [vehicle_id, micros_to_seconds(e.t_us), repr(e.yaw_rate), repr(e.beta), repr(e.speed),
              *(repr(p) for p in e.covariance), nis, str(e.iterations), str(e.flags)]
    out.write(",".join(fields) + "\n")
