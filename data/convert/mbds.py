#!/usr/bin/env python3
"""Convert the race-track log of MBDS/sideslip-angle-vehicle-estimation to a
sideslip sample log (CSV with truth columns, docs/PROTOCOL.md and
proto/src/csvlog.rs).

Run (Python 3.11, standard library only):

    git clone https://github.com/MBDS/sideslip-angle-vehicle-estimation mbds
    python3 data/convert/mbds.py --source mbds --out data/race-track/250lm.csv.gz

`--source` is a checkout (work tree) of that repository, or a bare git
directory of it (then the files are read with `git show`, at `--commit`,
default HEAD). An output name ending in `.gz` is written gzip-compressed with
a fixed header (mtime 0), so the same input gives the same bytes.

The log `datasets/20140222_01_01_03_250lm` holds one text file per channel,
55,001 samples at 100 Hz. What goes where:

    t        <- t.txt                    s
    steer    <- delta.txt                road-wheel angle, rad (steering_ratio 1)
    ax       <- axCG.txt                 m/s²
    yaw_rate <- yawRate.txt              rad/s (yawRateFilt.txt is deg/s: unused)
    ay       <- ayCG.txt                 m/s²
    speed    <- vx.txt                   m/s: the INS longitudinal speed; the
                                         log has no wheel speeds
    true_yaw_rate <- yawRate.txt         the INS gyro is the only yaw reference
    true_beta     <- beta_true.txt       rad (= atan2(vy, vx))
    true_speed    <- vx.txt              the same INS speed as `speed`

`vy.txt` and `beta_true.txt` are truth: neither is written to an input
column. `delta` keeps its one-sample spikes as recorded (see
data/race-track/README.md); the estimator has to cope with them.
"""

import argparse
import gzip
import io
import os
import subprocess
import sys

LOG = "datasets/20140222_01_01_03_250lm"
VEHICLE_ID = "20140222_01_01_03_250lm"

# Output column <- source file (without .txt), in output order.
COLUMNS = [
    ("t", "t"),
    ("steer", "delta"),
    ("ax", "axCG"),
    ("yaw_rate", "yawRate"),
    ("ay", "ayCG"),
    ("speed", "vx"),
    ("true_yaw_rate", "yawRate"),
    ("true_beta", "beta_true"),
    ("true_speed", "vx"),
]


def read_channel(source: str, commit: str, name: str) -> list[float]:
    """One channel's values, from a work tree or a bare git directory."""
    path = f"{LOG}/{name}.txt"
    work_tree_file = os.path.join(source, path)
    if os.path.isfile(work_tree_file):
        with open(work_tree_file, encoding="ascii") as f:
            text = f.read()
    else:
        try:
            text = subprocess.run(
                ["git", "--git-dir", source, "show", f"{commit}:{path}"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError) as e:
            sys.exit(f"cannot read {path} from {source} (not a checkout, nor a git directory with {commit}): {e}")
    return [float(line) for line in text.split()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", required=True, help="checkout or bare git directory of MBDS/sideslip-angle-vehicle-estimation")
    parser.add_argument("--commit", default="HEAD", help="commit to read from a bare git directory (default HEAD)")
    parser.add_argument("--out", required=True, help="output CSV (.csv or .csv.gz)")
    args = parser.parse_args()

    channels = {name: read_channel(args.source, args.commit, name) for _, name in COLUMNS}
    lengths = {len(v) for v in channels.values()}
    if len(lengths) != 1:
        sys.exit(f"channels differ in length: { {k: len(v) for k, v in channels.items()} }")

    text = io.StringIO()
    text.write("vehicle_id," + ",".join(col for col, _ in COLUMNS) + "\n")
    for row in zip(*(channels[name] for _, name in COLUMNS)):
        # repr() is the shortest text that parses back to the same double.
        text.write(VEHICLE_ID + "," + ",".join(repr(v) for v in row) + "\n")
    data = text.getvalue().encode("ascii")

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if args.out.endswith(".gz"):
        with open(args.out, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=9) as gz:
            gz.write(data)
    else:
        with open(args.out, "wb") as f:
            f.write(data)
    print(f"{args.out}: {lengths.pop()} samples of {VEHICLE_ID}", file=sys.stderr)


if __name__ == "__main__":
    main()
