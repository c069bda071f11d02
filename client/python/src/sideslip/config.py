"""Per-vehicle configuration (docs/PROTOCOL.md §4.5): vehicle parameters
and filter settings, as the payload of a config-set query and its reply.

Every field is optional: None means "keep the current value (or the
default)", and the service merges a partial config onto the vehicle's
current one. The vehicle's tyre law, friction, roll gradient and
augmentation are the *model extension*: fields of ``vehicle`` in JSON, two
blocks after ``filter`` in postcard, each written only when needed (block 1,
``tyre``/``friction``/``roll_gradient``, when any extension field is set;
block 2, ``augment``, when it is set). :meth:`VehicleConfig.from_dict` accepts the JSON form, where
unknown field names are an error (a typo must not be silently ignored):

>>> cfg = VehicleConfig.from_dict({"filter": {"kind": "ckf", "max_gap": 0.25}})
>>> cfg.filter.kind, cfg.filter.max_gap, cfg.vehicle.mass
(<FilterKind.CKF: 'ckf'>, 0.25, None)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Mapping, Optional, Union

from .codec.jsonform import U32_MAX, JsonReader, required_finite
from .codec.postcard import Reader, Writer
from .enums import (
    AUGMENTATIONS,
    FILTER_KINDS,
    KERNEL_KINDS,
    TYRE_MODELS,
    Augmentation,
    FilterKind,
    KernelKind,
    TyreModel,
)
from .errors import EncodeError
from .wire import PROTOCOL_VERSION, Message, read_enum, write_enum

Triple = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FixedWidth:
    """Kernel width ``fixed``: σ = ``sigma``. JSON ``{"mode": "fixed", "sigma": 3.0}``."""

    sigma: float


@dataclass(frozen=True, slots=True)
class AdaptiveWidth:
    """Kernel width ``adaptive``: σ_k = max(min_sigma, scale·√median d_r²).
    JSON ``{"mode": "adaptive", "scale": 1.5, "min_sigma": 1.0}``."""

    scale: float
    min_sigma: float


KernelWidth = Union[FixedWidth, AdaptiveWidth]
"""The kernel width σ of the correntropy kernel."""


@dataclass(frozen=True, slots=True)
class WindowMemory:
    """Adaptation memory ``window``: the last ``window`` samples. JSON ``{"mode": "window"}``."""


@dataclass(frozen=True, slots=True)
class SageHusaMemory:
    """Adaptation memory ``sage-husa`` with fading factor b in (0, 1).
    JSON ``{"mode": "sage-husa", "fading": 0.97}``."""

    fading: float


Memory = Union[WindowMemory, SageHusaMemory]
"""The memory of the noise adaptation."""


# How each optional config field travels: "f64", "u32", "bool", "triple",
# "filter_kind", "kernel", "kernel_width", "memory", "tyre", "augment".
_VEHICLE_BASE_FIELDS: tuple[tuple[str, str], ...] = tuple(
    (name, "f64")
    for name in (
        "mass", "yaw_inertia", "cg_to_front", "cg_to_rear",
        "cornering_front", "cornering_rear", "steering_ratio",
    )
)
# The model extension (docs/PROTOCOL.md §4.5): after ``filter`` in postcard,
# in two blocks; a decoder reads each when bytes remain.
_EXTENSION_BLOCK_1: tuple[tuple[str, str], ...] = (
    ("tyre", "tyre"),
    ("friction", "f64"),
    ("roll_gradient", "f64"),
)
_EXTENSION_BLOCK_2: tuple[tuple[str, str], ...] = (("augment", "augment"),)
_MODEL_EXTENSION_FIELDS = _EXTENSION_BLOCK_1 + _EXTENSION_BLOCK_2
_VEHICLE_FIELDS = _VEHICLE_BASE_FIELDS + _MODEL_EXTENSION_FIELDS
_FILTER_FIELDS: tuple[tuple[str, str], ...] = (
    ("kind", "filter_kind"),
    ("process_noise", "triple"),
    ("measurement_noise", "triple"),
    ("initial_covariance", "triple"),
    ("initial_speed", "f64"),
    ("low_speed", "f64"),
    ("max_gap", "f64"),
    ("max_substep", "f64"),
    ("max_iterations", "u32"),
    ("tolerance", "f64"),
    ("lambda_min", "f64"),
    ("lambda_max", "f64"),
    ("kernel", "kernel"),
    ("kernel_width", "kernel_width"),
    ("adapt_r", "bool"),
    ("adapt_q", "bool"),
    ("window", "u32"),
    ("weighted", "bool"),
    ("memory", "memory"),
    ("r_floor", "triple"),
    ("r_ceiling", "triple"),
    ("q_floor", "triple"),
    ("q_ceiling", "triple"),
)


@dataclass(slots=True)
class VehicleParamsConfig:
    """Vehicle parameters (SI units); None = keep the current value."""

    mass: Optional[float] = None
    """Mass m, kg."""
    yaw_inertia: Optional[float] = None
    """Yaw moment of inertia I_z, kg·m²."""
    cg_to_front: Optional[float] = None
    """Centre of mass to front axle a, m."""
    cg_to_rear: Optional[float] = None
    """Centre of mass to rear axle b, m."""
    cornering_front: Optional[float] = None
    """Front axle cornering stiffness c_f > 0, N/rad."""
    cornering_rear: Optional[float] = None
    """Rear axle cornering stiffness c_r > 0, N/rad."""
    steering_ratio: Optional[float] = None
    """Hand-wheel to road-wheel steering ratio."""
    tyre: Optional[TyreModel] = None
    """The axles' lateral force law, linear or fiala (model extension)."""
    friction: Optional[float] = None
    """Road friction μ of the Fiala tyre (model extension)."""
    roll_gradient: Optional[float] = None
    """Steady-state roll gradient k_φ, rad per m/s², of the accelerometer's
    gravity term (model extension)."""
    augment: Optional[Augmentation] = None
    """The state the model adds to ``[r, β, u]``: none, stiffness-scale or
    ay-bias (model extension, SPEC §1.6, §1.7)."""

    FIELDS: ClassVar[tuple[tuple[str, str], ...]] = _VEHICLE_FIELDS


@dataclass(slots=True)
class FilterConfig:
    """Filter settings (SPEC §3–4); None = keep the current value.

    Triples are ``(r, β, u)`` diagonals for Q and P₀ and ``(r_m, a_y, u_m)``
    for R; ``process_noise`` is the Q *rate* (Q_k = Q_rate·dt).
    """

    kind: Optional[FilterKind] = None
    process_noise: Optional[Triple] = None
    measurement_noise: Optional[Triple] = None
    initial_covariance: Optional[Triple] = None
    initial_speed: Optional[float] = None
    low_speed: Optional[float] = None
    max_gap: Optional[float] = None
    max_substep: Optional[float] = None
    max_iterations: Optional[int] = None
    tolerance: Optional[float] = None
    lambda_min: Optional[float] = None
    lambda_max: Optional[float] = None
    kernel: Optional[KernelKind] = None
    kernel_width: Optional[KernelWidth] = None
    adapt_r: Optional[bool] = None
    adapt_q: Optional[bool] = None
    window: Optional[int] = None
    weighted: Optional[bool] = None
    memory: Optional[Memory] = None
    r_floor: Optional[Triple] = None
    r_ceiling: Optional[Triple] = None
    q_floor: Optional[Triple] = None
    q_ceiling: Optional[Triple] = None

    FIELDS: ClassVar[tuple[tuple[str, str], ...]] = _FILTER_FIELDS


def _write_value(w: Writer, kind: str, value: Any, path: str) -> None:
    if kind == "f64":
        w.f64(value)
    elif kind == "u32":
        w.u32(value)
    elif kind == "bool":
        w.boolean(value)
    elif kind == "triple":
        if len(value) != 3:
            raise EncodeError(f"{path} must have exactly 3 elements, has {len(value)}")
        for x in value:
            w.f64(x)
    elif kind == "filter_kind":
        write_enum(w, FILTER_KINDS, value)
    elif kind == "kernel":
        write_enum(w, KERNEL_KINDS, value)
    elif kind == "tyre":
        write_enum(w, TYRE_MODELS, value)
    elif kind == "augment":
        write_enum(w, AUGMENTATIONS, value)
    elif kind == "kernel_width":
        if isinstance(value, FixedWidth):
            w.varint(0)
            w.f64(value.sigma)
        elif isinstance(value, AdaptiveWidth):
            w.varint(1)
            w.f64(value.scale)
            w.f64(value.min_sigma)
        else:
            raise EncodeError(f"{path} must be FixedWidth or AdaptiveWidth, got {value!r}")
    elif kind == "memory":
        if isinstance(value, WindowMemory):
            w.varint(0)
        elif isinstance(value, SageHusaMemory):
            w.varint(1)
            w.f64(value.fading)
        else:
            raise EncodeError(f"{path} must be WindowMemory or SageHusaMemory, got {value!r}")


def _read_value(r: Reader, kind: str) -> Any:
    if kind == "f64":
        return r.f64()
    if kind == "u32":
        return r.u32()
    if kind == "bool":
        return r.boolean()
    if kind == "triple":
        return (r.f64(), r.f64(), r.f64())
    if kind == "filter_kind":
        return read_enum(r, FILTER_KINDS)
    if kind == "kernel":
        return read_enum(r, KERNEL_KINDS)
    if kind == "tyre":
        return read_enum(r, TYRE_MODELS)
    if kind == "augment":
        return read_enum(r, AUGMENTATIONS)
    if kind == "kernel_width":
        if r.enum(2, "kernel width") == 0:
            return FixedWidth(r.f64())
        return AdaptiveWidth(r.f64(), r.f64())
    # memory
    if r.enum(2, "memory") == 0:
        return WindowMemory()
    return SageHusaMemory(r.f64())


_ENUM_CLASSES: dict[str, Any] = {
    "filter_kind": FilterKind,
    "kernel": KernelKind,
    "tyre": TyreModel,
    "augment": Augmentation,
}


def _json_value(kind: str, value: Any, path: str) -> Any:
    if kind == "f64":
        return required_finite(value, path)
    if kind == "triple":
        return [required_finite(x, f"{path}[{i}]") for i, x in enumerate(value)]
    if kind in _ENUM_CLASSES:
        return _ENUM_CLASSES[kind](value).value
    if kind == "kernel_width":
        if isinstance(value, FixedWidth):
            return {"mode": "fixed", "sigma": required_finite(value.sigma, f"{path}.sigma")}
        return {
            "mode": "adaptive",
            "scale": required_finite(value.scale, f"{path}.scale"),
            "min_sigma": required_finite(value.min_sigma, f"{path}.min_sigma"),
        }
    if kind == "memory":
        if isinstance(value, WindowMemory):
            return {"mode": "window"}
        return {"mode": "sage-husa", "fading": required_finite(value.fading, f"{path}.fading")}
    return value  # u32, bool


def _from_json_value(jr: JsonReader, kind: str, value: Any, path: str) -> Any:
    if kind == "f64":
        return jr.number(value, path)
    if kind == "u32":
        return jr.integer(value, path, 0, U32_MAX)
    if kind == "bool":
        return jr.boolean(value, path)
    if kind == "triple":
        return jr.array(value, path, 3)
    if kind == "filter_kind":
        return jr.enum(FilterKind, value, path)
    if kind == "kernel":
        return jr.enum(KernelKind, value, path)
    if kind == "tyre":
        return jr.enum(TyreModel, value, path)
    if kind == "augment":
        return jr.enum(Augmentation, value, path)
    obj = jr.obj(value, path)
    mode = jr.field(obj, "mode", path)
    if kind == "kernel_width":
        if mode == "fixed":
            jr.deny_unknown(obj, ("mode", "sigma"), path)
            return FixedWidth(jr.number(jr.field(obj, "sigma", path), f"{path}.sigma"))
        if mode == "adaptive":
            jr.deny_unknown(obj, ("mode", "scale", "min_sigma"), path)
            return AdaptiveWidth(
                jr.number(jr.field(obj, "scale", path), f"{path}.scale"),
                jr.number(jr.field(obj, "min_sigma", path), f"{path}.min_sigma"),
            )
        raise jr.error(f"{path}.mode", f"unknown mode {mode!r}; expected fixed or adaptive")
    if mode == "window":
        jr.deny_unknown(obj, ("mode",), path)
        return WindowMemory()
    if mode == "sage-husa":
        jr.deny_unknown(obj, ("mode", "fading"), path)
        return SageHusaMemory(jr.number(jr.field(obj, "fading", path), f"{path}.fading"))
    raise jr.error(f"{path}.mode", f"unknown mode {mode!r}; expected window or sage-husa")


def _write_part(w: Writer, part: Any, path: str, names: Optional[tuple[tuple[str, str], ...]] = None) -> None:
    for name, kind in names or part.FIELDS:
        value = getattr(part, name)
        if value is None:
            w.buf.append(0)
        else:
            w.buf.append(1)
            _write_value(w, kind, value, f"{path}.{name}")


def _read_part(r: Reader, cls: Any, names: Optional[tuple[tuple[str, str], ...]] = None) -> Any:
    return cls(**{name: _read_value(r, kind) if r.option() else None for name, kind in names or cls.FIELDS})


def _part_to_obj(part: Any, path: str) -> dict[str, Any]:
    # The model extension's fields are left out when unset.
    return {
        name: None if getattr(part, name) is None else _json_value(kind, getattr(part, name), f"{path}.{name}")
        for name, kind in part.FIELDS
        if (name, kind) not in _MODEL_EXTENSION_FIELDS or getattr(part, name) is not None
    }


def _part_from_obj(jr: JsonReader, cls: Any, value: Any, path: str) -> Any:
    obj = jr.obj(value, path)
    names = [name for name, _ in cls.FIELDS]
    jr.deny_unknown(obj, names, path)
    return cls(
        *[
            None if obj.get(name) is None else _from_json_value(jr, kind, obj[name], f"{path}.{name}")
            for name, kind in cls.FIELDS
        ]
    )


@dataclass(slots=True)
class VehicleConfig(Message):
    """A vehicle's configuration: payload of a config set and of its reply
    (then fully resolved, every field set)."""

    TYPE_NAME: ClassVar[str] = "VehicleConfig"
    version: int = field(default=PROTOCOL_VERSION, kw_only=True)
    vehicle: VehicleParamsConfig = field(default_factory=VehicleParamsConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)

    def is_complete(self) -> bool:
        """Whether every field of both parts is set (as in a service reply),
        the model extension's included."""
        return all(
            getattr(part, f.name) is not None for part in (self.vehicle, self.filter) for f in fields(part)
        )

    def _write(self, w: Writer) -> None:
        w.u16(self.version)
        _write_part(w, self.vehicle, "vehicle", _VEHICLE_BASE_FIELDS)
        _write_part(w, self.filter, "filter")
        second = any(getattr(self.vehicle, name) is not None for name, _ in _EXTENSION_BLOCK_2)
        if second or any(getattr(self.vehicle, name) is not None for name, _ in _EXTENSION_BLOCK_1):
            _write_part(w, self.vehicle, "vehicle", _EXTENSION_BLOCK_1)
        if second:
            _write_part(w, self.vehicle, "vehicle", _EXTENSION_BLOCK_2)

    @classmethod
    def _read(cls, r: Reader) -> VehicleConfig:
        vehicle = _read_part(r, VehicleParamsConfig, _VEHICLE_BASE_FIELDS)
        filt = _read_part(r, FilterConfig)
        for block in (_EXTENSION_BLOCK_1, _EXTENSION_BLOCK_2):
            if r.pos == len(r.data):
                break
            extension = _read_part(r, VehicleParamsConfig, block)
            for name, _ in block:
                setattr(vehicle, name, getattr(extension, name))
        return cls(vehicle, filt)

    def _to_obj(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "vehicle": _part_to_obj(self.vehicle, "vehicle"),
            "filter": _part_to_obj(self.filter, "filter"),
        }

    @classmethod
    def _from_obj(cls, obj: Mapping[str, Any], jr: JsonReader) -> VehicleConfig:
        jr.deny_unknown(obj, ("version", "vehicle", "filter"), "")
        vehicle = obj.get("vehicle", {})
        filt = obj.get("filter", {})
        return cls(
            _part_from_obj(jr, VehicleParamsConfig, vehicle, "vehicle"),
            _part_from_obj(jr, FilterConfig, filt, "filter"),
        )


__all__ = [
    "AdaptiveWidth",
    "FilterConfig",
    "FixedWidth",
    "KernelWidth",
    "Memory",
    "SageHusaMemory",
    "VehicleConfig",
    "VehicleParamsConfig",
    "WindowMemory",
]
