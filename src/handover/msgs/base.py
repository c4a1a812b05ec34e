"""Building blocks shared by every message family.

Messages are frozen pydantic v2 models. Numeric arrays are held as read-only numpy arrays
whose dtype and shape are part of the schema; on the msgpack wire they travel as raw
little-endian bytes (see :mod:`handover.codec`), in JSON they are nested lists.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal, Self, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import PydanticCustomError, core_schema

__all__ = [
    "SCHEMA_VERSION",
    "ArraySpec",
    "Message",
    "NonNegInt",
    "Quat",
    "SensorId",
    "ServiceName",
    "TimeNs",
    "Vec3",
    "array_field",
]

#: The one schema version every message of this release carries.
SCHEMA_VERSION = 1

TimeNs = Annotated[int, Field(ge=0, le=2**63 - 1)]
NonNegInt = Annotated[int, Field(ge=0, le=2**63 - 1)]
SensorId = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,31}$")]
ServiceName = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_\-]{0,63}$")]


@dataclass(frozen=True, slots=True)
class ArraySpec:
    """Dtype, shape and value bounds of an array field.

    ``shape`` entries of ``None`` accept any length up to ``max_len`` on that axis (at most
    one such axis). Float arrays are always bounded (``bound`` limits the absolute value of
    every element, default 1e6) so NaN and infinities never pass; ``lo``/``hi`` add one-sided
    limits; ``unit_rows`` requires each row (last axis) to have unit norm within ``unit_tol``.
    """

    dtype: str
    shape: tuple[int | None, ...]
    bound: float | None = None
    lo: float | None = None
    hi: float | None = None
    unit_rows: bool = False
    unit_tol: float = 1e-3
    max_len: int = 64
    _dt: np.dtype[Any] = field(init=False, repr=False, compare=False)
    _fixed: int = field(init=False, repr=False, compare=False)
    _free: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        dt = np.dtype(self.dtype).newbyteorder("<")
        free = [n for n in self.shape if n is None]
        if len(free) > 1:
            raise ValueError("ArraySpec supports at most one free axis")
        fixed = 1
        for n in self.shape:
            fixed *= 1 if n is None else n
        object.__setattr__(self, "_dt", dt)
        object.__setattr__(self, "_fixed", fixed)
        object.__setattr__(self, "_free", bool(free))
        unbounded = self.bound is None and self.lo is None and self.hi is None
        if dt.kind == "f" and unbounded and not self.unit_rows:
            object.__setattr__(self, "bound", 1e6)

    @property
    def np_dtype(self) -> np.dtype[Any]:
        return self._dt

    def _fail(self, msg: str) -> PydanticCustomError:
        return PydanticCustomError("array", "{msg}", {"msg": msg})

    def _from_wire(self, raw: bytes) -> NDArray[Any]:
        dt = self._dt
        if len(raw) % dt.itemsize:
            raise self._fail(f"byte length {len(raw)} is not a multiple of {dt.itemsize}")
        n = len(raw) // dt.itemsize
        if dt.kind == "b" or dt.itemsize == 1:
            # Bytes are small ints already: bound-check them without numpy's call overhead.
            top = max(raw) if raw else 0
            if dt.kind == "b" and top > 1:
                raise self._fail("booleans must be 0 or 1")
            if dt.kind == "i":
                raise self._fail("int8 arrays are not used on the wire")
            if self.hi is not None and top > self.hi:
                raise self._fail(f"value above {self.hi}")
        arr = np.frombuffer(raw, dtype=dt)
        if not self._free:
            if n != self._fixed:
                raise self._fail(f"expected {self._fixed} elements of shape {self.shape}, got {n}")
            return arr.reshape(self.shape)  # type: ignore[arg-type]
        if n % self._fixed:
            raise self._fail(f"{n} elements do not fit shape {self.shape}")
        shape = tuple(n // self._fixed if m is None else m for m in self.shape)
        return arr.reshape(shape)

    def _from_python(self, value: Any) -> NDArray[Any]:
        dt = self._dt
        if isinstance(value, str):
            raise self._fail("expected an array, got a string")
        try:
            src = np.asarray(value)
        except (ValueError, TypeError) as exc:
            raise self._fail(f"not an array: {exc}") from None
        if src.dtype == object:
            raise self._fail("ragged or non-numeric array")
        if dt.kind == "b":
            if src.dtype != np.bool_:
                raise self._fail(f"expected booleans, got {src.dtype}")
        elif src.dtype.kind not in "biuf":
            raise self._fail(f"expected numbers, got {src.dtype}")
        if (
            dt.kind in "iu"
            and src.dtype.kind == "f"
            and (not np.isfinite(src).all() or np.any(src != np.round(src)))
        ):
            raise self._fail("expected integers")
        if dt.kind in "iu" and src.size:
            info = np.iinfo(dt)
            if src.min() < info.min or src.max() > info.max:
                raise self._fail(f"value outside the {dt.name} range")
        if src.ndim != len(self.shape) or any(
            n is not None and n != m for n, m in zip(self.shape, src.shape, strict=True)
        ):
            raise self._fail(f"expected shape {self.shape}, got {src.shape}")
        arr = np.array(src, dtype=dt)  # a private copy the caller cannot mutate
        small_int = dt.kind in "bu" and dt.itemsize == 1
        if small_int and self.hi is not None and arr.size and int(arr.max()) > self.hi:
            raise self._fail(f"value above {self.hi}")
        arr.flags.writeable = False
        return arr

    def coerce(self, value: Any) -> NDArray[Any]:
        """Turn wire bytes, a sequence or an array into a validated read-only array."""
        if isinstance(value, bytes):
            arr = self._from_wire(value)
        elif isinstance(value, bytearray | memoryview):
            arr = self._from_wire(bytes(value))
        else:
            arr = self._from_python(value)
        if self._free and arr.shape[self.shape.index(None)] > self.max_len:
            raise self._fail(f"axis length exceeds {self.max_len}")
        if arr.size == 0 or self._dt.kind != "f":
            return arr
        # Each check is NaN-safe: a comparison with NaN is False, so NaN fails it.
        if self.bound is not None and not float(np.abs(arr).max()) <= self.bound:
            raise self._fail(f"NaN, infinite or beyond ±{self.bound}")
        if self.lo is not None and not float(arr.min()) >= self.lo:
            raise self._fail(f"NaN or below {self.lo}")
        if self.hi is not None and not float(arr.max()) <= self.hi:
            raise self._fail(f"NaN or above {self.hi}")
        if self.unit_rows:
            # Squared row norms (f64: no overflow) by one reduce along the rows (the same calls
            # handover.fast_decode makes, so both give the same bits), then the sum of squared
            # deviations bounds every row's deviation in one reduction.
            dev = np.add.reduce(np.square(arr, dtype=np.float64), axis=-1) - 1.0
            dev = dev.ravel()
            if not float(np.dot(dev, dev)) <= (2 * self.unit_tol) ** 2:
                raise self._fail("rows must be unit quaternions/vectors (or NaN found)")
        return arr

    # -- pydantic integration -------------------------------------------------------------
    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        def to_json(arr: NDArray[Any]) -> Any:
            return arr.tolist()

        return core_schema.no_info_plain_validator_function(
            self.coerce,
            serialization=core_schema.plain_serializer_function_ser_schema(
                to_json, when_used="json"
            ),
        )

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        if self.dtype == "bool":
            leaf: dict[str, Any] = {"type": "boolean"}
        elif np.dtype(self.dtype).kind in "iu":
            leaf = {"type": "integer"}
        else:
            leaf = {"type": "number"}
        if self.lo is not None:
            leaf["minimum"] = self.lo
        if self.hi is not None:
            leaf["maximum"] = self.hi
        if self.bound is not None:
            leaf["minimum"], leaf["maximum"] = -self.bound, self.bound
        out: dict[str, Any] = leaf
        for n in reversed(self.shape):
            out = {"type": "array", "items": out}
            if n is not None:
                out["minItems"] = n
                out["maxItems"] = n
            else:
                out["maxItems"] = self.max_len
        out["description"] = (
            f"{self.dtype} array of shape {list(self.shape)}; msgpack wire: little-endian raw bytes"
        )
        # kept apart from the description, which the field's own docstring replaces
        out["dtype"] = self.dtype
        out["shape"] = list(self.shape)
        return out


def array_field(
    dtype: str, *shape: int | None, **kw: Any
) -> Any:  # returns an Annotated type usable as a field annotation
    """``array_field("float32", 32, 3, bound=10.0)`` -> an annotated ndarray type."""
    return Annotated[NDArray[Any], ArraySpec(dtype, tuple(shape), **kw)]


Vec3 = array_field("float64", 3, bound=100.0)
Quat = array_field("float64", 4, unit_rows=True)


class Message(BaseModel):
    """Base of every message: frozen, no unknown fields, versioned."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        arbitrary_types_allowed=True,
        validate_default=False,
        ser_json_inf_nan="strings",
        # the string under each field is its description: JSON Schema, docs/messages.md
        use_attribute_docstrings=True,
    )

    #: Set by subclasses: the name used as MCAP schema name and in docs.
    schema_name: ClassVar[str] = ""
    #: Array-valued field names, filled in by ``__pydantic_init_subclass__`` for the codec.
    array_fields: ClassVar[frozenset[str]] = frozenset()
    #: Nested message-valued field names (possibly Optional or tuples of messages).
    nested_fields: ClassVar[frozenset[str]] = frozenset()
    #: The ArraySpec of each array field.
    array_specs: ClassVar[dict[str, ArraySpec]] = {}

    schema_version: Literal[1] = 1  # SCHEMA_VERSION
    """The schema version of this release's messages; a receiver refuses any other."""

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        arrays: set[str] = set()
        nested: set[str] = set()
        specs: dict[str, ArraySpec] = {}
        for name, info in cls.model_fields.items():
            spec = next((m for m in info.metadata if isinstance(m, ArraySpec)), None)
            if spec is None:
                spec = _optional_array_spec(info.annotation)
            if spec is not None:
                arrays.add(name)
                specs[name] = spec
            elif _mentions_message(info.annotation):
                nested.add(name)
        cls.array_fields = frozenset(arrays)
        cls.nested_fields = frozenset(nested)
        cls.array_specs = specs
        if not cls.schema_name:
            cls.schema_name = f"handover.{cls.__name__}"

    @classmethod
    def trusted(cls, **fields: Any) -> Self:
        """Build without validation, for values our own code computed in a hot loop (the
        simulation, the controller's state). Arrays are cast to the schema's dtype, so the wire
        form stays exact, and made read-only; every receiver's decoder still validates all."""
        for name, spec in cls.array_specs.items():
            v = fields.get(name)
            if v is not None:
                a = np.array(v, dtype=spec.np_dtype)  # a private copy
                a.flags.writeable = False
                fields[name] = a
        plan = _TRUSTED_PLANS.get(cls)
        if plan is None:
            plan = _TRUSTED_PLANS[cls] = _trusted_plan(cls)
        if plan is False:
            return cls.model_construct(**fields)  # type: ignore[return-value]
        # what model_construct does for a class without aliases, post-init or private
        # attributes, without its per-field bookkeeping (~10 µs a message in the simulation)
        values: dict[str, Any] = {}
        for name, default, factory in plan:
            if name in fields:
                values[name] = fields[name]
            elif factory is not None:
                values[name] = factory()
            elif default is not _REQUIRED:
                values[name] = default
        return construct_unchecked(cls, values, set(fields).intersection(values))


def _mentions_message(annotation: Any) -> bool:
    if isinstance(annotation, type) and issubclass(annotation, Message):
        return True
    args = getattr(annotation, "__args__", ())
    return any(_mentions_message(a) for a in args)


def _optional_array_spec(annotation: Any) -> ArraySpec | None:
    # ``array_field(...) | None`` keeps the ArraySpec inside the union's Annotated member.
    for a in getattr(annotation, "__args__", ()):
        for m in getattr(a, "__metadata__", ()):
            if isinstance(m, ArraySpec):
                return m
    return None


M = TypeVar("M", bound="Message")
_REQUIRED = object()
_IMMUTABLE = (type(None), bool, int, float, complex, str, bytes)
_Plan = tuple[tuple[str, Any, Callable[[], Any] | None], ...]
_TRUSTED_PLANS: dict[type[Message], _Plan | Literal[False]] = {}
_NEW = object.__new__
_SET_DICT = BaseModel.__dict__["__dict__"].__set__
_SET_FIELDS_SET = BaseModel.__dict__["__pydantic_fields_set__"].__set__
_SET_EXTRA = BaseModel.__dict__["__pydantic_extra__"].__set__
_SET_PRIVATE = BaseModel.__dict__["__pydantic_private__"].__set__


def construct_unchecked(cls: type[M], values: dict[str, Any], given: set[str]) -> M:
    """What ``model_construct`` does once the field values are filled in (``values``, every
    field in order; ``given``: the ones the caller set), without its per-call overhead: for
    :meth:`Message.trusted` and the fast decoder (whose generated plans inline the same four
    calls)."""
    m = _NEW(cls)
    _SET_DICT(m, values)
    _SET_FIELDS_SET(m, given)
    _SET_EXTRA(m, None)
    _SET_PRIVATE(m, None)
    return m


def _trusted_plan(cls: type[Message]) -> _Plan | Literal[False]:
    """(field, default or _REQUIRED, default factory) in field order, or False when
    ``model_construct`` does more for ``cls`` than fill defaults (aliases, factories that take
    the data, post-init, private attributes, extra allowed): then ``trusted`` calls it."""
    if (
        cls.__pydantic_post_init__
        or cls.__private_attributes__
        or cls.model_config.get("extra") == "allow"
        or cls.__pydantic_root_model__
    ):
        return False
    plan: list[tuple[str, Any, Callable[[], Any] | None]] = []
    for name, info in cls.model_fields.items():
        if info.alias is not None or info.validation_alias is not None:
            return False
        if info.default_factory is not None and info.default_factory_takes_validated_data:
            return False
        factory = info.default_factory
        default = _REQUIRED if info.is_required() else info.default
        if factory is None and default is not _REQUIRED and type(default) not in _IMMUTABLE:
            factory = functools.partial(copy.deepcopy, default)  # as model_construct copies it
        plan.append((name, default, factory))  # type: ignore[arg-type]
    return tuple(plan)
