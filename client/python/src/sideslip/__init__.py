"""Python client of sideslip, the vehicle-state estimation service over
Eclipse Zenoh: publish raw sensor samples, receive sideslip/yaw-rate/speed
estimates, query state, configuration and status.

The wire protocol is docs/PROTOCOL.md of the sideslip repository; this
package implements both of its codecs (postcard and JSON) in pure Python
(:mod:`sideslip.codec`) and a client over ``eclipse-zenoh``
(:class:`sideslip.Client`).
"""

from .client import Client, ConnectError, Subscription
from .codec import decode, encode, encoding_string
from .config import (
    AdaptiveWidth,
    FilterConfig,
    FixedWidth,
    SageHusaMemory,
    VehicleConfig,
    VehicleParamsConfig,
    WindowMemory,
)
from .enums import Augmentation, ErrorCode, EventKind, FilterKind, Flags, KernelKind, RejectReason, TyreModel, flag_names
from .errors import (
    DecodeError,
    EncodeError,
    Malformed,
    NoReply,
    ServiceError,
    SideslipError,
    Truncated,
    UnsupportedVersion,
    WrongEncoding,
)
from .fleet import FleetEvents, FleetPublisher, FleetSubscriber
from .keys import ALL, check_vehicle_id
from .security import TlsFileError, check_tls_files
from .messages import (
    ErrorReply,
    Estimate,
    EstimateBatch,
    Event,
    FilterHealth,
    FleetEstimateBatch,
    FleetSampleBatch,
    Sample,
    SampleBatch,
    ServiceStatus,
    ShardMap,
    ShardRange,
    VehicleEstimates,
    VehicleSamples,
    VehicleState,
)
from .shards import DEFAULT_SHARD_COUNT, ShardSet, shard_of
from .wire import PROTOCOL_VERSION

__version__ = "0.1.0"

__all__ = [
    "ALL", "Augmentation", "DEFAULT_SHARD_COUNT", "FleetEstimateBatch", "FleetEvents", "FleetPublisher", "FleetSampleBatch", "FleetSubscriber",
    "ShardMap", "ShardRange", "ShardSet", "VehicleEstimates", "VehicleSamples", "shard_of", "PROTOCOL_VERSION", "AdaptiveWidth", "Client", "ConnectError", "DecodeError", "EncodeError",
    "ErrorCode", "ErrorReply", "Estimate", "EstimateBatch", "Event", "EventKind", "FilterConfig",
    "FilterHealth", "FilterKind", "FixedWidth", "Flags", "KernelKind", "Malformed", "NoReply",
    "RejectReason", "SageHusaMemory", "Sample", "SampleBatch", "ServiceError", "ServiceStatus",
    "SideslipError", "Subscription", "TlsFileError", "Truncated", "TyreModel", "UnsupportedVersion", "VehicleConfig",
    "VehicleParamsConfig", "VehicleState", "WindowMemory", "WrongEncoding", "check_tls_files", "check_vehicle_id",
    "decode", "encode", "encoding_string", "flag_names",
]
