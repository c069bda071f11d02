"""The enumerations of the wire protocol (docs/PROTOCOL.md §4, §7, §8).

Each enum's members are in wire (discriminant) order and their values are
the JSON names, so ``RejectReason("out_of_order")`` parses a name and
``RejectReason.OUT_OF_ORDER == "out_of_order"`` holds (they are ``str``
enums). New members are only ever appended, as the protocol allows.
"""

from __future__ import annotations

from enum import Enum, IntFlag
from typing import Iterator, TypeVar

E = TypeVar("E", bound=Enum)


class RejectReason(str, Enum):
    """Why an input was rejected; also the keys of ``ServiceStatus.counters``."""

    MALFORMED_PAYLOAD = "malformed_payload"
    TRUNCATED = "truncated"
    OVERSIZED = "oversized"
    WRONG_ENCODING = "wrong_encoding"
    INVALID_VEHICLE_ID = "invalid_vehicle_id"
    NON_FINITE_INPUT = "non_finite_input"
    OUT_OF_ORDER = "out_of_order"
    DUPLICATE = "duplicate"
    INVALID_CONFIG = "invalid_config"
    QUEUE_FULL = "queue_full"
    UNSUPPORTED_VERSION = "unsupported_version"
    IMPLAUSIBLE_INPUT = "implausible_input"
    VEHICLE_LIMIT = "vehicle_limit"
    FUTURE_TIME = "future_time"
    BATCHES_LOST = "batches_lost"
    WRONG_SHARD = "wrong_shard"
    NOT_OWNED = "not_owned"

    def __str__(self) -> str:
        return self.value


class ErrorCode(str, Enum):
    """The class of an ``ErrorReply`` to a query."""

    MALFORMED_PAYLOAD = "malformed_payload"
    TRUNCATED = "truncated"
    OVERSIZED = "oversized"
    WRONG_ENCODING = "wrong_encoding"
    UNSUPPORTED_VERSION = "unsupported_version"
    INVALID_VEHICLE_ID = "invalid_vehicle_id"
    INVALID_KEY = "invalid_key"
    INVALID_CONFIG = "invalid_config"
    UNKNOWN_VEHICLE = "unknown_vehicle"
    UNAVAILABLE = "unavailable"
    INTERNAL = "internal"

    def __str__(self) -> str:
        return self.value


class EventKind(str, Enum):
    """What an ``Event`` reports. ``SAMPLE_REJECTED`` carries a ``RejectReason``
    (``Event.reason``); the others carry nothing."""

    GAP_RESET = "gap_reset"
    COVARIANCE_RESET = "covariance_reset"
    NON_FINITE_RESET = "non_finite_reset"
    SAMPLE_REJECTED = "sample_rejected"
    VEHICLE_EVICTED = "vehicle_evicted"
    VEHICLE_RESTORED = "vehicle_restored"
    CONFIG_CHANGED = "config_changed"
    FILTER_CREATED = "filter_created"
    CLOCK_RESET = "clock_reset"
    BATCHES_LOST = "batches_lost"

    def __str__(self) -> str:
        return self.value


class FilterKind(str, Enum):
    """The filter kinds; the names are also those of config files and command lines."""

    CKF = "ckf"
    SRCKF = "srckf"
    MCC_CKF = "mcc-ckf"
    IMCC_CKF = "imcc-ckf"
    AICKF = "aickf"
    IMCC_AICKF = "imcc-aickf"
    IMCC_AICKF_SQRT = "imcc-aickf-sqrt"
    EKF = "ekf"
    UKF = "ukf"

    def __str__(self) -> str:
        return self.value


class KernelKind(str, Enum):
    """Joint (the paper's) or per-channel correntropy kernel."""

    JOINT = "joint"
    PER_CHANNEL = "per-channel"

    def __str__(self) -> str:
        return self.value


class TyreModel(str, Enum):
    """The axles' lateral force law: linear (the paper's) or the saturating Fiala tyre."""

    LINEAR = "linear"
    FIALA = "fiala"

    def __str__(self) -> str:
        return self.value


class Augmentation(str, Enum):
    """The state the vehicle model adds to ``[r, β, u]``: none, an online scale
    on both axles' cornering stiffness (SPEC §1.6), or an online offset of the
    lateral accelerometer (SPEC §1.7). Wire discriminants in this order."""

    NONE = "none"
    STIFFNESS_SCALE = "stiffness-scale"
    AY_BIAS = "ay-bias"

    def __str__(self) -> str:
        return self.value


class Flags(IntFlag):
    """The bits of ``Estimate.flags`` (docs/PROTOCOL.md §7). Readers ignore unknown bits."""

    INITIALISED = 1 << 0
    GAP_RESET = 1 << 1
    LOW_SPEED = 1 << 2
    COV_RESET = 1 << 3
    NONFINITE_RESET = 1 << 4
    PARTIAL_UPDATE = 1 << 5
    PREDICT_ONLY = 1 << 6
    OUTLIER = 1 << 7
    JITTER = 1 << 8
    ADAPTING = 1 << 9
    IMPLAUSIBLE = 1 << 10
    READMITTED = 1 << 11


def flag_names(flags: int) -> Iterator[str]:
    """The names of the known flags set in ``flags``, in bit order.

    >>> list(flag_names(672))
    ['PARTIAL_UPDATE', 'OUTLIER', 'ADAPTING']
    """
    for bit in Flags:
        if flags & bit.value:
            yield str(bit.name)


class EnumTable:
    """Discriminant ↔ member lookups for one enum, in wire order."""

    __slots__ = ("cls", "members", "index", "what")

    def __init__(self, cls: type[Enum], what: str) -> None:
        self.cls = cls
        self.members: tuple[Enum, ...] = tuple(cls)
        self.index: dict[Enum, int] = {m: i for i, m in enumerate(self.members)}
        self.what = what


REJECT_REASONS = EnumTable(RejectReason, "reject reason")
ERROR_CODES = EnumTable(ErrorCode, "error code")
EVENT_KINDS = EnumTable(EventKind, "event kind")
FILTER_KINDS = EnumTable(FilterKind, "filter kind")
KERNEL_KINDS = EnumTable(KernelKind, "kernel kind")
TYRE_MODELS = EnumTable(TyreModel, "tyre model")
AUGMENTATIONS = EnumTable(Augmentation, "augmentation")
