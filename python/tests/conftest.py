"""Fixtures of the sideslip_batch tests: the ``sideslip`` binary to compare
with (``$SIDESLIP_BIN``, else ``target/debug/sideslip`` at the repository
root; missing, the tests fail), and a simulated fleet's sample log as a
pyarrow Table and as the Parquet file the command reads.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]

#: The sample log's columns and the types the command's Parquet writer uses.
SAMPLE_TYPES = {
    "vehicle_id": pa.string(),
    "t": pa.decimal128(18, 6),
    "steer": pa.float64(),
    "ax": pa.float64(),
    "yaw_rate": pa.float64(),
    "ay": pa.float64(),
    "speed": pa.float64(),
}


@pytest.fixture(scope="session")
def sideslip_bin() -> Path:
    """The ``sideslip`` binary, with Parquet support."""
    path = Path(os.environ.get("SIDESLIP_BIN") or REPO_ROOT / "target" / "debug" / "sideslip")
    if not path.is_file():
        pytest.fail(f"{path} is not a file: build it (cargo build -p sideslip --features parquet) or set SIDESLIP_BIN")
    return path


def run_cli(binary: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """Runs ``sideslip ARGS``; fails the test with its stderr if it fails."""
    done = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"sideslip {' '.join(map(str, args))} exited {done.returncode}:\n{done.stderr[-4000:]}")
    return done


def simulate(binary: Path, directory: Path, vehicles: int, seed: int = 7, prefix: str = "car") -> pa.Table:
    """A simulated fleet's sample log (``sideslip simulate``) as a Table of
    the sample log's columns, ``t`` as exact decimal seconds."""
    csv = directory / f"sim-{vehicles}-{seed}.csv"
    run_cli(binary, "simulate", "--vehicles", vehicles, "--seed", seed, "--id-prefix", prefix, "--out", csv)
    table = pacsv.read_csv(csv, convert_options=pacsv.ConvertOptions(column_types=SAMPLE_TYPES))
    return table.select(list(SAMPLE_TYPES))


def with_bad_rows(table: pa.Table) -> pa.Table:
    """``table`` with rows both readers reject (a non-finite steer, a null
    id) and one the tracker rejects (a duplicate time), shuffled by a
    fixed permutation so that the engine has to sort."""
    first = table.slice(0, 1).to_pylist()[0]
    bad = [
        dict(first, steer=float("nan")),
        dict(first, vehicle_id=None),
        dict(first),  # the first row again: a duplicate time
    ]
    table = pa.concat_tables([table, pa.Table.from_pylist(bad, schema=table.schema)])
    n = table.num_rows
    order = pa.array([(k * 7919) % n for k in range(n)], pa.int64())
    assert len(set(order.to_pylist())) == n
    return table.take(order)


@pytest.fixture(scope="session")
def fleet(sideslip_bin: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[pa.Table, Path]:
    """Twelve simulated vehicles with a few bad rows, rows shuffled: the
    Table and the same rows as a Parquet file."""
    directory = tmp_path_factory.mktemp("fleet")
    table = with_bad_rows(simulate(sideslip_bin, directory, 12))
    path = directory / "samples.parquet"
    pq.write_table(table, path, row_group_size=5000)
    return table, path


def cli_batch(binary: Path, samples: Path, out: Path, *args: object) -> pa.Table:
    """``sideslip batch`` of ``samples`` into ``out`` (Parquet), read back."""
    run_cli(binary, "batch", "--quiet", "-i", samples, "-o", out, *args)
    return pq.read_table(out)


def sort_estimates(table: pa.Table) -> pa.Table:
    """The estimate rows sorted by (vehicle_id, t), for comparing outputs
    assembled in another order."""
    return table.take(pc.sort_indices(table, sort_keys=[("vehicle_id", "ascending"), ("t", "ascending")]))
