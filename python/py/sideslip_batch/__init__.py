"""The sideslip batch engine (``sideslip batch``) in Python, on Arrow data.

A sample table goes in: the columns of a sample log (docs/SPEC.md §7.2),
found by name, in any order, others ignored::

    vehicle_id  string (utf8, large_utf8 or utf8_view)
    t           seconds: decimal (e.g. decimal128(18, 6)), timestamp (s, ms,
                us, ns; the timezone is ignored), int64 microseconds or
                float64 seconds (SPEC §7.4)
    steer, ax   float64 or float32, required in every row
    yaw_rate, ay, speed   float64 or float32, null for an absent channel

as a ``pyarrow.Table``, ``RecordBatch``, list of batches,
``RecordBatchReader``, pandas ``DataFrame`` or any object with
``__arrow_c_stream__`` (polars, DuckDB, ...). It is handed to the engine
through the Arrow C stream interface without a copy of its columns, and the
interpreter is released while the engine runs (on ``jobs`` threads).

A ``pyarrow.Table`` of the estimate log comes out (``vehicle_id``, ``t`` as
decimal128(18, 6) seconds, ``yaw_rate`` ``beta`` ``speed`` ``p11`` ...
``p33``, ``nis``, ``iterations``, ``flags``): the rows ``sideslip batch``
writes for the same rows, in its order (vehicles by ascending FNV-1a 64
hash of their id, then id; each vehicle's estimates in time order), with
the same values bit for bit. It is the command's engine, not a copy: the
same reader, sort, lanes, trackers and smoothers (crate sideslip-batch,
``sideslip_batch::arrow``).

Rows the reader or the tracker rejects are counted, never raised: see
:func:`run` for the counts. Anything else wrong (a missing column, a column
of a type the reader does not take, a bad config, the smoother refusing the
model) raises :class:`BatchError` with the engine's message.

>>> import pyarrow as pa, sideslip_batch
>>> samples = pa.table({
...     "vehicle_id": ["car-1"] * 3, "t": [0.0, 0.01, 0.02],
...     "steer": [0.0] * 3, "ax": [0.0] * 3, "yaw_rate": [0.0] * 3,
...     "ay": [0.0] * 3, "speed": [20.0] * 3})
>>> out = sideslip_batch.estimate(samples)
>>> out.num_rows, out.column_names[:5]
(3, ['vehicle_id', 't', 'yaw_rate', 'beta', 'speed'])
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Tuple, Union

import pyarrow as pa

from . import sideslip_native as _native

__all__ = [
    "BatchError",
    "ESTIMATE_COLUMNS",
    "Identification",
    "Run",
    "estimate",
    "identify",
    "run",
    "smooth",
]

#: Raised when the engine refuses the input or the options.
BatchError = _native.BatchError

#: The estimate log's columns, in order.
ESTIMATE_COLUMNS: Tuple[str, ...] = tuple(_native.ESTIMATE_COLUMNS)

Config = Union[None, str, "os.PathLike[str]", Mapping[str, Any]]


@dataclass
class Run:
    """What :func:`run` gives back.

    ``estimates`` is the estimate log; ``rows`` the rows read, ``samples``
    those of the partition's vehicles, ``vehicles`` and ``estimated`` the
    vehicles seen and estimates made; ``rejected`` the rows rejected, by
    reason (``duplicate``, ``non_finite``, ...), with the first few as
    ``(reason, row number from 1, message)`` in ``rejected_examples``;
    ``method`` how the vehicles were run (``Lanes``, ``Tracker``,
    ``Smooth(Rts)``, ...).
    """

    estimates: pa.Table
    rows: int
    samples: int
    vehicles: int
    estimated: int
    method: str
    rejected: dict = field(default_factory=dict)
    rejected_examples: list = field(default_factory=list)
    identification_csv: Optional[str] = None
    tuning_csv: Optional[str] = None
    configs: dict = field(default_factory=dict)
    not_identified: dict = field(default_factory=dict)


@dataclass
class Identification:
    """What :func:`identify` gives back.

    ``table`` is the identification table (one row per vehicle: the fitted
    stiffnesses with their 95 % intervals, or why there is no fit), the
    rows of ``identification.csv`` of ``sideslip batch --identify``, whose
    text is ``table_csv``; ``tuning`` / ``tuning_csv`` likewise for
    ``tune=True`` (``tuning.csv``); ``configs`` each fitted vehicle's
    complete vehicle config (the JSON ``<vehicle id>.json`` the command
    writes, parsed), which ``config=`` accepts; ``estimates`` the estimate
    log made with the configured (not the fitted) parameters.
    """

    table: pa.Table
    table_csv: str
    configs: dict
    estimates: pa.Table
    tuning: Optional[pa.Table] = None
    tuning_csv: Optional[str] = None


def _as_arrow(data: Any) -> Any:
    """``data`` as an object with ``__arrow_c_stream__``."""
    if hasattr(data, "__arrow_c_stream__"):
        return data
    if isinstance(data, pa.RecordBatch):
        return pa.Table.from_batches([data])
    if isinstance(data, (list, tuple)):
        if not data:
            raise BatchError("an empty list of record batches has no schema; pass a pyarrow Table")
        return pa.Table.from_batches(list(data))
    if type(data).__module__.startswith("pandas") and hasattr(data, "columns"):
        return pa.Table.from_pandas(data, preserve_index=False)
    raise BatchError(
        "expected Arrow data (a pyarrow Table, RecordBatch, list of batches, RecordBatchReader, "
        f"pandas DataFrame or an object with __arrow_c_stream__), got {type(data).__name__}"
    )


def _config_text(config: Config) -> Tuple[Optional[str], bool]:
    """The text of a vehicle config and whether it is JSON: a mapping (the
    fields of VehicleConfig, docs/PROTOCOL.md) or the path of a TOML or
    JSON file, as ``sideslip batch --config`` takes."""
    if config is None:
        return None, False
    if isinstance(config, Mapping):
        return json.dumps(dict(config)), True
    if isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise BatchError(f"cannot read {path}: {e}") from None
        if path.endswith(".json"):
            return text, True
        if path.endswith(".toml"):
            return text, False
        return text, text.lstrip().startswith("{")
    raise BatchError(f"config must be a mapping or the path of a TOML or JSON file, got {type(config).__name__}")


def run(
    data: Any,
    *,
    config: Config = None,
    filter: Optional[str] = None,
    smooth: Optional[str] = None,
    identify: bool = False,
    fit_yaw_inertia: bool = False,
    tune: bool = False,
    partition: Tuple[int, int] = (0, 1),
    jobs: Optional[int] = None,
) -> Run:
    """Runs the batch engine on ``data`` and returns the estimates with the
    run's counts.

    The options are those of ``sideslip batch``: ``config`` (``--config``:
    a mapping of VehicleConfig fields or a TOML/JSON file's path),
    ``filter`` (``--filter``: ``ckf``, ``srckf``, ``mcc-ckf``, ``imcc-ckf``,
    ``aickf``, ``imcc-aickf``, ``imcc-aickf-sqrt``, ``ekf``, ``ukf``),
    ``smooth`` (``--smooth``: ``"rts"`` or ``"gauss-newton"``),
    ``identify``/``fit_yaw_inertia``/``tune`` (``--identify``,
    ``--identify-yaw-inertia``, ``--tune``; the tables and configs are
    returned instead of written), ``partition`` (``--partition i/N`` as
    ``(i, N)``: only the vehicles whose id hash mod N is i) and ``jobs``
    (``--jobs``; default: the available cores).
    """
    text, is_json = _config_text(config)
    out = _native.run(
        _as_arrow(data),
        config=text,
        config_json=is_json,
        filter=filter,
        smooth=smooth,
        identify=identify,
        fit_yaw_inertia=fit_yaw_inertia,
        tune=tune,
        partition=tuple(partition),
        jobs=jobs,
    )
    return Run(
        estimates=pa.table(out["estimates"]),
        rows=out["rows"],
        samples=out["samples"],
        vehicles=out["vehicles"],
        estimated=out["estimated"],
        method=out["method"],
        rejected=dict(out["rejected"]),
        rejected_examples=list(out["rejected_examples"]),
        identification_csv=out["identification"],
        tuning_csv=out["tuning"],
        configs=dict(out["configs"]),
        not_identified=dict(out.get("not_identified", {})),
    )


def estimate(
    data: Any,
    *,
    config: Config = None,
    filter: Optional[str] = None,
    partition: Tuple[int, int] = (0, 1),
    jobs: Optional[int] = None,
) -> pa.Table:
    """The estimate log of ``data`` (one or many vehicles): the rows
    ``sideslip batch`` writes for the same rows; options as :func:`run`."""
    return run(data, config=config, filter=filter, partition=partition, jobs=jobs).estimates


def smooth(
    data: Any,
    *,
    method: str = "rts",
    config: Config = None,
    filter: Optional[str] = None,
    partition: Tuple[int, int] = (0, 1),
    jobs: Optional[int] = None,
) -> pa.Table:
    """The smoothed estimate log of ``data`` (``sideslip batch --smooth
    METHOD``): each vehicle's estimates from its whole log, ``"rts"`` or
    ``"gauss-newton"``. The smoothers take the three-state model: with the
    default four-state model (the online stiffness scale) they refuse, and
    :class:`BatchError` says to set ``augment = "none"`` in the config."""
    return run(
        data, config=config, filter=filter, smooth=method, partition=partition, jobs=jobs
    ).estimates


def _csv_table(text: str) -> pa.Table:
    import pyarrow.csv as pacsv

    return pacsv.read_csv(io.BytesIO(text.encode("utf-8")))


def identify(
    data: Any,
    *,
    config: Config = None,
    fit_yaw_inertia: bool = False,
    tune: bool = False,
    filter: Optional[str] = None,
    partition: Tuple[int, int] = (0, 1),
    jobs: Optional[int] = None,
) -> Identification:
    """Re-identifies each vehicle's cornering stiffnesses (and with
    ``fit_yaw_inertia`` its yaw inertia; with ``tune`` its noise Q and R)
    from its log, as ``sideslip batch --identify DIR [--tune]`` does, and
    returns the tables and configs it would write into DIR."""
    r = run(
        data,
        config=config,
        filter=filter,
        identify=True,
        fit_yaw_inertia=fit_yaw_inertia,
        tune=tune,
        partition=partition,
        jobs=jobs,
    )
    table_csv = r.identification_csv or ""
    return Identification(
        table=_csv_table(table_csv),
        table_csv=table_csv,
        configs={vehicle: json.loads(text) for vehicle, text in r.configs.items()},
        estimates=r.estimates,
        tuning=_csv_table(r.tuning_csv) if r.tuning_csv else None,
        tuning_csv=r.tuning_csv,
    )
