"""Gateways for fleets: samples of many vehicles grouped by shard, and their
estimates handed out by vehicle id (docs/PROTOCOL.md, shard keys).

A gateway that forwards thousands of vehicles should not put one
``SampleBatch`` per vehicle on its own key: every vehicle would cost Zenoh
entities on both sides. :class:`FleetPublisher` buffers samples per shard
(``shard_of(vehicle_id, shard_count)``) and puts one ``FleetSampleBatch``
per shard per tick on ``…/v1/shards/{s}/samples``, through at most one
(advanced) publisher per shard; :class:`FleetSubscriber` receives the
``FleetEstimateBatch``es on ``…/v1/shards/{s}/estimates`` and yields
``(vehicle_id, Estimate)`` pairs.

>>> from sideslip import Client, FleetPublisher, FleetSubscriber, Sample   # doctest: +SKIP
>>> with Client(connect=["tcp/127.0.0.1:7447"]) as client:                 # doctest: +SKIP
...     estimates = FleetSubscriber(client, vehicles=["car-1"], timeout=2.0)
...     with FleetPublisher(client, period_ms=10, max_samples=1000) as fleet:
...         fleet.add("car-1", [Sample(t_us=0, steer=0.0, ax=0.0, speed=20.0)])
...         fleet.add("car-2", [Sample(t_us=0, steer=0.0, ax=0.0, speed=15.0)])
...     for vehicle_id, estimate in estimates:
...         print(vehicle_id, estimate.beta)
"""

from __future__ import annotations

import logging
import math
import threading
from typing import TYPE_CHECKING, Any, Callable, Iterable, Optional, Union

import zenoh
import zenoh.ext

from . import codec as wire
from .client import HEARTBEAT_S, MAX_BATCH, Receiver, _all_channels_ok, _clean_channels
from .keys import check_vehicle_id
from .messages import Estimate, Event, FleetEstimateBatch, FleetSampleBatch, Sample, SampleBatch, VehicleSamples
from .shards import DEFAULT_SHARD_COUNT, ShardSet, check_count, shard_of

if TYPE_CHECKING:
    from .client import Client

log = logging.getLogger("sideslip")

DEFAULT_PERIOD_MS = 10.0
"""A fleet publisher's tick: buffered samples go out at least this often."""

DEFAULT_MAX_SAMPLES = 1000
"""Samples in one shard's buffer that make it go out before the tick."""

DEFAULT_FLEET_CACHE = 256
"""Fleet batches each shard's publisher keeps for recovery (2.56 s at a 10 ms tick)."""


class _ShardBuffer:
    """One shard's pending samples, by vehicle in first-seen order."""

    __slots__ = ("by_vehicle", "count")

    def __init__(self) -> None:
        self.by_vehicle: dict[str, list[Sample]] = {}
        self.count = 0

    def take(self, limit: int) -> FleetSampleBatch:
        """Removes and returns at most ``limit`` samples, vehicles in order; a
        vehicle cut at the limit keeps its newer samples for the next batch."""
        out: list[VehicleSamples] = []
        room = limit
        for vehicle_id in list(self.by_vehicle):
            if room == 0:
                break
            pending = self.by_vehicle[vehicle_id]
            if len(pending) <= room:
                out.append(VehicleSamples(vehicle_id, pending))
                del self.by_vehicle[vehicle_id]
                room -= len(pending)
            else:
                out.append(VehicleSamples(vehicle_id, pending[:room]))
                self.by_vehicle[vehicle_id] = pending[room:]
                room = 0
        self.count -= limit - room
        return FleetSampleBatch(out)


class FleetPublisher:
    """Publishes samples of many vehicles as one ``FleetSampleBatch`` per shard per tick.

    :meth:`add` buffers a vehicle's samples in its shard's buffer. A shard's
    buffer goes out as one put on ``…/v1/shards/{s}/samples/{gateway}`` (with
    ``gateway``; ``…/v1/shards/{s}/samples`` without) when it holds
    ``max_samples`` samples, and every shard's buffer goes out every
    ``period_ms`` (a background thread) and on :meth:`flush` and
    :meth:`close`. A batch never holds more than ``max_samples`` samples; a
    vehicle's samples keep their order across batches.

    Each shard used gets one publisher, declared on first use: the Zenoh
    entities grow with the shards, not with the fleet. With a cache
    (``publisher_cache`` > 0, default 256 batches per shard) they are zenoh-ext
    advanced publishers like the client's per-vehicle ones, so that the
    service recovers batches lost in a link cut (docs/PROTOCOL.md §1.1);
    memory: shards used × ``publisher_cache`` × the batch size.

    Args:
        client: the connected :class:`~sideslip.Client` (its session, prefix and codec).
        shard_count: the deployment's number of shards (the service's, default 256).
        period_ms: the tick, milliseconds (> 0).
        max_samples: samples per fleet batch, 1 to 10 000 (the service's batch limit).
        publisher_cache: fleet batches kept per shard for recovery; 0 for plain publishers.
        gateway: the gateway's id (its identity in the fleet file and the access-control
            rules, checked like a vehicle id): put on its own shard keys
            ``…/v1/shards/{s}/samples/{gateway}``, the only ones a deployment with access
            control lets it put on and on which a service given the fleet file takes its
            vehicles (docs/PROTOCOL.md §15). None (default): the plain shard keys.

    Errors in the background thread (e.g. the session closed under it) are
    logged on the ``sideslip`` logger and raised again by the next
    :meth:`add`, :meth:`flush` or :meth:`close`.
    """

    def __init__(
        self,
        client: Client,
        *,
        shard_count: int = DEFAULT_SHARD_COUNT,
        period_ms: float = DEFAULT_PERIOD_MS,
        max_samples: int = DEFAULT_MAX_SAMPLES,
        publisher_cache: int = DEFAULT_FLEET_CACHE,
        gateway: Optional[str] = None,
    ) -> None:
        if not (isinstance(period_ms, (int, float)) and math.isfinite(period_ms) and period_ms > 0):
            raise ValueError(f"period_ms must be a positive number of milliseconds, not {period_ms!r}")
        if type(max_samples) is not int or not 1 <= max_samples <= MAX_BATCH:
            raise ValueError(f"max_samples must be in 1..{MAX_BATCH} (the service's batch limit), not {max_samples!r}")
        if type(publisher_cache) is not int or publisher_cache < 0:
            raise ValueError(f"publisher_cache must be 0 or more, not {publisher_cache!r}")
        if gateway is not None:
            check_vehicle_id(gateway, "gateway id")
        self.gateway = gateway
        self.shard_count = check_count(shard_count)
        self.period_s = float(period_ms) / 1000.0
        self.max_samples = max_samples
        self.publisher_cache = publisher_cache
        self.batches_put = 0
        self.samples_put = 0
        self._client = client
        self._buffers: dict[int, _ShardBuffer] = {}
        self._publishers: dict[int, Union[zenoh.Publisher, zenoh.ext.AdvancedPublisher]] = {}
        self._shards_used: set[int] = set()
        self._encoding = wire.encoding_string(FleetSampleBatch.TYPE_NAME, client.codec)
        self._buffer_lock = threading.Lock()
        self._send_lock = threading.Lock()  # held from taking a batch to its put: batches go out in order
        self._failure: Optional[BaseException] = None
        self._closed = threading.Event()
        self._ticker = threading.Thread(target=self._tick, name="sideslip-fleet-publisher", daemon=True)
        self._ticker.start()
        client._adopt(self)

    # -- public ------------------------------------------------------------

    def add(self, vehicle_id: str, samples: Union[Sample, SampleBatch, Iterable[Sample]]) -> None:
        """Buffers samples of one vehicle (oldest first) in its shard; puts the
        shard's batch at once if it reaches ``max_samples``.

        A non-finite measurement channel is sent as absent. Raises ValueError
        for an invalid vehicle id and TypeError for something not a Sample.
        """
        self._raise_failure()
        if self._closed.is_set():
            raise RuntimeError("this FleetPublisher is closed")
        check_vehicle_id(vehicle_id)
        if isinstance(samples, Sample):
            items: list[Sample] = [samples]
        elif isinstance(samples, SampleBatch):
            items = list(samples.samples)
        else:
            items = list(samples)
        for s in items:
            if not isinstance(s, Sample):
                raise TypeError(f"expected Sample objects, got {type(s).__name__}")
        if not items:
            return
        cleaned = [s if _all_channels_ok(s) else _clean_channels(s) for s in items]
        shard = shard_of(vehicle_id, self.shard_count)
        with self._buffer_lock:
            buffer = self._buffers.get(shard)
            if buffer is None:
                buffer = self._buffers[shard] = _ShardBuffer()
            buffer.by_vehicle.setdefault(vehicle_id, []).extend(cleaned)
            buffer.count += len(cleaned)
            full = buffer.count >= self.max_samples
        if full:
            self._send(shard, only_full=True)

    def flush(self) -> int:
        """Puts every shard's buffered samples now; returns the number of puts."""
        self._raise_failure()
        return self._flush_all()

    def close(self) -> None:
        """Flushes what is buffered, stops the tick and undeclares the shard publishers."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._ticker.join()
        try:
            self._flush_all()
        finally:
            for pub in self._publishers.values():
                try:
                    pub.undeclare()  # type: ignore[no-untyped-call]
                except zenoh.ZError as exc:
                    log.debug("undeclaring a fleet publisher: %s", exc)
            self._publishers.clear()
        self._raise_failure()

    @property
    def pending(self) -> int:
        """Samples buffered and not yet put."""
        with self._buffer_lock:
            return sum(b.count for b in self._buffers.values())

    @property
    def shards_used(self) -> list[int]:
        """The shards this publisher has declared a publisher for (so far, also after :meth:`close`)."""
        return sorted(self._shards_used)

    def __enter__(self) -> FleetPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------

    def _tick(self) -> None:
        while not self._closed.wait(self.period_s):
            try:
                self._flush_all()
            except Exception as exc:  # keep ticking; the caller sees it on its next call
                log.exception("the fleet publisher's tick failed")
                self._failure = exc

    def _flush_all(self) -> int:
        with self._buffer_lock:
            shards = [s for s, b in self._buffers.items() if b.count]
        return sum(self._send(s, only_full=False) for s in shards)

    def _send(self, shard: int, only_full: bool) -> int:
        """Puts the shard's buffer as batches of at most ``max_samples``
        (only full ones if ``only_full``); returns the number of puts."""
        puts = 0
        with self._send_lock:
            while True:
                with self._buffer_lock:
                    buffer = self._buffers.get(shard)
                    if buffer is None or buffer.count == 0 or (only_full and buffer.count < self.max_samples):
                        return puts
                    batch = buffer.take(self.max_samples)
                payload, _ = wire.encode(batch, self._client.codec)
                self._publisher(shard).put(payload, encoding=self._encoding)
                self.batches_put += 1
                self.samples_put += batch.batch_len
                puts += 1

    def _publisher(self, shard: int) -> Union[zenoh.Publisher, zenoh.ext.AdvancedPublisher]:
        pub = self._publishers.get(shard)
        if pub is None:
            key = self._client.keys.shard_samples(shard, self.gateway)
            encoding = zenoh.Encoding(self._encoding)
            session = self._client.session
            if self.publisher_cache > 0:
                pub = zenoh.ext.declare_advanced_publisher(
                    session,
                    key,
                    encoding=encoding,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    cache=zenoh.ext.CacheConfig(self.publisher_cache),
                    sample_miss_detection=zenoh.ext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S),
                )
            else:
                pub = session.declare_publisher(key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[shard] = pub
            self._shards_used.add(shard)
        return pub

    def _raise_failure(self) -> None:
        failure, self._failure = self._failure, None
        if failure is not None:
            raise failure


class FleetSubscriber(Receiver[tuple[str, Estimate]]):
    """Receives ``FleetEstimateBatch``es and hands out ``(vehicle_id, Estimate)``
    pairs, each vehicle's in order (iterate, or pass ``callback(vehicle_id,
    estimate)``; see :class:`~sideslip.client.Receiver` for ``timeout``,
    ``limit`` and :meth:`close`).

    What it subscribes to: ``shards`` if given (a :class:`ShardSet`, shard
    numbers, or text like ``"0-127"``); else, if ``vehicles`` is given, only
    the shards those vehicles hash to; else every shard
    (``…/v1/shards/*/estimates``, one subscriber). ``vehicles`` also filters:
    only their estimates are handed out.

    Args:
        client: the connected :class:`~sideslip.Client`.
        shards: which shards to follow (default: see above).
        vehicles: vehicle ids to keep (default: all).
        shard_count: the deployment's number of shards (default 256).
    """

    def __init__(
        self,
        client: Client,
        *,
        shards: Union[ShardSet, Iterable[int], str, None] = None,
        vehicles: Optional[Iterable[str]] = None,
        shard_count: int = DEFAULT_SHARD_COUNT,
        callback: Optional[Callable[[str, Estimate], Any]] = None,
        timeout: Optional[float] = None,
        limit: Optional[int] = None,
        queue_size: int = 65_536,
    ) -> None:
        super().__init__(callback, timeout, limit, queue_size)
        check_count(shard_count)
        self.vehicles: Optional[frozenset[str]] = (
            None if vehicles is None else frozenset(check_vehicle_id(v) for v in vehicles)
        )
        if isinstance(shards, str):
            chosen: Optional[ShardSet] = ShardSet.parse(shards, shard_count)
        elif isinstance(shards, ShardSet):
            chosen = shards
        elif shards is not None:
            chosen = ShardSet(shards, shard_count)
        elif self.vehicles is not None:
            chosen = ShardSet((shard_of(v, shard_count) for v in self.vehicles), shard_count)
        else:
            chosen = None
        if chosen is None or chosen.is_all():
            self.keys = [client.keys.shard("*", "estimates")]
        else:
            self.keys = [client.keys.shard(s, "estimates") for s in chosen]
        for key in self.keys:
            self._declare(client.session, key, self._on_sample)
        client._adopt(self)
        client.sync()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        batch = self._decode(sample, FleetEstimateBatch)
        if batch is None:
            return
        key = str(sample.key_expr)
        wanted = self.vehicles
        for entry in batch.vehicles:
            if wanted is not None and entry.vehicle_id not in wanted:
                continue
            for estimate in entry.estimates:
                self._deliver((entry.vehicle_id, estimate), key)


class FleetEvents(Receiver[tuple[str, Event]]):
    """The events of vehicles that came in on shard keys
    (``…/v1/shards/*/events``, ordinary ``Event`` messages naming their vehicle):
    iterate for ``(vehicle_id, Event)`` or pass ``callback(vehicle_id,
    event)``; ``vehicles`` keeps only those vehicles' events. See
    :class:`~sideslip.client.Receiver` for ``timeout``, ``limit`` and
    :meth:`close`.
    """

    def __init__(
        self,
        client: Client,
        *,
        vehicles: Optional[Iterable[str]] = None,
        callback: Optional[Callable[[str, Event], Any]] = None,
        timeout: Optional[float] = None,
        limit: Optional[int] = None,
        queue_size: int = 4096,
    ) -> None:
        super().__init__(callback, timeout, limit, queue_size)
        self.vehicles: Optional[frozenset[str]] = (
            None if vehicles is None else frozenset(check_vehicle_id(v) for v in vehicles)
        )
        self.key = client.keys.shard("*", "events")
        self._declare(client.session, self.key, self._on_sample)
        client._adopt(self)
        client.sync()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        event = self._decode(sample, Event)
        if event is None or (self.vehicles is not None and event.vehicle_id not in self.vehicles):
            return
        self._deliver((event.vehicle_id, event), str(sample.key_expr))
