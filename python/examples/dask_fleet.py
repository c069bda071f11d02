"""The sideslip batch engine on a Dask cluster: a partitioned Parquet data
set of sample logs (docs/SPEC.md §7), grouped by vehicle, estimated partition
by partition with ``map_partitions`` on a ``distributed.LocalCluster``, and
compared with ``sideslip batch`` on the same files.

    python examples/dask_fleet.py DATASET_DIR [--sideslip target/release/sideslip] [--out estimates.parquet]

DATASET_DIR is a directory of Parquet sample logs in which every vehicle's
rows are in one file (for instance hive directories by vehicle bucket, as
``sideslip repartition`` writes them, or as ``--simulate N`` makes them).
Each file is one Dask partition (``split_row_groups=False``), so each
partition holds whole vehicles and its estimates are the command's for
those vehicles. A data set laid out otherwise can be grouped first with
``ddf.shuffle(on="vehicle_id")``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

import sideslip_batch

#: The sample log's columns (SPEC §7.2); other columns of the data set
#: (the hive partition key) are left out.
SAMPLE_COLUMNS = ["vehicle_id", "t", "steer", "ax", "yaw_rate", "ay", "speed"]


def estimate_partition(frame: pd.DataFrame) -> pd.DataFrame:
    """One partition's estimates, with Arrow types kept (pyarrow dtypes)."""
    table = pa.Table.from_pandas(frame[SAMPLE_COLUMNS], preserve_index=False)
    # One thread: Dask runs a partition per worker thread.
    return sideslip_batch.estimate(table, jobs=1).to_pandas(types_mapper=pd.ArrowDtype)


def empty_estimates() -> pd.DataFrame:
    """The estimate log's columns and types, no rows: Dask's ``meta``."""
    empty = pa.table(
        {
            "vehicle_id": pa.array([], pa.string()),
            "t": pa.array([], pa.decimal128(18, 6)),
            "steer": pa.array([], pa.float64()),
            "ax": pa.array([], pa.float64()),
            "yaw_rate": pa.array([], pa.float64()),
            "ay": pa.array([], pa.float64()),
            "speed": pa.array([], pa.float64()),
        }
    )
    return sideslip_batch.estimate(empty).to_pandas(types_mapper=pd.ArrowDtype)


def estimate_dataset(dataset: Path, client: object) -> pa.Table:
    """The estimates of every vehicle of ``dataset`` computed on ``client``'s
    cluster, one task per file, as one Table (partitions in file order)."""
    import dask.dataframe as dd

    ddf = dd.read_parquet(str(dataset), split_row_groups=False, dtype_backend="pyarrow")
    out = ddf.map_partitions(estimate_partition, meta=empty_estimates())
    frame = client.compute(out).result()  # type: ignore[attr-defined]
    return pa.Table.from_pandas(frame, preserve_index=False)


def sorted_rows(table: pa.Table) -> pa.Table:
    """``table`` in (vehicle_id, t) order."""
    return table.take(pc.sort_indices(table, sort_keys=[("vehicle_id", "ascending"), ("t", "ascending")]))


def same_estimates(ours: pa.Table, theirs: pa.Table) -> bool:
    """Whether two estimate logs hold the same rows, in any vehicle order."""
    ours = ours.select(theirs.column_names).cast(theirs.schema)
    return sorted_rows(ours).equals(sorted_rows(theirs))


def simulate_dataset(sideslip: Path, directory: Path, vehicles: int, buckets: int = 4) -> Path:
    """A simulated fleet as hive directories ``part=K`` of Parquet files,
    each vehicle in one part (not named ``bucket=K``: that is the command's
    hash layout, SPEC §7.6, which this is not)."""
    import pyarrow.csv as pacsv

    csv = directory / "fleet.csv"
    subprocess.run(
        [str(sideslip), "simulate", "--vehicles", str(vehicles), "--out", str(csv)], check=True, capture_output=True
    )
    types = {"vehicle_id": pa.string(), "t": pa.decimal128(18, 6)}
    table = pacsv.read_csv(csv, convert_options=pacsv.ConvertOptions(column_types=types)).select(SAMPLE_COLUMNS)
    ids = sorted(set(table["vehicle_id"].to_pylist()))
    part_of = {v: k % buckets for k, v in enumerate(ids)}
    table = table.append_column("part", pa.array([part_of[v] for v in table["vehicle_id"].to_pylist()], pa.int32()))
    root = directory / "dataset"
    pq.write_to_dataset(table, root, partition_cols=["part"])
    return root


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", type=Path, help="a directory of Parquet sample logs")
    parser.add_argument("--simulate", type=int, metavar="N", help="simulate N vehicles into a data set first")
    parser.add_argument("--sideslip", type=Path, default=Path("target/debug/sideslip"), help="the sideslip binary")
    parser.add_argument("--out", type=Path, help="write the estimates here (Parquet)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2, help="threads per worker")
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory() as tmp:
        dataset = args.dataset
        if args.simulate:
            dataset = simulate_dataset(args.sideslip, Path(tmp), args.simulate)
        if dataset is None:
            parser.error("give DATASET_DIR or --simulate N")
        with LocalCluster(
            n_workers=args.workers, threads_per_worker=args.threads, processes=False, dashboard_address=None
        ) as cluster, Client(cluster) as client:
            ours = estimate_dataset(dataset, client)
        print(f"dask: {ours.num_rows} estimates of {len(pc.unique(ours['vehicle_id']))} vehicles")
        if args.out:
            pq.write_table(ours, args.out)
        reference = Path(tmp) / "cli.parquet"
        subprocess.run(
            [str(args.sideslip), "batch", "--quiet", "-i", str(dataset), "-o", str(reference)], check=True
        )
        same = same_estimates(ours, pq.read_table(reference))
        print("same as `sideslip batch`:", same)
        return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
