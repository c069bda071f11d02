#!/usr/bin/env python3
"""Convert the 31 Stanford ME227 logs (VW GTI, 2021-05-15) of
rbalexan/vehicle-state-estimation to sideslip sample logs (CSV with truth
columns, docs/PROTOCOL.md and proto/src/csvlog.rs), one file per log.

That repository has no licence: the converted data must not be committed.
See data/me227/README.md for the whole recipe. In short (Python 3.11 with
numpy and scipy, e.g. in a venv):

    git clone https://github.com/rbalexan/vehicle-state-estimation me227
    git -C me227 checkout 89e3d743
    python3 -m venv venv && venv/bin/pip install numpy scipy
    venv/bin/python data/convert/me227.py --source me227 --out-dir me227-csv

`--source` is a checkout (work tree) of that repository, or a bare git
directory of it (then the .mat files are read with `git show` at
`--commit`, default 89e3d743). `--check-alignment` also prints, per log, the
time offsets between the OxTS and CAN channels that cross-correlation finds.

What goes where (vehicle_id = the log's file name without `.mat`):

    t        <- t_10ms                        s, the logger's clock
    steer    <- vehicleData.roadWheelAngle_rad CAN road-wheel angle (steering_ratio 1)
    ax       <- OxTSData.axCG_mps2
    yaw_rate <- OxTSData.yawRate_radps
    ay       <- OxTSData.ayCG_mps2
    speed    <- mean of vehicleData.LRwheelSpeed_mps and RRwheelSpeed_mps:
                the rear axle. The GTI is front-wheel driven: the rear wheels
                roll free, without traction slip, and their mean is the
                longitudinal speed of the rear axle's centre, which is u. It
                is 2x closer to the OxTS vx than the mean of all four wheels
                (0.08-0.11 vs 0.17-0.19 m/s RMS above 5 m/s, 29 logs).
    true_yaw_rate <- OxTSData.yawRate_radps   the same gyro: the only reference
    true_beta     <- OxTSData.sideSlip_rad    (= atan2(vy, vx))
    true_speed    <- OxTSData.vxCG_mps

No channel is shifted in time: the measured OxTS-CAN offsets are below one
sample (data/me227/README.md).
"""

import argparse
import io
import os
import subprocess
import sys

import numpy as np
import scipy.io

DATA_DIR = "Data/MATLAB Data"
DEFAULT_COMMIT = "89e3d743"
HEADER = "vehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed\n"


def list_logs(source: str, commit: str) -> list[tuple[str, bytes]]:
    """(log name, .mat bytes) of every log, from a work tree or a bare git directory."""
    folder = os.path.join(source, DATA_DIR)
    if os.path.isdir(folder):
        names = sorted(n for n in os.listdir(folder) if n.endswith(".mat"))
        logs = []
        for n in names:
            with open(os.path.join(folder, n), "rb") as f:
                logs.append((n[: -len(".mat")], f.read()))
        return logs
    git = ["git", "--git-dir", source]
    try:
        listing = subprocess.run(
            git + ["ls-tree", "--name-only", f"{commit}:{DATA_DIR}"], check=True, capture_output=True, text=True
        ).stdout.split("\n")
        names = sorted(n for n in listing if n.endswith(".mat"))
        return [
            (n[: -len(".mat")], subprocess.run(git + ["show", f"{commit}:{DATA_DIR}/{n}"], check=True, capture_output=True).stdout)
            for n in names
        ]
    except (OSError, subprocess.CalledProcessError) as e:
        sys.exit(f"cannot read {DATA_DIR} from {source} (not a checkout, nor a git directory with {commit}): {e}")


def channels(mat: bytes) -> dict[str, np.ndarray]:
    """The output columns (without vehicle_id) of one log."""
    m = scipy.io.loadmat(io.BytesIO(mat), squeeze_me=True, struct_as_record=False)
    oxts, can = m["OxTSData"], m["vehicleData"]
    rear_axle = 0.5 * (can.LRwheelSpeed_mps + can.RRwheelSpeed_mps)
    return {
        "t": m["t_10ms"],
        "steer": can.roadWheelAngle_rad,
        "ax": oxts.axCG_mps2,
        "yaw_rate": oxts.yawRate_radps,
        "ay": oxts.ayCG_mps2,
        "speed": rear_axle,
        "true_yaw_rate": oxts.yawRate_radps,
        "true_beta": oxts.sideSlip_rad,
        "true_speed": oxts.vxCG_mps,
        # For --check-alignment only.
        "_yaw_rate_wheels": can.RRwheelSpeed_mps - can.LRwheelSpeed_mps,
    }


def best_lag(reference: np.ndarray, other: np.ndarray, max_lag: int = 25) -> tuple[float, float]:
    """(lag, correlation): `other[k + lag] ≈ reference[k]`, lag in samples
    (sub-sample by a parabola through the peak); positive = `other` late."""
    a = (reference - reference.mean()) / reference.std()
    b = (other - other.mean()) / other.std()
    corr = []
    for lag in range(-max_lag, max_lag + 1):
        x, y = (a[: len(a) - lag], b[lag:]) if lag >= 0 else (a[-lag:], b[: len(b) + lag])
        corr.append(float(np.mean(x * y)))
    i = int(np.argmax(corr))
    offset = 0.0
    if 0 < i < len(corr) - 1:
        y0, y1, y2 = corr[i - 1], corr[i], corr[i + 1]
        offset = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return i - max_lag + offset, corr[i]


def alignment(c: dict[str, np.ndarray]) -> str:
    """OxTS-CAN offsets above 5 m/s: speed changes (OxTS vx vs the rear
    axle's wheel speed) and yaw rate (gyro vs rear wheel-speed difference)."""
    fast = c["true_speed"] > 5.0
    if fast.sum() < 200:
        return "fewer than 200 samples above 5 m/s"
    smooth = lambda x: np.convolve(x, np.ones(5) / 5, mode="same")
    speed_lag, speed_corr = best_lag(np.diff(smooth(c["true_speed"])), np.diff(smooth(c["speed"])))
    yaw_lag, yaw_corr = best_lag(c["yaw_rate"], c["_yaw_rate_wheels"])
    return f"CAN wheel speed vs OxTS vx: {speed_lag:+.2f} samples (corr {speed_corr:.2f}); CAN wheel-speed yaw rate vs OxTS gyro: {yaw_lag:+.2f} (corr {yaw_corr:.2f})"


def write_csv(path: str, vehicle_id: str, c: dict[str, np.ndarray]) -> None:
    columns = [c[name] for name in HEADER.strip().split(",")[1:]]
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(HEADER)
        for row in zip(*columns):
            # repr() is the shortest text that parses back to the same double.
            f.write(vehicle_id + "," + ",".join(repr(float(v)) for v in row) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", required=True, help="checkout or bare git directory of rbalexan/vehicle-state-estimation")
    parser.add_argument("--commit", default=DEFAULT_COMMIT, help=f"commit to read from a bare git directory (default {DEFAULT_COMMIT})")
    parser.add_argument("--out-dir", required=True, help="directory for the <log>.csv files (outside the repository)")
    parser.add_argument("--check-alignment", action="store_true", help="print the OxTS-CAN time offsets of each log")
    args = parser.parse_args()

    os.makedirs(args.out_dir, exist_ok=True)
    logs = list_logs(args.source, args.commit)
    if len(logs) != 31:
        print(f"warning: expected 31 logs, found {len(logs)}", file=sys.stderr)
    for name, mat in logs:
        c = channels(mat)
        lengths = {len(v) for v in c.values()}
        if len(lengths) != 1:
            sys.exit(f"{name}: channels differ in length")
        if not np.all(np.diff(c["t"]) > 0):
            sys.exit(f"{name}: t_10ms is not increasing")
        write_csv(os.path.join(args.out_dir, name + ".csv"), name, c)
        line = f"{name}: {lengths.pop()} samples, {int((c['true_speed'] > 5.0).sum())} above 5 m/s"
        if args.check_alignment:
            line += "; " + alignment(c)
        print(line, file=sys.stderr)


if __name__ == "__main__":
    main()
