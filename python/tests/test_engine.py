"""sideslip_batch against ``sideslip batch``: the same rows give the same
estimate log, and bad input a clear BatchError."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pytest

import sideslip_batch
from sideslip_batch import BatchError

from conftest import cli_batch, run_cli, sort_estimates

#: The paper's linear three-state model, which the smoothers take.
LINEAR = {"vehicle": {"tyre": "linear", "augment": "none"}}


def cli_rejections(stderr: str) -> dict[str, int]:
    """The rejected rows by reason from the command's summary."""
    counts: dict[str, int] = {}
    block = stderr.split("rejected rows:", 1)[1]
    for line in block.splitlines()[1:]:
        m = re.fullmatch(r"  ([a-z_]+): (\d+)", line)
        if m:
            counts[m.group(1)] = int(m.group(2))
        elif not line.startswith("    "):
            break
    return counts


def test_estimate_equals_the_command_on_the_same_rows(fleet, sideslip_bin: Path, tmp_path: Path) -> None:
    table, samples = fleet
    expected = cli_batch(sideslip_bin, samples, tmp_path / "cli.parquet")
    got = sideslip_batch.run(table, jobs=2)
    assert got.estimates.schema == expected.schema
    assert got.estimates.num_rows == expected.num_rows > 10_000
    assert got.estimates.equals(expected)
    assert got.vehicles == 12
    assert got.rows == table.num_rows
    # The same rejected rows, by reason, as the command counts them.
    done = run_cli(sideslip_bin, "batch", "-i", samples, "-o", tmp_path / "again.parquet", "--quiet")
    assert got.rejected == cli_rejections(done.stderr)
    # The three bad rows of the fixture.
    assert sum(got.rejected.values()) == 3, got.rejected


def test_the_output_does_not_depend_on_jobs_batches_or_row_order(fleet) -> None:
    table, _ = fleet
    reference = sideslip_batch.estimate(table, jobs=1)
    batches = table.to_batches(max_chunksize=777)
    assert len(batches) > 10
    assert sideslip_batch.estimate(batches, jobs=3).equals(reference)
    # The duplicate is an exact copy: whichever copy is kept, the same log.
    reversed_rows = table.take(pa.array(range(table.num_rows - 1, -1, -1)))
    assert sideslip_batch.estimate(reversed_rows, jobs=2).equals(reference)


def test_every_time_type_gives_the_same_estimates(fleet) -> None:
    table, _ = fleet
    reference = sideslip_batch.estimate(table)
    micros = pc.cast(pc.multiply(table["t"], pa.scalar(1_000_000, pa.decimal128(18, 0))), pa.int64())
    micros = pc.cast(micros, pa.int64())
    for t in [micros, micros.cast(pa.timestamp("us")), micros.cast(pa.timestamp("us", tz="UTC"))]:
        other = table.set_column(table.schema.get_field_index("t"), "t", t)
        assert sideslip_batch.estimate(other).equals(reference), t.type


def test_partitions_split_the_fleet_as_the_command_does(fleet, sideslip_bin: Path, tmp_path: Path) -> None:
    table, samples = fleet
    whole = sideslip_batch.estimate(table)
    parts = [sideslip_batch.estimate(table, partition=(i, 3)) for i in range(3)]
    assert all(p.num_rows > 0 for p in parts)
    assert sort_estimates(pa.concat_tables(parts)).equals(sort_estimates(whole))
    expected = cli_batch(sideslip_bin, samples, tmp_path / "p1.parquet", "--partition", "1/3")
    assert parts[1].equals(expected)


def test_a_pandas_frame_and_a_config_file_are_taken(fleet, sideslip_bin: Path, tmp_path: Path) -> None:
    table, samples = fleet
    config = tmp_path / "linear.json"
    config.write_text(json.dumps(LINEAR))
    expected = cli_batch(sideslip_bin, samples, tmp_path / "lin.parquet", "--config", config, "--filter", "mcc-ckf")
    got = sideslip_batch.estimate(table.to_pandas(), config=config, filter="mcc-ckf")
    assert got.equals(expected)
    assert sideslip_batch.estimate(table, config=LINEAR, filter="mcc-ckf").equals(expected)


def test_smooth_equals_the_command_and_refuses_the_four_state_model(fleet, sideslip_bin: Path, tmp_path: Path) -> None:
    table, samples = fleet
    with pytest.raises(BatchError, match='augment.*"none"'):
        sideslip_batch.smooth(table)
    config = tmp_path / "linear.toml"
    config.write_text('[vehicle]\ntyre = "linear"\naugment = "none"\n')
    expected = cli_batch(sideslip_bin, samples, tmp_path / "smooth.parquet", "--config", config, "--smooth", "rts")
    got = sideslip_batch.smooth(table, config=config)
    assert got.equals(expected)
    assert got["nis"].null_count == got.num_rows


def test_identify_gives_the_command_s_table_and_configs(fleet, sideslip_bin: Path, tmp_path: Path) -> None:
    table, samples = fleet
    config = tmp_path / "linear.json"
    config.write_text(json.dumps(LINEAR))
    directory = tmp_path / "identified"
    expected = cli_batch(
        sideslip_bin, samples, tmp_path / "id.parquet", "--config", config, "--identify", directory
    )
    got = sideslip_batch.identify(table, config=config)
    assert got.estimates.equals(expected)
    assert got.table_csv == (directory / "identification.csv").read_text()
    assert got.table.num_rows == 12
    written = {p.stem: json.loads(p.read_text()) for p in directory.glob("*.json")}
    assert got.configs == written
    assert len(got.configs) > 0


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t: t.drop_columns(["steer"]), r"lacks required column\(s\) steer"),
        (lambda t: t.set_column(1, "t", pa.array(["x"] * t.num_rows)), r"column `t` is Utf8; it must be"),
        (lambda t: t.set_column(2, "steer", pa.array([1] * t.num_rows, pa.int32())), r"column `steer` is Int32"),
    ],
)
def test_a_table_that_is_not_a_sample_log_is_refused(fleet, change, message: str) -> None:
    table, _ = fleet
    with pytest.raises(BatchError, match=message):
        sideslip_batch.estimate(change(table.slice(0, 100)))


def test_bad_options_and_non_arrow_data_are_refused(fleet) -> None:
    table, _ = fleet
    small = table.slice(0, 100)
    with pytest.raises(BatchError, match="expected Arrow data"):
        sideslip_batch.estimate({"vehicle_id": ["a"]})
    with pytest.raises(BatchError, match="filter"):
        sideslip_batch.estimate(small, filter="kalman-ish")
    with pytest.raises(BatchError, match="cannot read"):
        sideslip_batch.estimate(small, config="/nonexistent/vehicle.toml")
    with pytest.raises(BatchError, match="mass"):
        sideslip_batch.estimate(small, config={"vehicle": {"mass": -5.0}})
    with pytest.raises(BatchError, match="partition"):
        sideslip_batch.estimate(small, partition=(3, 3))
    with pytest.raises(BatchError, match="smooth"):
        sideslip_batch.run(small, smooth="magic", config=LINEAR)


def test_an_empty_table_gives_an_empty_estimate_log(fleet) -> None:
    table, _ = fleet
    out = sideslip_batch.estimate(table.slice(0, 0))
    assert out.num_rows == 0
    assert tuple(out.column_names) == sideslip_batch.ESTIMATE_COLUMNS


def test_the_package_docstring_example_runs() -> None:
    import doctest

    failures, tried = doctest.testmod(sideslip_batch, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert tried > 0 and failures == 0
