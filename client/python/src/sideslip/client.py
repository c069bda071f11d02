"""The sideslip client: publish samples, follow estimates and events, query
state, configuration and status over Zenoh (docs/PROTOCOL.md).

>>> from sideslip import Client, Sample                    # doctest: +SKIP
>>> with Client(connect=["tcp/127.0.0.1:7447"]) as client:  # doctest: +SKIP
...     client.publish("car-1", [Sample(t_us=0, steer=0.0, ax=0.0, speed=20.0)])
...     for vehicle_id, batch in client.estimates("car-1", timeout=2.0, limit=1):
...         print(vehicle_id, batch.estimates[0].beta)

Every session this client opens disables multicast scouting and connects
only to the endpoints given (mode ``client`` by default).

Samples go out through zenoh-ext advanced publishers (sequence numbers, a
cache of ``publisher_cache`` batches per vehicle, a sporadic heartbeat) and
estimates come in through advanced subscribers with recovery, so that a
link cut or a router restart loses nothing the caches still hold
(docs/PROTOCOL.md §1.1).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
from typing import Any, Callable, Generic, Iterable, Iterator, Mapping, Optional, Sequence, TypeVar, Union

import zenoh
import zenoh.ext

from . import codec as wire
from .codec import Codec, check_codec
from .config import VehicleConfig
from .errors import DecodeError, NoReply, ServiceError, SideslipError
from .keys import ALL, Keys, check_vehicle_id
from .messages import ErrorReply, EstimateBatch, Event, Sample, SampleBatch, ServiceStatus, ShardMap, VehicleState
from .security import check_tls_files, zenoh_settings

log = logging.getLogger("sideslip")

T = TypeVar("T")
R = TypeVar("R")
I = TypeVar("I", bound=tuple)  # type: ignore[type-arg]
Rcv = TypeVar("Rcv", bound="Receiver[Any]")

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)
"""Where the service listens by default."""

MAX_BATCH = 10_000
"""The service's default maximum number of samples in one batch."""

DEFAULT_PUBLISHER_CACHE = 1024
"""Sample batches each vehicle's publisher keeps for recovery (docs/PROTOCOL.md §1.1)."""

HEARTBEAT_S = 1.0
"""Period of the publishers' sporadic heartbeat (their last sequence number, when it changed)."""


class ConnectError(SideslipError, ConnectionError):
    """The Zenoh session could not be opened (nothing listening on the endpoints)."""


def _finite_or_none(value: Optional[float]) -> Optional[float]:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _as_t_us(value: Any, index: int) -> int:
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    try:  # numpy integers and the like
        as_int = int(value)
    except (TypeError, ValueError):
        as_int = None
    if as_int is not None and as_int == value:
        return as_int
    raise ValueError(f"t_us[{index}] = {value!r} is not a whole number of microseconds")


class Receiver(Generic[I]):
    """What every subscription shares: subscribers on one or more keys (with
    recovery where the stream is sequenced), a lossless queue for iteration (or a callback), and
    ``timeout``/``limit``/:meth:`close`.

    Iterate over it to receive items; iteration ends when nothing arrived
    for ``timeout`` seconds (None: wait forever), after ``limit`` items, or
    when :meth:`close` is called (from any thread). With a callback, items go
    to the callback instead (on a Zenoh thread) and iterating is an error.

    Payloads that cannot be decoded are skipped, logged on the ``sideslip``
    logger and counted in :attr:`undecodable`. Messages lost on the way are
    recovered from the publisher's cache, in order; those that could not be
    are counted in :attr:`missed`.
    """

    def __init__(
        self,
        callback: Optional[Callable[..., Any]],
        timeout: Optional[float],
        limit: Optional[int],
        queue_size: int,
    ) -> None:
        self.undecodable = 0
        self.missed = 0
        self._callback = callback
        self._timeout = timeout
        self._remaining = limit
        self._closed = threading.Event()
        self._queue: queue.Queue[I] = queue.Queue(maxsize=queue_size)
        self._subscribers: list[Any] = []

    def _declare(
        self,
        session: zenoh.Session,
        key: str,
        on_sample: Callable[[zenoh.Sample], None],
        sequenced: bool = False,
    ) -> None:
        """Subscribes to ``key``: with recovery for a ``sequenced`` stream (the
        service's per-vehicle estimates), else a plain subscriber. An advanced
        subscriber orders unsequenced samples by their router timestamps and
        drops any older than the last one delivered from the same router,
        which events and fleet batches sent by different service workers
        often are."""
        if not sequenced:
            self._subscribers.append((session.declare_subscriber(key, on_sample), None))
            return
        subscriber = zenoh.ext.declare_advanced_subscriber(
            session, key, on_sample, recovery=zenoh.ext.RecoveryConfig(heartbeat=True)
        )
        listener = subscriber.sample_miss_listener(lambda miss: self._on_miss(key, miss))
        self._subscribers.append((subscriber, listener))

    def _on_miss(self, key: str, miss: zenoh.ext.Miss) -> None:
        self.missed += miss.nb
        log.warning("%d message(s) on %s lost and not recoverable", miss.nb, key)

    def _decode(self, sample: zenoh.Sample, message_type: type[T]) -> Optional[T]:
        """The sample's message, or None (counted, logged) if it cannot be decoded; None once closed."""
        if self._closed.is_set():
            return None
        try:
            return wire.decode(message_type, sample.payload.to_bytes(), str(sample.encoding))
        except DecodeError as exc:
            self.undecodable += 1
            log.warning("skipping an undecodable message on %s: %s", sample.key_expr, exc)
            return None

    def _deliver(self, item: I, key: str) -> None:
        """Hands ``item`` to the callback or, losslessly, to the queue (waiting for the reader)."""
        if self._callback is not None:
            try:
                self._callback(*item)  # type: ignore[misc]
            except Exception:  # a failing callback must not kill Zenoh's thread
                log.exception("the subscription callback raised on %s", key)
            return
        while not self._closed.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def recv(self, timeout: Optional[float] = None) -> Optional[I]:
        """The next item, or None after ``timeout`` seconds or when closed."""
        if self._callback is not None:
            raise TypeError("this subscription delivers to its callback; it cannot be read")
        deadline_step = 0.1
        waited = 0.0
        while not self._closed.is_set():
            step = deadline_step if timeout is None else min(deadline_step, max(timeout - waited, 0.0))
            try:
                return self._queue.get(timeout=step) if step > 0 else self._queue.get_nowait()
            except queue.Empty:
                waited += step
                if timeout is not None and waited >= timeout:
                    return None
        try:  # closed: hand out what had already arrived
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def __iter__(self) -> Iterator[I]:
        return self

    def __next__(self) -> I:
        if self._remaining is not None and self._remaining <= 0:
            raise StopIteration
        item = self.recv(self._timeout)
        if item is None:
            raise StopIteration
        if self._remaining is not None:
            self._remaining -= 1
        return item

    def close(self) -> None:
        """Undeclares the subscribers; a blocked iteration ends."""
        if not self._closed.is_set():
            self._closed.set()
            for subscriber, _listener in self._subscribers:
                try:
                    subscriber.undeclare()
                except zenoh.ZError as exc:  # the session may already be closed
                    log.debug("undeclaring a subscriber: %s", exc)

    def __enter__(self: Rcv) -> Rcv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Subscription(Receiver[tuple[str, T]]):
    """A live subscription to one vehicle's (or every vehicle's) estimates or
    events: iterate for ``(vehicle_id, message)`` pairs or pass a
    ``callback(vehicle_id, message)``; see :class:`Receiver`. For estimates
    it is an advanced subscriber: estimate batches lost on the way are
    recovered from the service's cache, in order.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_type: type[T],
        keys: Keys,
        callback: Optional[Callable[[str, T], Any]],
        timeout: Optional[float],
        limit: Optional[int],
        queue_size: int,
    ) -> None:
        super().__init__(callback, timeout, limit, queue_size)
        self.key = key
        self._type = message_type
        self._keys = keys
        self._declare(session, key, self._on_sample, sequenced=message_type is EstimateBatch)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, self._type)
        if msg is None:
            return
        key = str(sample.key_expr)
        self._deliver((self._keys.vehicle_of(key) or key, msg), key)


ConfigLike = Union[VehicleConfig, Mapping[str, Any]]
"""A config as a :class:`VehicleConfig` or its JSON form as a dict."""


class Client:
    """A connection to one or more sideslip services.

    Args:
        connect: Zenoh endpoints to connect to (a router or the service).
        prefix: the key prefix the service uses (``--prefix``).
        codec: ``"postcard"`` (default) or ``"json"`` for samples, config
            payloads and the replies asked for.
        timeout: seconds to wait for query replies.
        mode: Zenoh session mode, ``"client"`` (default) or ``"peer"``.
        batch_size: samples per ``SampleBatch`` when publishing lists or
            columns (the service accepts at most 10 000).
        tls_root_ca: for ``tls/`` endpoints, the CA certificate (PEM) that
            signed the service's certificate (default: the Web PKI roots).
        tls_certificate, tls_private_key: this client's certificate and key
            (PEM), for a service with mTLS; always presented when given.
        tls_verify_name: check that the service's certificate names the
            host connected to (default True; turn off only for tests).
        user, password: the credentials for a service with a users file.
        publisher_cache: sample batches each vehicle's publisher keeps so
            that the service recovers those lost in a link cut or router
            restart (docs/PROTOCOL.md §1.1); 0 publishes plain puts (no
            recovery). Memory: vehicles × this × the batch size.

    Raises:
        ConnectError: nothing answers on ``connect``, or the service refused
            the client's certificate or user/password.
        TlsFileError: a TLS file is missing, unreadable, not PEM, expired,
            not the certificate's key, or not signed by the CA (the message
            names the file).
    """

    def __init__(
        self,
        connect: Union[str, Sequence[str]] = DEFAULT_CONNECT,
        *,
        prefix: str = "sideslip",
        codec: Codec = "postcard",
        timeout: float = 5.0,
        mode: str = "client",
        batch_size: int = 100,
        tls_root_ca: Optional[str] = None,
        tls_certificate: Optional[str] = None,
        tls_private_key: Optional[str] = None,
        tls_verify_name: bool = True,
        user: Optional[str] = None,
        password: Optional[str] = None,
        publisher_cache: int = DEFAULT_PUBLISHER_CACHE,
    ) -> None:
        endpoints = [connect] if isinstance(connect, str) else list(connect)
        if not endpoints:
            raise ValueError("give at least one endpoint to connect to, e.g. 'tcp/127.0.0.1:7447'")
        if mode not in ("client", "peer"):
            raise ValueError(f"mode must be 'client' or 'peer', not {mode!r}")
        if not 1 <= batch_size <= MAX_BATCH:
            raise ValueError(f"batch_size must be in 1..{MAX_BATCH}, not {batch_size}")
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, not {timeout}")
        if publisher_cache < 0:
            raise ValueError(f"publisher_cache must be 0 or more, not {publisher_cache}")
        self.publisher_cache = publisher_cache
        self.keys = Keys(prefix)
        self.codec: Codec = check_codec(codec)
        self.timeout = float(timeout)
        self.batch_size = batch_size
        self.endpoints = endpoints
        check_tls_files(tls_root_ca, tls_certificate, tls_private_key)
        security = zenoh_settings(tls_root_ca, tls_certificate, tls_private_key, tls_verify_name, user, password)
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("connect/endpoints", json.dumps(endpoints))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if mode == "peer":
            conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        for key, value in security:
            conf.insert_json5(key, value)
        try:
            self.session: zenoh.Session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConnectError(
                f"cannot connect to {', '.join(endpoints)}: {exc}; is `sideslip serve` (or a zenoh "
                "router) running and listening there? Over TLS or with a users file, the service may "
                "also have refused this client's certificate or user/password (its log says which)"
            ) from None
        self._publishers: dict[str, Union[zenoh.Publisher, zenoh.ext.AdvancedPublisher]] = {}
        self._subscriptions: list[Subscription[Any]] = []
        self._fleet: list[Any] = []  # FleetPublisher / FleetSubscriber, closed first
        self._lock = threading.Lock()
        self._closed = False

    # -- lifecycle -------------------------------------------------------

    def close(self) -> None:
        """Closes every subscription and publisher and the session."""
        if self._closed:
            return
        self._closed = True
        for member in self._fleet:
            try:
                member.close()
            except Exception:  # closing the session must still happen
                log.exception("closing %s", type(member).__name__)
        for sub in self._subscriptions:
            sub.close()
        for pub in self._publishers.values():
            pub.undeclare()  # type: ignore[no-untyped-call]
        self._publishers.clear()
        self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _adopt(self, member: Any) -> None:
        """Registers a fleet publisher or subscriber made on this client, so that
        :meth:`close` closes it (a publisher flushes) before the session."""
        with self._lock:
            self._fleet.append(member)

    # -- publishing ------------------------------------------------------

    def _publisher(self, vehicle_id: str) -> Union[zenoh.Publisher, zenoh.ext.AdvancedPublisher]:
        with self._lock:
            pub = self._publishers.get(vehicle_id)
            if pub is None:
                key = self.keys.vehicle(vehicle_id, "samples")
                encoding = zenoh.Encoding(wire.encoding_string(SampleBatch.TYPE_NAME, self.codec))
                if self.publisher_cache > 0:
                    pub = zenoh.ext.declare_advanced_publisher(
                        self.session,
                        key,
                        encoding=encoding,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        cache=zenoh.ext.CacheConfig(self.publisher_cache),
                        sample_miss_detection=zenoh.ext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S),
                    )
                else:
                    pub = self.session.declare_publisher(
                        key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK
                    )
                self._publishers[vehicle_id] = pub
            return pub

    def publish_batch(self, vehicle_id: str, batch: SampleBatch) -> None:
        """Publishes one ``SampleBatch`` as it is (one put, no splitting)."""
        check_vehicle_id(vehicle_id)
        payload, encoding = wire.encode(batch, self.codec)
        self._publisher(vehicle_id).put(payload, encoding=encoding)

    def publish(
        self, vehicle_id: str, samples: Union[Sample, SampleBatch, Iterable[Sample]], *, batch_size: Optional[int] = None
    ) -> int:
        """Publishes samples of one vehicle, oldest first, in batches of ``batch_size``
        (default: the client's). Returns the number of batches put: the service
        answers each with one ``EstimateBatch`` (if any sample in it was accepted).

        A non-finite measurement channel is sent as absent.
        """
        check_vehicle_id(vehicle_id)
        size = batch_size or self.batch_size
        if not 1 <= size <= MAX_BATCH:
            raise ValueError(f"batch_size must be in 1..{MAX_BATCH}, not {size}")
        if isinstance(samples, Sample):
            items: Iterable[Sample] = [samples]
        elif isinstance(samples, SampleBatch):
            items = samples.samples
        else:
            items = samples
        batches = 0
        chunk: list[Sample] = []
        for s in items:
            if not isinstance(s, Sample):
                raise TypeError(f"expected Sample objects, got {type(s).__name__}")
            chunk.append(s if _all_channels_ok(s) else _clean_channels(s))
            if len(chunk) == size:
                self.publish_batch(vehicle_id, SampleBatch(chunk))
                batches += 1
                chunk = []
        if chunk:
            self.publish_batch(vehicle_id, SampleBatch(chunk))
            batches += 1
        return batches

    def publish_columns(
        self,
        vehicle_id: str,
        *,
        t_us: Sequence[Any],
        steer: Sequence[float],
        ax: Sequence[float],
        yaw_rate: Optional[Sequence[Optional[float]]] = None,
        ay: Optional[Sequence[Optional[float]]] = None,
        speed: Optional[Sequence[Optional[float]]] = None,
        batch_size: Optional[int] = None,
    ) -> int:
        """Publishes samples given as columns (lists, tuples, arrays …) of equal length.

        ``t_us`` holds whole microseconds; a channel column of None means the
        channel is absent throughout, and a None or NaN element means absent
        in that sample. Returns the number of batches put, as :meth:`publish`.
        """
        n = len(t_us)
        columns = {"steer": steer, "ax": ax, "yaw_rate": yaw_rate, "ay": ay, "speed": speed}
        for name, col in columns.items():
            if col is not None and len(col) != n:
                raise ValueError(f"column {name} has {len(col)} values but t_us has {n}; give equal lengths")
        none = [None] * n
        samples = [
            Sample(_as_t_us(t, i), float(s), float(a), _finite_or_none(r), _finite_or_none(y), _finite_or_none(u))
            for i, (t, s, a, r, y, u) in enumerate(
                zip(t_us, steer, ax, yaw_rate or none, ay or none, speed or none)
            )
        ]
        return self.publish(vehicle_id, samples, batch_size=batch_size)

    def put_raw(self, key: str, payload: bytes, encoding: Optional[str] = None) -> None:
        """Puts ``payload`` on ``key`` as it is: no validation, no encoding.

        For tests and tools that need to send what a broken publisher would
        (garbage bytes, invalid ids, wrong encodings).
        """
        self.session.put(
            key,
            payload,
            encoding=None if encoding is None else zenoh.Encoding(encoding),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    # -- subscribing -----------------------------------------------------

    def _subscribe(
        self,
        channel: str,
        message_type: type[T],
        vehicle_id: str,
        callback: Optional[Callable[[str, T], Any]],
        timeout: Optional[float],
        limit: Optional[int],
        queue_size: int,
    ) -> Subscription[T]:
        if vehicle_id != ALL:
            check_vehicle_id(vehicle_id)
        key = self.keys.vehicle(vehicle_id, channel)  # type: ignore[arg-type]
        sub = Subscription(self.session, key, message_type, self.keys, callback, timeout, limit, queue_size)
        self._subscriptions.append(sub)
        self.sync()
        return sub

    def estimates(
        self,
        vehicle_id: str = ALL,
        *,
        callback: Optional[Callable[[str, EstimateBatch], Any]] = None,
        timeout: Optional[float] = None,
        limit: Optional[int] = None,
        queue_size: int = 1024,
    ) -> Subscription[EstimateBatch]:
        """Subscribes to the estimates of one vehicle, or of all (``"*"``).

        Iterate for ``(vehicle_id, EstimateBatch)`` pairs, or pass
        ``callback(vehicle_id, batch)``. See :class:`Subscription` for
        ``timeout`` (idle seconds that end the iteration) and ``limit``.
        """
        return self._subscribe("estimates", EstimateBatch, vehicle_id, callback, timeout, limit, queue_size)

    def events(
        self,
        vehicle_id: str = ALL,
        *,
        callback: Optional[Callable[[str, Event], Any]] = None,
        timeout: Optional[float] = None,
        limit: Optional[int] = None,
        queue_size: int = 1024,
    ) -> Subscription[Event]:
        """Subscribes to the events of one vehicle, or of all (``"*"``); as :meth:`estimates`."""
        return self._subscribe("events", Event, vehicle_id, callback, timeout, limit, queue_size)

    def sync(self) -> None:
        """A round trip to the router, so that declarations made before it
        (e.g. a new subscription) are in place before what follows."""
        for _ in self.session.liveliness().get(self.keys.liveliness(ALL), timeout=self.timeout):
            pass

    # -- queries ---------------------------------------------------------

    def query(
        self,
        key: str,
        reply_type: type[R],
        *,
        payload: Optional[Any] = None,
        many: bool = False,
        timeout: Optional[float] = None,
    ) -> list[tuple[str, R]]:
        """A raw query: ``get`` on ``key`` (no id validation) with an optional
        message payload; returns ``(reply key, message)`` pairs.

        Raises :class:`ServiceError` for an error reply and :class:`NoReply`
        if nothing answered. ``many`` asks every matching queryable (for
        wildcard keys).
        """
        selector = key if payload is not None or self.codec == "postcard" else f"{key}?encoding=json"
        kwargs: dict[str, Any] = {"timeout": self.timeout if timeout is None else timeout}
        if payload is not None:
            data, encoding = wire.encode(payload, self.codec)
            kwargs["payload"] = data
            kwargs["encoding"] = zenoh.Encoding(encoding)
        if many:
            kwargs["target"] = zenoh.QueryTarget.ALL
            kwargs["consolidation"] = zenoh.ConsolidationMode.NONE
        results: list[tuple[str, R]] = []
        for reply in self.session.get(selector, **kwargs):
            ok = reply.ok
            if ok is not None:
                results.append(
                    (str(ok.key_expr), wire.decode(reply_type, ok.payload.to_bytes(), str(ok.encoding)))
                )
                continue
            err = reply.err
            if err is None:
                continue
            raw = err.payload.to_bytes()
            try:
                error = wire.decode(ErrorReply, raw, str(err.encoding))
            except DecodeError:
                raise ServiceError("internal", raw.decode("utf-8", "replace"), key) from None
            raise ServiceError(error.code.value, error.message, key)
        if not results:
            raise NoReply(
                f"no reply to the query on {key} within {kwargs['timeout']} s; is a sideslip service "
                f"running with prefix {self.keys.prefix!r} and reachable at {', '.join(self.endpoints)}?"
            )
        return results

    def state(self, vehicle_id: str) -> VehicleState:
        """The latest estimate and filter health of one vehicle.

        Raises :class:`ServiceError` with code ``unknown_vehicle`` for a
        vehicle the service has not seen.
        """
        check_vehicle_id(vehicle_id)
        return self.query(self.keys.vehicle(vehicle_id, "state"), VehicleState)[0][1]

    def states(self, vehicle_id: str = ALL) -> dict[str, VehicleState]:
        """The state of every vehicle (matching ``vehicle_id``, default all), by id."""
        if vehicle_id != ALL:
            check_vehicle_id(vehicle_id)
        try:
            replies = self.query(self.keys.vehicle(vehicle_id, "state"), VehicleState, many=True)
        except NoReply:
            return {}
        return {state.vehicle_id: state for _, state in replies}

    def config(self, vehicle_id: str) -> VehicleConfig:
        """The vehicle's effective configuration (every field set)."""
        check_vehicle_id(vehicle_id)
        return self.query(self.keys.vehicle(vehicle_id, "config"), VehicleConfig)[0][1]

    def set_config(self, vehicle_id: str, config: ConfigLike) -> VehicleConfig:
        """Merges ``config`` (partial allowed; a :class:`VehicleConfig` or its
        JSON form as a dict) onto the vehicle's configuration and returns the
        applied configuration.

        Raises :class:`ServiceError` with code ``invalid_config`` and the
        service's explanation if it is rejected; nothing is changed then.
        """
        check_vehicle_id(vehicle_id)
        cfg = config if isinstance(config, VehicleConfig) else VehicleConfig.from_dict(config)
        return self.query(self.keys.vehicle(vehicle_id, "config"), VehicleConfig, payload=cfg)[0][1]

    def statuses(self) -> dict[str, ServiceStatus]:
        """The status of every instance under the prefix, by instance name."""
        try:
            replies = self.query(self.keys.status(ALL), ServiceStatus, many=True)
        except NoReply:
            return {}
        return {status.instance: status for _, status in replies}

    def status(self, instance: Optional[str] = None) -> ServiceStatus:
        """The status of ``instance``, or of the only instance running.

        Raises :class:`NoReply` if none answers and :class:`SideslipError` if
        several do and no ``instance`` was given.
        """
        if instance is not None:
            check_vehicle_id(instance, "instance name")
            return self.query(self.keys.status(instance), ServiceStatus)[0][1]
        replies = self.query(self.keys.status(ALL), ServiceStatus, many=True)
        names = sorted({status.instance for _, status in replies})
        if len(names) > 1:
            raise SideslipError(f"several instances answered ({', '.join(names)}); pass instance=…")
        return replies[0][1]

    def shard_maps(self) -> dict[str, ShardMap]:
        """Which shards of how many each instance serves (a query on
        ``…/v1/service/*/shards``), by instance name; empty if none answers
        (none runs, or the instances predate the shard keys). A gateway
        checks its ``shard_count`` against it."""
        try:
            replies = self.query(self.keys.shard_map(ALL), ShardMap, many=True)
        except NoReply:
            return {}
        return {m.instance: m for _, m in replies}

    def instances(self) -> list[str]:
        """The names of the running service instances (their liveliness tokens)."""
        names = []
        for reply in self.session.liveliness().get(self.keys.liveliness(ALL), timeout=self.timeout):
            if reply.ok is not None:
                name = self.keys.instance_of(str(reply.ok.key_expr))
                if name:
                    names.append(name)
        return sorted(names)

    def wait_for_service(self, timeout: Optional[float] = None) -> list[str]:
        """Waits until at least one instance is up; returns their names.

        Raises :class:`NoReply` after ``timeout`` seconds (default: the client's).
        """
        deadline = threading.Event()
        limit = self.timeout if timeout is None else timeout
        timer = threading.Timer(limit, deadline.set)
        timer.start()
        try:
            while True:
                names = self.instances()
                if names or deadline.wait(0.05):
                    break
        finally:
            timer.cancel()
        if not names:
            raise NoReply(f"no sideslip instance under prefix {self.keys.prefix!r} appeared within {limit} s")
        return names


def _all_channels_ok(s: Sample) -> bool:
    for v in (s.yaw_rate, s.ay, s.speed):
        if v is not None and not math.isfinite(v):
            return False
    return True


def _clean_channels(s: Sample) -> Sample:
    return Sample(s.t_us, s.steer, s.ax, _finite_or_none(s.yaw_rate), _finite_or_none(s.ay), _finite_or_none(s.speed))
