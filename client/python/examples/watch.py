#!/usr/bin/env python3
"""Watch a fleet's estimates (and events) live from a running sideslip service.

    python client/python/examples/watch.py                   # every vehicle, until Ctrl-C
    python client/python/examples/watch.py --vehicle car-1   # one vehicle
    python client/python/examples/watch.py --events --duration 30

Prints one line per estimate batch: the vehicle, the latest estimate (β and
its standard deviation, yaw rate, speed) and the flags seen in the batch.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

from sideslip import ALL, Client, EstimateBatch, Event, SideslipError


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    parser.add_argument("--prefix", default="sideslip", help="key prefix of the service (default sideslip)")
    parser.add_argument("--vehicle", default=ALL, help="vehicle id to watch (default: every vehicle)")
    parser.add_argument("--events", action="store_true", help="print events (resets, rejections, …) too")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    args = parser.parse_args()

    lock = threading.Lock()

    def on_estimates(vehicle_id: str, batch: EstimateBatch) -> None:
        if not batch.estimates:
            return
        e = batch.estimates[-1]
        flags = sorted({name for est in batch.estimates for name in est.flag_names()})
        with lock:
            print(f"{vehicle_id:<14} t={e.t_us / 1e6:10.3f} s  n={len(batch.estimates):4d}  "
                  f"beta={math.degrees(e.beta):8.4f}±{math.degrees(math.sqrt(max(e.covariance[3], 0.0))):.4f} deg  "
                  f"r={math.degrees(e.yaw_rate):8.3f} deg/s  u={e.speed:7.3f} m/s  {' '.join(flags)}", flush=True)

    def on_event(vehicle_id: str, event: Event) -> None:
        what = event.kind.value + (f"({event.reason.value})" if event.reason else "")
        with lock:
            print(f"{vehicle_id:<14} EVENT {what}: {event.message}", flush=True)

    try:
        with Client(connect=args.connect or ["tcp/127.0.0.1:7447"], prefix=args.prefix) as client:
            for name, status in sorted(client.statuses().items()):
                print(f"instance {name}: {status.version_string}, {status.vehicles} vehicles, "
                      f"up {status.uptime_s:.0f} s", file=sys.stderr)
            client.estimates(args.vehicle, callback=on_estimates)
            if args.events:
                client.events(args.vehicle, callback=on_event)
            print(f"watching {args.vehicle!r} under {args.prefix!r}; Ctrl-C to stop", file=sys.stderr)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while deadline is None or time.monotonic() < deadline:
                time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    except SideslipError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
