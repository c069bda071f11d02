"""Samples per second of the Python module against ``sideslip batch`` on
the same rows (docs/PERFORMANCE.md, "The batch engine in Python").

    python bench/bench_batch.py --sideslip target/release/sideslip --vehicles 1000 [--jobs 2] [--repeat 3]
        [--batch-run target/release/examples/batch_run]

Simulates a fleet (``sideslip simulate``; 2,000 rows a vehicle, 20 s at 100 Hz),
writes it as one Parquet sample log (``t`` as decimal128(18, 6)), then
times, one after the other:

- the command: ``sideslip batch --quiet -i samples.parquet -o out.parquet``
  (wall time of the process: reading, spilling, sorting, estimating,
  writing the Parquet output);
- the module on the Table in memory: ``sideslip_batch.estimate(table)``
  (wall time of the call: reading the Arrow columns, sorting, estimating,
  making the estimate Table);
- the module from the file: ``pyarrow.parquet.read_table`` + ``estimate``.

Each is run ``--repeat`` times and the best kept; the outputs are checked
equal. Prints rows/s of each and the module's ratio to the command.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

import sideslip_batch

COLUMNS = ["vehicle_id", "t", "steer", "ax", "yaw_rate", "ay", "speed"]


def cpu_seconds() -> float:
    """User + system CPU of this process (all its threads) and of its
    waited-for children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def best(repeat: int, f):
    """The best wall time of ``repeat`` calls of ``f``, the CPU time of that
    call, and its result."""
    runs, result = [], None
    for _ in range(repeat):
        cpu, start = cpu_seconds(), time.perf_counter()
        result = f()
        runs.append((time.perf_counter() - start, cpu_seconds() - cpu))
    wall, cpu = min(runs)
    return wall, cpu, result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sideslip", type=Path, required=True)
    p.add_argument("--vehicles", type=int, default=1000)
    p.add_argument("--jobs", type=int, default=None)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--input", type=Path, help="a Parquet sample log instead of simulating")
    p.add_argument(
        "--batch-run",
        type=Path,
        help="time this build of the batch_run example (the command's sideslip_batch::run without the CLI) "
        "instead of `sideslip batch`",
    )
    a = p.parse_args()
    with tempfile.TemporaryDirectory(dir=".") as tmp:
        tmp = Path(tmp)
        samples = a.input
        if samples is None:
            csv = tmp / "fleet.csv"
            subprocess.run([str(a.sideslip), "simulate", "--vehicles", str(a.vehicles), "--out", str(csv)], check=True, capture_output=True)
            types = {"vehicle_id": pa.string(), "t": pa.decimal128(18, 6)}
            table = pacsv.read_csv(csv, convert_options=pacsv.ConvertOptions(column_types=types)).select(COLUMNS)
            csv.unlink()
            samples = tmp / "samples.parquet"
            pq.write_table(table, samples)
        table = pq.read_table(samples)
        rows = table.num_rows
        jobs = [] if a.jobs is None else ["--jobs", str(a.jobs)]
        out = tmp / "out.parquet"
        if a.batch_run:
            command = [str(a.batch_run), str(samples), "--output", str(out), *jobs]
        else:
            command = [str(a.sideslip), "batch", "--quiet", "-i", str(samples), "-o", str(out), *jobs]
        cli, cli_cpu, _ = best(a.repeat, lambda: subprocess.run(command, check=True, capture_output=True))
        mem, mem_cpu, ours = best(a.repeat, lambda: sideslip_batch.estimate(table, jobs=a.jobs))
        file, file_cpu, _ = best(a.repeat, lambda: sideslip_batch.estimate(pq.read_table(samples), jobs=a.jobs))
        assert ours.equals(pq.read_table(out)), "the module's estimates differ from the command's"
        vehicles = len(table["vehicle_id"].unique())
        print(f"rows: {rows:,} ({vehicles} vehicles), jobs: {a.jobs or 'all cores'}, best of {a.repeat}, load {os.getloadavg()[0]:.1f}")
        for name, t, cpu in [
            (("batch_run" if a.batch_run else "sideslip batch") + " (file -> file)", cli, cli_cpu),
            ("estimate(table) (in memory)", mem, mem_cpu),
            ("read_table + estimate (file -> table)", file, file_cpu),
        ]:
            print(
                f"  {name:40s} wall {t:7.3f} s  {rows / t / 1e6:5.2f} M samples/s  {cli / t:5.2f} x the command;"
                f"  CPU {cpu:6.2f} s  {cpu / rows * 1e6:5.2f} us/sample"
            )


if __name__ == "__main__":
    main()
