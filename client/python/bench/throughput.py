#!/usr/bin/env python3
"""Throughput of the Python client: how many samples per second a publisher
sustains (encode + put, batches of --batch-size), and how fast EstimateBatch
payloads decode.

    sideslip serve &                                   # the service, on tcp/127.0.0.1:7447
    python client/python/bench/throughput.py           # publish to it, then the codec figures
    python client/python/bench/throughput.py --e2e     # also wait for every estimate back
    python client/python/bench/throughput.py --standin # no service: a Zenoh router subprocess
                                                       # with a counting subscriber instead

Every figure is measured here and now; nothing is assumed. Run on an idle
machine and say how many cores it has when quoting the numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import subprocess
import sys
import time
from typing import Callable

from sideslip import Client, Estimate, EstimateBatch, Sample, SampleBatch, codec


def make_samples(n: int, seed: int) -> list[Sample]:
    """A plausible drive at 100 Hz with all channels present."""
    rng = random.Random(seed)
    return [
        Sample(i * 10_000, 0.05 * math.sin(i / 50), rng.gauss(0, 0.1), rng.gauss(0, 0.01), rng.gauss(0, 0.3),
               20.0 + rng.gauss(0, 0.05))
        for i in range(n)
    ]


def make_estimates(n: int, seed: int) -> EstimateBatch:
    """An EstimateBatch of n estimates with every field populated (nis present, non-trivial flags)."""
    rng = random.Random(seed)
    return EstimateBatch([
        Estimate(i * 10_000, rng.gauss(0, 0.1), rng.gauss(0, 0.01), 20.0 + rng.random(),
                 tuple(rng.random() * 1e-3 for _ in range(6)), rng.random() * 3, 3, 672)  # type: ignore[arg-type]
        for i in range(n)
    ])


def rate(fn: Callable[[], int], min_seconds: float) -> tuple[float, float, int]:
    """Calls fn (which returns items done) repeatedly for at least min_seconds; returns
    (items/s, seconds, items)."""
    done = 0
    start = time.perf_counter()
    while True:
        done += fn()
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return done / elapsed, elapsed, done


def standin_router(port: int) -> None:
    """Subprocess: a Zenoh router with a subscriber on every samples key that counts bytes."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        received = [0]
        subscriber = session.declare_subscriber(
            "sideslip/v1/vehicles/*/samples", lambda s: received.__setitem__(0, received[0] + 1)
        )
        token = session.liveliness().declare_token("sideslip/v1/service/standin")
        print("ready", flush=True)
        sys.stdin.read()  # until the parent closes our stdin
        print(received[0], flush=True)
        token.undeclare()
        subscriber.undeclare()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447")
    parser.add_argument("--samples", type=int, default=200_000, help="samples to publish (default 200000)")
    parser.add_argument("--vehicles", type=int, default=4, help="vehicles the samples are spread over")
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--codec", choices=["postcard", "json"], default="postcard")
    parser.add_argument("--e2e", action="store_true", help="also wait for every estimate and time the round trip")
    parser.add_argument("--standin", action="store_true", help="publish to a Zenoh router subprocess, not the service")
    parser.add_argument("--seconds", type=float, default=2.0, help="minimum duration of each codec measurement")
    parser.add_argument("--_router", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._router:
        standin_router(args._router)
        return 0

    print(f"python {sys.version.split()[0]}, {os.cpu_count()} logical cores, codec {args.codec}, "
          f"batch size {args.batch_size}")

    # -- codec only (no network) -------------------------------------------
    batch = SampleBatch(make_samples(args.batch_size, 1))
    per_s, secs, n = rate(lambda: (codec.encode(batch, args.codec), args.batch_size)[1], args.seconds)
    print(f"encode SampleBatch({args.batch_size}):   {per_s:12,.0f} samples/s   ({n} samples in {secs:.2f} s)")
    est = make_estimates(100, 2)
    data, enc = codec.encode(est, args.codec)
    assert codec.decode(EstimateBatch, data, enc) == est
    per_s, secs, n = rate(lambda: len(codec.decode(EstimateBatch, data, enc).estimates), args.seconds)
    print(f"decode EstimateBatch(100): {per_s:12,.0f} estimates/s ({per_s / 100:,.0f} batches/s; "
          f"{len(data)} bytes each; {n} estimates in {secs:.2f} s)")

    # -- publishing ------------------------------------------------------------
    router = None
    connect = args.connect
    if args.standin:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        router = subprocess.Popen([sys.executable, __file__, "--_router", str(port)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True)
        assert router.stdout is not None and router.stdout.readline().strip() == "ready"
        connect = f"tcp/127.0.0.1:{port}"
    per_vehicle = args.samples // args.vehicles
    fleet = {f"bench-{k:04d}": make_samples(per_vehicle, 10 + k) for k in range(args.vehicles)}
    total = per_vehicle * args.vehicles
    try:
        with Client(connect=connect, codec=args.codec, timeout=10.0) as client:
            target = "a Zenoh router stand-in (Python subscriber)" if args.standin else \
                f"sideslip instance(s) {', '.join(client.wait_for_service())}"
            subscription = client.estimates(timeout=30.0) if args.e2e and not args.standin else None
            for vid in fleet:  # declare the publishers outside the timed part
                client._publisher(vid)
            start = time.perf_counter()
            batches = 0
            for i in range(0, per_vehicle, args.batch_size):  # round robin over the vehicles
                for vid, samples in fleet.items():
                    batches += client.publish(vid, samples[i : i + args.batch_size], batch_size=args.batch_size)
            published = time.perf_counter() - start
            print(f"publish to {target}: {total / published:12,.0f} samples/s   "
                  f"({batches} batches, {total} samples in {published:.2f} s)")
            if subscription is not None:
                received = 0
                for _, est_batch in subscription:
                    received += len(est_batch.estimates)
                    if received >= total:
                        break
                round_trip = time.perf_counter() - start
                print(f"estimates back: {received} of {total} in {round_trip:.2f} s "
                      f"= {received / round_trip:,.0f} estimates/s end to end")
    finally:
        if router is not None:
            out, _ = router.communicate("", timeout=30)
            print(f"stand-in router received {out.strip()} batches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
