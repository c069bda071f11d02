#!/usr/bin/env python3
"""Replay a sample log (CSV, SPEC §7) to a running sideslip service and print
the estimates it sends back.

    python client/python/examples/replay.py log.csv                    # as fast as possible
    python client/python/examples/replay.py log.csv --speedup 1        # in real time
    python client/python/examples/replay.py log.csv --output est.csv   # estimate log (CSV)

Make a log with ``sideslip simulate --vehicles 3 --out log.csv`` and start
the service with ``sideslip serve`` first.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from sideslip import Client, SideslipError
from sideslip.csvlog import CsvError, read_sample_log, write_estimate, write_estimate_header


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("log", help="sample log CSV (vehicle_id,t,steer,ax,yaw_rate,ay,speed)")
    parser.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    parser.add_argument("--prefix", default="sideslip", help="key prefix of the service (default sideslip)")
    parser.add_argument("--codec", choices=["postcard", "json"], default="postcard")
    parser.add_argument("--batch-size", type=int, default=100, help="samples per batch (default 100)")
    parser.add_argument("--speedup", type=float, help="pace by the log's clock, this many times real time")
    parser.add_argument("--output", help="write the estimates to this CSV instead of printing them")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the last estimates")
    args = parser.parse_args()

    try:
        fleet = read_sample_log(args.log)
    except (OSError, CsvError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    total = sum(len(s) for s in fleet.values())
    print(f"{args.log}: {len(fleet)} vehicles, {total} samples", file=sys.stderr)

    # Every vehicle's batches, merged in the order of their last sample's time.
    batches = sorted(
        ((samples[i : i + args.batch_size], vid) for vid, samples in fleet.items()
         for i in range(0, len(samples), args.batch_size)),
        key=lambda item: item[0][-1].t_us,
    )
    out = open(args.output, "w") if args.output else sys.stdout
    try:
        with Client(connect=args.connect or ["tcp/127.0.0.1:7447"], prefix=args.prefix, codec=args.codec) as client:
            client.wait_for_service()
            if args.output:
                write_estimate_header(out)
            else:
                print(f"{'vehicle':<12} {'t [s]':>10} {'beta [deg]':>11} {'r [deg/s]':>10} {'u [m/s]':>8} "
                      f"{'sd beta':>8}  flags")
            received = 0
            subscription = client.estimates(timeout=args.timeout)
            start = time.monotonic()
            t0 = batches[0][0][0].t_us if batches else 0
            for samples, vid in batches:
                if args.speedup:
                    due = start + (samples[-1].t_us - t0) / 1e6 / args.speedup
                    time.sleep(max(0.0, due - time.monotonic()))
                client.publish(vid, samples, batch_size=args.batch_size)
            for vid, batch in subscription:
                for e in batch.estimates:
                    if args.output:
                        write_estimate(out, vid, e)
                    else:
                        print(f"{vid:<12} {e.t_us / 1e6:>10.3f} {math.degrees(e.beta):>11.4f} "
                              f"{math.degrees(e.yaw_rate):>10.3f} {e.speed:>8.3f} "
                              f"{math.degrees(math.sqrt(max(e.covariance[3], 0.0))):>8.4f}  "
                              f"{'|'.join(e.flag_names())}")
                received += len(batch.estimates)
                if received >= total:
                    break
            elapsed = time.monotonic() - start
            print(f"{received} estimates for {total} samples in {elapsed:.2f} s"
                  + ("" if received == total else " (the rest were rejected or did not arrive; see the events)"),
                  file=sys.stderr)
            for name, status in client.statuses().items():
                if status.counters:
                    counts = ", ".join(f"{r.value} {n}" for r, n in status.counters.items())
                    print(f"instance {name} rejected: {counts}", file=sys.stderr)
    except SideslipError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        if args.output:
            out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
