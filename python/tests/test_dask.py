"""The module on a real distributed engine in local mode: a Dask
``distributed.LocalCluster`` (in-process workers, no network beyond the
process) over a partitioned Parquet data set grouped by vehicle, with
``map_partitions`` (examples/dask_fleet.py), compared with ``sideslip
batch`` on the same files."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from conftest import run_cli

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dask_fleet.py"


def load_example():
    spec = importlib.util.spec_from_file_location("dask_fleet", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_dask_local_cluster_gives_the_command_s_estimates(sideslip_bin: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    example = load_example()
    dataset = example.simulate_dataset(sideslip_bin, tmp_path, vehicles=10, buckets=4)
    files = sorted(dataset.rglob("*.parquet"))
    assert len(files) == 4
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:
        ours = example.estimate_dataset(dataset, client)
    run_cli(sideslip_bin, "batch", "--quiet", "-i", dataset, "-o", tmp_path / "cli.parquet")
    theirs = pq.read_table(tmp_path / "cli.parquet")
    assert ours.num_rows == theirs.num_rows > 0
    assert len(set(ours["vehicle_id"].to_pylist())) == 10
    assert example.same_estimates(ours, theirs)
