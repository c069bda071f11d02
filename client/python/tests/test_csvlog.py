"""Sample and estimate logs (docs/PROTOCOL.md §14): exact time rounding,
absent channels, errors with line and column, and estimate-log round trips."""

from __future__ import annotations

import io

import pytest

from sideslip import Estimate, Sample
from sideslip.csvlog import (
    CsvError,
    micros_to_seconds,
    read_estimates,
    read_sample_log,
    seconds_to_micros,
    write_estimate,
    write_estimate_header,
)


@pytest.mark.parametrize(
    "text, us",
    [("1.2345675", 1_234_568), ("0.0000005", 1), ("0.00000049", 0), ("-0.0000005", -1), ("1.5e-3", 1_500),
     ("0.0079195", 7_920), ("12.345678", 12_345_678), ("-0.5", -500_000), ("+2", 2_000_000), ("1e-3", 1_000),
     ("-9223372036854.775808", -(1 << 63))],
)
def test_seconds_to_micros_rounds_the_decimal_text(text: str, us: int) -> None:
    assert seconds_to_micros(text) == us


@pytest.mark.parametrize("text", ["nan", "inf", "", "1,5", "0x10", "1e400", "9223372036854.775808", "--1"])
def test_seconds_to_micros_rejects(text: str) -> None:
    assert seconds_to_micros(text) is None


@pytest.mark.parametrize("us", [0, 1, -1, 1_234_568, 2_000_000, (1 << 63) - 1, -(1 << 63)])
def test_micros_round_trip(us: int) -> None:
    assert seconds_to_micros(micros_to_seconds(us)) == us


def test_sample_log_from_the_protocol() -> None:
    text = (
        "\ufeffvehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed\r\n"
        "car-42,-0.00025,0.5,-0.25,0.125,-1.5,22.5,0.0,-1e-7,\r\n"
        "\n"
        "car-42,0.00975,-0.1,0.0,,0.3,22.49,0.1,,\n"
        "car-7,0.0,0.0,1.0,NaN,inf,\n"
    )
    fleet = read_sample_log(io.StringIO(text))
    assert fleet == {
        "car-42": [Sample(-250, 0.5, -0.25, 0.125, -1.5, 22.5), Sample(9_750, -0.1, 0.0, None, 0.3, 22.49)],
        "car-7": [Sample(0, 0.0, 1.0, None, None, None)],
    }


@pytest.mark.parametrize(
    "row, message",
    [("car 1,0,0,0,,,", "line 2: column vehicle_id"), ("c,abc,0,0,,,", ":2: column t"),
     ("c,0,,0,,,", ":2: column steer: empty"), ("c,0,nan,0,,,", ":2: column steer: nan is not finite"),
     ("c,0,0,0,x,,", ":2: column yaw_rate: 'x' is not a number")],
)
def test_sample_log_errors_name_line_and_column(row: str, message: str) -> None:
    with pytest.raises(CsvError, match=message.replace("line 2", ":2")):
        read_sample_log(io.StringIO("vehicle_id,t,steer,ax,yaw_rate,ay,speed\n" + row + "\n"))


def test_missing_and_repeated_columns() -> None:
    with pytest.raises(CsvError, match="missing column\\(s\\) speed"):
        read_sample_log(io.StringIO("vehicle_id,t,steer,ax,yaw_rate,ay\n"))
    with pytest.raises(CsvError, match="column 't' appears twice"):
        read_sample_log(io.StringIO("vehicle_id,t,t,steer,ax,yaw_rate,ay,speed\n"))


def test_estimate_log_round_trip() -> None:
    estimates = [
        Estimate(-250, 0.125, 0.0, 22.5, (0.01, 0.0, 0.0, 0.001, 0.0, 1.0), None, 0, 1),
        Estimate(9_750, 0.1171875, -0.0021, 22.4921875, (2.5e-5, -1.25e-7, 3e-6, 4e-7, -2e-8, 0.0025), 7.25, 3, 672),
    ]
    out = io.StringIO()
    write_estimate_header(out)
    for e in estimates:
        write_estimate(out, "car-42", e)
    assert list(read_estimates(io.StringIO(out.getvalue()))) == [("car-42", e) for e in estimates]
