"""Decoding without pydantic's per-call overhead, for the messages simple enough to check here.

:func:`build_plan` reads a message class's pydantic fields once and compiles the same checks
pydantic runs in strict mode: exact types (``bool`` is not an ``int``), integer bounds, string
patterns, literals, required fields, no unknown keys, nested messages, and every array's
:class:`~handover.msgs.base.ArraySpec`. The float32 arrays of one message are checked in one
fused numpy pass (their squares against the bounds, the unit rows by one matrix product); the
other arrays by their own ``ArraySpec.coerce``. A message that passes is built like
``model_construct`` does (no second validation). A class with anything else (validators,
tuples, dicts, unions other than ``X | None``) gets no plan.

A plan only ever *accepts*: on anything unexpected it returns ``None`` and the codec runs
pydantic's validation, which then raises the precise error (or accepts a form this plan does
not know). ``tests/test_codec.py`` checks on random and corrupted payloads that whatever a
plan accepts, pydantic accepts as the same message.
"""

from __future__ import annotations

import math
import re
import sys
import types
import typing
from collections.abc import Callable
from functools import cache
from typing import Any

import annotated_types
import numpy as np
from numpy.typing import NDArray

from handover.msgs.base import (
    _NEW,
    _SET_DICT,
    _SET_EXTRA,
    _SET_FIELDS_SET,
    _SET_PRIVATE,
    ArraySpec,
    Message,
)

__all__ = ["Plan", "build_plan", "compiled_checks", "fusable"]


#: ``plan(obj) -> message or None`` (None: let pydantic decide).
Plan = Callable[[dict[str, Any]], Any]

_MISSING = object()


def _check_str(pattern: str | None, max_len: int | None) -> Callable[[Any], bool]:
    rx = re.compile(pattern) if pattern is not None else None
    n = max_len if max_len is not None else math.inf
    # A stream repeats the same few strings (sensor ids, methods): remember those that passed.
    passed: set[str] = set()

    def ok(v: Any) -> bool:
        if type(v) is not str:
            return False
        if v in passed:
            return True
        # fullmatch: Python's ``$`` also matches before a final newline, pydantic's does not
        good = len(v) <= n and (rx is None or rx.fullmatch(v) is not None)
        if good and len(passed) < 256:
            passed.add(v)
        return good

    return ok


def fusable(spec: ArraySpec) -> bool:
    """A float32 array of fixed shape whose only checks are ``bound`` and ``unit_rows``."""
    if spec.dtype != "float32" or spec._free or spec.lo is not None or spec.hi is not None:
        return False
    if spec.bound is not None and math.isnan(spec.bound):
        return False  # coerce rejects every array against it; NaN means "no bound" below
    return spec.bound is not None or spec.unit_rows


def _exponent_limit(bound: float) -> int | None:
    """The largest ``T`` such that every float32 whose top byte, sign cleared, is ≤ ``T`` has
    ``|x| ≤ bound`` (None when no such ``T``). The top byte holds the sign and the upper 7
    bits of the exponent ``e``: ``top ≤ T`` gives ``e ≤ 2T + 1``, so ``|x| < 2**(2T + 2 - 127)``;
    NaN and infinities (``e = 255``) never pass."""
    t = 0x7E  # below the all-ones exponent of NaN/inf
    while t >= 0 and 2.0 ** (2 * t + 2 - 127) > bound:
        t -= 1
    return t if t >= 0 else None


@cache
def _allowed_top_bytes(limit: int) -> bytes:
    """Every top byte whose value, sign cleared, is at most ``limit``."""
    return bytes(b for b in range(256) if b & 0x7F <= limit)


@cache
def _bytes_up_to(hi: int) -> bytes:
    return bytes(range(min(hi, 255) + 1))


class _F32Group:
    """The float32 arrays of one message with only ``bound`` / ``unit_rows`` checks.

    With :mod:`handover._fastcodec` (built with the package) each array is one compiled call:
    the bound exactly as :meth:`ArraySpec.coerce` checks it, and the unit rows' sum of squared
    deviations a hair (1e-9 of it) stricter, since numpy's order of summation may differ in the
    last bits. Without it, in Python: a bound is checked on the raw bytes, without numpy: the
    top byte of every element (sign cleared) against :func:`_exponent_limit`, a sufficient
    condition (positions within 8 m for the 10 m bound; the Kinect sees 0.5-3.86 m); a value it
    cannot vouch for, NaN or infinite goes to pydantic's exact check. Unit rows take one float64
    ``square`` of the values, one ``add.reduce`` along the rows (the sums
    :meth:`ArraySpec.coerce` forms, by the same calls) and one dot for the squared deviations.
    Each array is then one read-only view of its own wire bytes."""

    def __init__(self, fields: list[tuple[str, ArraySpec]]) -> None:
        self.names = [n for n, _ in fields]
        self.specs = [s for _, s in fields]
        self.nbytes = [4 * s._fixed for s in self.specs]
        self.shapes = [tuple(int(n or 0) for n in s.shape) for s in self.specs]
        self.limits: list[int | None] = []
        self.rows: list[float | None] = []  # (2 tol)² of unit-rows fields
        for s in self.specs:
            bound = s.bound
            if s.unit_rows and (bound is None or bound > 2.0) and s.unit_tol < 1.0:
                # a row with an element of 2 or more has a squared norm ≥ 4: never valid; so
                # |x| < 2 on the bytes rejects nothing valid, and keeps NaN/inf from the math
                bound = 2.0
            self.limits.append(None if bound is None else _exponent_limit(bound))
            self.rows.append((2 * s.unit_tol) ** 2 if s.unit_rows else None)
        self.ok = all(
            lim is not None or s.bound is None
            for lim, s in zip(self.limits, self.specs, strict=True)
        )
        # the compiled call's arguments: (bound or NaN, row length or 0, (2 tol)² or 0)
        self.compiled = [
            (
                math.nan if s.bound is None else float(s.bound),
                int(s.shape[-1] or 0) if s.unit_rows else 0,
                rows or 0.0,
            )
            for s, rows in zip(self.specs, self.rows, strict=True)
        ]

    def check(self, raws: tuple[Any, ...]) -> list[NDArray[Any]] | None:
        if _f32_ok is None:
            return self.check_numpy(raws)
        out = []
        for r, n, shape, (bound, row_len, row_limit) in zip(
            raws, self.nbytes, self.shapes, self.compiled, strict=True
        ):
            if type(r) is not bytes or len(r) != n or not _f32_ok(r, bound, row_len, row_limit):
                return None
            out.append(np.ndarray(shape, _F4, r))  # a read-only view of the wire bytes
        return out

    def check_numpy(self, raws: tuple[Any, ...]) -> list[NDArray[Any]] | None:
        """:meth:`check` without the compiled module."""
        out = []
        for r, n, shape, lim, rows in zip(
            raws, self.nbytes, self.shapes, self.limits, self.rows, strict=True
        ):
            if type(r) is not bytes or len(r) != n:
                return None
            # the top bytes with every allowed value deleted: nothing may be left
            if lim is not None and r[3::4].translate(None, _allowed_top_bytes(lim)):
                return None
            arr = np.ndarray(shape, _F4, r)  # a read-only view of the wire bytes
            if rows is not None:
                # the squared row norms as ArraySpec.coerce forms them (same calls, same bits)
                dev = _sum(np.square(arr, dtype=np.float64), axis=-1)
                np.subtract(dev, 1.0, out=dev)
                # NaN-safe: a comparison with NaN is False
                if not float(np.dot(dev, dev)) <= rows:
                    return None
            out.append(arr)
        return out


_F4 = np.dtype("<f4")
_sum = np.add.reduce


def _compiled_check() -> Callable[[bytes, float, int, float], bool] | None:
    """The compiled array check, or None (not built, or a big-endian host: it reads the wire's
    little-endian bytes as they are)."""
    if sys.byteorder != "little":
        return None
    try:
        from handover._fastcodec import f32_ok
    except ImportError:
        return None
    return f32_ok


_f32_ok = _compiled_check()


def compiled_checks() -> bool:
    """Whether the float32 arrays are checked by the compiled module (else by numpy)."""
    return _f32_ok is not None


class _SmallInts:
    """A fixed-length 1-D uint8 array with an upper bound: ``max`` over the bytes, one view."""

    def __init__(self, spec: ArraySpec) -> None:
        self.n = spec._fixed
        self.hi = int(spec.hi) if spec.hi is not None else 255
        self.dt = spec.np_dtype

    def check(self, raw: Any) -> NDArray[Any] | None:
        if type(raw) is not bytes or len(raw) != self.n or (raw and max(raw) > self.hi):
            return None
        return np.ndarray((self.n,), dtype=self.dt, buffer=raw)


def _small_ints(spec: ArraySpec) -> bool:
    return (
        spec.dtype == "uint8"
        and len(spec.shape) == 1
        and not spec._free
        and spec.bound is None
        and spec.lo in (None, 0)
        and not spec.unit_rows
    )


def build_plan(
    cls: type[Message], _seen: dict[type[Message], Plan | None] | None = None
) -> Plan | None:
    """The fast check of ``cls``, or None when it has a feature only pydantic checks.

    The check is generated as straight-line Python (one ``if`` per constraint, in field
    order), the way ``dataclasses`` writes ``__init__``: a loop over field descriptions costs
    more than the checks themselves.
    """
    seen = {} if _seen is None else _seen
    if cls in seen:
        return seen[cls]
    seen[cls] = None
    dec = cls.__pydantic_decorators__
    if (
        dec.model_validators
        or dec.field_validators
        or dec.validators
        or dec.root_validators
        or cls.__pydantic_post_init__
    ):
        return None
    fields = cls.model_fields
    ns: dict[str, Any] = {
        "MISSING": _MISSING,
        "NEW": _NEW,
        "SET_DICT": _SET_DICT,
        "SET_FIELDS_SET": _SET_FIELDS_SET,
        "SET_EXTRA": _SET_EXTRA,
        "SET_PRIVATE": _SET_PRIVATE,
        "CLS": cls,
        "KNOWN": frozenset(fields),
        "NDARRAY": np.ndarray,
    }
    body: list[str] = [
        "def plan(o):",
        "    if type(o) is not dict or not KNOWN.issuperset(o):",
        "        return None",
    ]
    f32: list[tuple[str, ArraySpec]] = []
    per_field: list[tuple[int, str, Any, Any]] = []  # (index, kind, info, spec)
    for i, (name, info) in enumerate(fields.items()):
        if info.alias not in (None, name) or info.validation_alias is not None:
            return None
        spec = cls.array_specs.get(name)
        required = info.is_required()
        if spec is not None and required and fusable(spec) and _F32Group([(name, spec)]).ok:
            f32.append((name, spec))
            continue
        per_field.append((i, name, info, spec))
    group = _F32Group(f32) if f32 else None
    if group is not None:
        ns["GROUP"] = group.check
        got = ", ".join(f"o.get({n!r})" for n in group.names)
        outs = ", ".join(f"v{list(fields).index(n)}" for n in group.names)
        body += [f"    g = GROUP(({got},))", "    if g is None:", "        return None"]
        body += [f"    {outs}, = g"]
    for i, name, info, spec in per_field:
        lines = _emit_field(cls, i, name, info, spec, ns, seen)
        if lines is None:
            return None
        body += lines
    values = ", ".join(f"{n!r}: v{i}" for i, n in enumerate(fields))
    body += [
        "    m = NEW(CLS)",
        f"    SET_DICT(m, {{{values}}})",
        "    SET_FIELDS_SET(m, set(o))",
        "    SET_EXTRA(m, None)",
        "    SET_PRIVATE(m, None)",
        "    return m",
    ]
    exec("\n".join(body), ns)  # our own source, built from the class's field descriptions
    plan: Plan = ns["plan"]
    seen[cls] = plan
    return plan


def _emit_field(
    cls: type[Message],
    i: int,
    name: str,
    info: Any,
    spec: ArraySpec | None,
    ns: dict[str, Any],
    seen: dict[type[Message], Plan | None],
) -> list[str] | None:
    """The lines that check field ``name`` and bind it to ``v{i}``; None: not supported."""
    ann = info.annotation
    args = typing.get_args(ann)
    union = typing.get_origin(ann) in (typing.Union, types.UnionType)
    optional = union and len(args) == 2 and type(None) in args
    if union and not optional:
        return None
    out = [f"    v = o.get({name!r}, MISSING)", "    if v is MISSING:"]
    if info.is_required():
        out.append("        return None")
    else:
        ns[f"D{i}"] = info.get_default(call_default_factory=True)
        out.append(f"        v{i} = D{i}")
    if optional:
        out += ["    elif v is None:", f"        v{i} = None"]
    out.append("    else:")
    check: list[str]
    if spec is not None:
        if _small_ints(spec):
            ns[f"T{i}"] = spec.np_dtype
            n = spec._fixed
            hi = int(spec.hi) if spec.hi is not None else 255
            ns[f"OK{i}"] = _bytes_up_to(hi)
            # every byte ≤ hi: deleting the allowed values leaves nothing (one C call)
            cond = f"type(v) is not bytes or len(v) != {n} or v.translate(None, OK{i})"
            # ndarray(shape, dtype, buffer): a read-only view of the wire bytes, one call
            check = [f"if {cond}:", "    return None", f"v{i} = NDARRAY(({n},), T{i}, v)"]
        else:
            ns[f"C{i}"] = spec.coerce
            check = [
                "if type(v) is not bytes:",
                "    return None",
                "try:",
                f"    v{i} = C{i}(v)",
                "except ValueError:",
                "    return None",
            ]
    else:
        inner = next((a for a in args if a is not type(None)), None) if optional else ann
        if isinstance(inner, type) and issubclass(inner, Message):
            if info.metadata:
                return None
            sub = build_plan(inner, seen)
            if sub is None:
                return None
            ns[f"P{i}"] = sub
            check = [f"v{i} = P{i}(v)", f"if v{i} is None:", "    return None"]
        else:
            if optional:
                return None
            cond_ = _scalar_condition(i, ann, list(info.metadata), ns)
            if cond_ is None:
                return None
            check = [f"if not ({cond_}):", "    return None", f"v{i} = v"]
    out += ["        " + line for line in check]
    return out


def _scalar_condition(i: int, ann: Any, metadata: list[Any], ns: dict[str, Any]) -> str | None:
    """A Python expression in ``v`` that is true when pydantic (strict) accepts ``v``."""
    lo: int | None = None
    hi: int | None = None
    pattern: str | None = None
    max_len: int | None = None
    for m in metadata:
        if isinstance(m, annotated_types.Ge) and type(m.ge) is int:
            lo = m.ge
        elif isinstance(m, annotated_types.Le) and type(m.le) is int:
            hi = m.le
        elif isinstance(m, annotated_types.MaxLen) and type(m.max_length) is int:
            max_len = m.max_length
        elif set(getattr(m, "__dict__", {})) == {"pattern"} and type(m.pattern) is str:
            pattern = m.pattern  # pydantic's Field(pattern=...) and nothing else
        else:
            return None  # a constraint this plan does not know: pydantic's job
    if ann is int and pattern is None and max_len is None:
        parts = ["type(v) is int"]
        if lo is not None:
            parts.append(f"v >= {lo}")
        if hi is not None:
            parts.append(f"v <= {hi}")
        return " and ".join(parts)
    if ann is str and lo is None and hi is None:
        ns[f"S{i}"] = _check_str(pattern, max_len)
        return f"type(v) is str and S{i}(v)"
    if metadata:
        return None
    if ann is bool:
        return "type(v) is bool"
    if typing.get_origin(ann) is typing.Literal:
        allowed = typing.get_args(ann)
        if all(type(a) in (int, str) for a in allowed):
            ns[f"L{i}"] = frozenset((type(a), a) for a in allowed)
            return f"type(v) in (int, str) and (type(v), v) in L{i}"
    return None
