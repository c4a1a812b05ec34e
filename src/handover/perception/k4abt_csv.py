"""Read CSV exports of Azure Kinect Body Tracking joints into a :class:`K4abtRecording`.

Tools around the Body Tracking SDK write its 32 joints to CSV in two layouts, both read here:

* **long**: one row per joint, with a joint column (``Joint #``, ``JointIndex``, ``joint``: an
  index 0-31 or a K4ABT joint name), a body id column, positions ``x, y, z`` (or ``PosX`` …),
  optionally an orientation (``OriW`` …, or ``x, y, z, w`` under an ``Orientation`` group
  heading) and the confidence level. Frames are delimited by a time or frame column when there
  is one, else by the joint index starting again (a second body of the same frame starts again
  too, with another body id). Seen in, e.g., kinectSimpleBodyTrackingCSVRecorder
  (``BodyID,JointIndex,PosX,PosY,PosZ,OriW,OriX,OriY,OriZ``) and in multi-Kinect recorders that
  write a group row above the header (``,,Position,,,Orientation,,,,Confidence Level``).
* **wide**: one row per frame (and body), one group of columns per joint, named by the joint
  (``HAND_LEFT_x``, ``HandLeft.X``, ``hand_left_pos_x``, or one ``HandLeft`` cell holding
  ``"x y z"``), optional ``<joint>_confidence`` / ``<joint>_qw`` … columns, time and body
  columns.

Times: a column named like ``timestamp_usec`` / ``device_timestamp_usec`` / ``time_us`` (µs),
``*_ns`` (ns), ``*_ms`` (ms), or ``time`` / ``timestamp`` / ``time_s`` (seconds, or µs when the
values are too large to be seconds of a recording). Without one, frames are ``1 / rate_hz``
apart and :attr:`CsvReport.time_synthetic` says so. Units: ``units="auto"`` takes millimetres
when the torso's median depth exceeds 20 (no person stands 20 m from a Kinect), else metres.
Confidence: numbers, names or the SDK's descriptions (:func:`handover.k4abt.parse_confidence`);
without a confidence column every joint is MEDIUM, unknown (``confidence_known`` False).
Orientations keep the column order their header names; some recorders label w, x, y, z data as
``x, y, z, w``: ``orientation_order`` overrides the header then. Without orientations, the
identity quaternion stands in (the fusion uses positions only).

Everything is pure: text in, frozen values out, errors (:class:`K4abtCsvError`) naming the line.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from handover.k4abt import JOINT_NAMES, NUM_JOINTS, Confidence, Joint, parse_confidence
from handover.perception.k4abt_json import K4abtBody, K4abtFrame, K4abtRecording
from handover.spatial import FloatArray

__all__ = [
    "CsvReport",
    "K4abtCsvError",
    "OrientationOrder",
    "Units",
    "parse_k4abt_csv",
]

Units = Literal["auto", "mm", "m"]
OrientationOrder = Literal["header", "wxyz", "xyzw"]

_TORSO = (Joint.PELVIS, Joint.SPINE_NAVEL, Joint.SPINE_CHEST, Joint.NECK)
_MM_DEPTH_THRESHOLD = 20.0
_NAME_KEYS = {re.sub(r"[^a-z0-9]", "", n.lower()): i for i, n in enumerate(JOINT_NAMES)}


class K4abtCsvError(ValueError):
    """The CSV is not a body-tracking export this reader understands; says where and why."""


@dataclass(frozen=True, slots=True)
class CsvReport:
    """How the file was read (for the user and for statistics that must not be fooled)."""

    layout: Literal["long", "wide"]
    units: Literal["mm", "m"]
    time_synthetic: bool
    confidence_known: bool
    orientation_present: bool
    frames: int
    rows: int


def _key(text: str) -> str:
    return re.sub(r"[^a-z0-9#]", "", text.strip().lower())


def _joint_of(text: str) -> int | None:
    k = re.sub(r"[^a-z0-9]", "", text.lower())
    return _NAME_KEYS.get(k)


def _headed(rows: list[list[str]]) -> tuple[int, list[str]]:
    """Index of the header row and its cell names, with a group row above it folded in."""
    for i, row in enumerate(rows[:20]):
        keys = [_key(c) for c in row]
        joint_col = any(
            k in ("joint", "joint#", "jointindex", "jointid", "jointname") for k in keys
        )
        named = sum(1 for c in row if _joint_base(c) is not None) >= 8
        if joint_col or named:
            names = [c.strip() for c in row]
            if i > 0 and not _is_data_row(rows[i - 1]):
                above = rows[i - 1]
                width = max(len(row), len(above))
                names += [""] * (width - len(names))
                group = ""
                groups = []
                for c in above + [""] * (width - len(above)):
                    group = c.strip() or group
                    groups.append(group)
                # a group heading over no column names its column (``Confidence Level``)
                names = [f"{g} {n}".strip() if g else n for g, n in zip(groups, names, strict=True)]
            return i, names
    raise K4abtCsvError(
        "no header found in the first 20 lines: expected a joint column (Joint #, JointIndex) "
        "or columns named after the K4ABT joints (PELVIS_x, HandLeft, ...)"
    )


def _is_data_row(row: list[str]) -> bool:
    cells = [c for c in row if c.strip()]
    return bool(cells) and all(_number(c) is not None for c in cells)


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if np.isfinite(v) else None


def _joint_base(cell: str) -> int | None:
    """The joint a wide-layout column belongs to (``HAND_LEFT_x`` → 8), if any."""
    c = cell.strip()
    m = re.match(
        r"^(.*?)(?:[ _.\-]?(?:pos(?:ition)?)?[ _.\-]?([xyzw]|q[wxyz]|conf(?:idence)?))?$", c, re.I
    )
    if m is None:
        return None
    return _joint_of(m.group(1))


@dataclass(frozen=True, slots=True)
class _Columns:
    joint: int | None
    body: int | None
    time: int | None
    time_scale_ns: float | None  # None: decide from the values (seconds or µs)
    frame: int | None
    pos: tuple[int, int, int] | None
    quat: tuple[int, int, int, int] | None  # as w, x, y, z
    conf: int | None


def _time_scale(name: str) -> float | None:
    k = _key(name)
    if "usec" in k or k.endswith("us") or "micro" in k:
        return 1e3
    if "nsec" in k or k.endswith("ns") or "nano" in k:
        return 1.0
    if k.endswith("ms") or "milli" in k:
        return 1e6
    return None


def _long_columns(names: list[str], order: OrientationOrder) -> _Columns:
    keys = [_key(n) for n in names]

    def find(*cands: str) -> int | None:
        for c in cands:
            if c in keys:
                return keys.index(c)
        return None

    joint = find("joint#", "jointindex", "joint", "jointid", "jointname")
    body = find("bodyid", "body", "id", "bodyindex")
    frame = find("frame", "frameid", "frameindex", "framenumber")
    time = next(
        (i for i, k in enumerate(keys) if "timestamp" in k or k in ("time", "times", "timeus")),
        None,
    )
    pos = _triple(keys, ("positionx", "posx", "px", "x"), ("y",), ("z",))
    quat = _quat(names, keys, pos, order)
    conf = next((i for i, k in enumerate(keys) if "confidence" in k or k == "conf"), None)
    return _Columns(
        joint,
        body,
        time,
        _time_scale(names[time]) if time is not None else None,
        frame,
        pos,
        quat,
        conf,
    )


def _triple(
    keys: list[str], xs: Sequence[str], _y: Sequence[str], _z: Sequence[str]
) -> tuple[int, int, int] | None:
    """Columns of the position: the first x-like key followed by its y and z."""
    for i, k in enumerate(keys):
        stem = None
        for x in xs:
            if k == x or (
                k.endswith(x) and x != "x" and not k.startswith(("ori", "orientation", "q"))
            ):
                stem = k[: len(k) - 1]
                break
        if stem is None:
            continue
        try:
            y = keys.index(stem + "y", i)
            z = keys.index(stem + "z", i)
        except ValueError:
            continue
        return i, y, z
    return None


def _quat(
    names: list[str], keys: list[str], pos: tuple[int, int, int] | None, order: OrientationOrder
) -> tuple[int, int, int, int] | None:
    prefixes = ("ori", "orientation", "q", "quat", "quaternion", "rot", "rotation")
    for p in prefixes:
        cols = {a: keys.index(p + a) for a in "wxyz" if (p + a) in keys}
        if len(cols) == 4:
            idx = (cols["w"], cols["x"], cols["y"], cols["z"])
            return _reorder(idx, order)
    # a second x, y, z, w run after the position (``x,y,z,x,y,z,w`` under group headings)
    if pos is not None:
        start = max(pos) + 1
        tail = keys[start : start + 4]
        if [k[-1:] for k in tail] == ["x", "y", "z", "w"]:
            idx = (start + 3, start, start + 1, start + 2)
            return _reorder(idx, order, header_is_xyzw=True)
    return None


def _reorder(
    wxyz: tuple[int, int, int, int], order: OrientationOrder, header_is_xyzw: bool = False
) -> tuple[int, int, int, int]:
    """Column indices as w, x, y, z, honouring an override of the header's labels."""
    if order == "header":
        return wxyz
    # the four columns in file order, relabelled as the override says
    cols = sorted(wxyz)
    if order == "wxyz":
        return cols[0], cols[1], cols[2], cols[3]
    return cols[3], cols[0], cols[1], cols[2]


def _unit_quats(q: FloatArray) -> FloatArray:
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = (n[..., 0] < 0.5) | ~np.isfinite(n[..., 0])
    out = np.where(n > 0, q / np.where(n > 0, n, 1.0), q)
    out[bad] = (1.0, 0.0, 0.0, 0.0)
    return out


@dataclass
class _Pending:
    time: float | None
    frame: int | None
    bodies: dict[int, tuple[FloatArray, FloatArray, NDArray[np.uint8], NDArray[np.bool_]]]


def _parse_long(rows: list[list[str]], start: int, cols: _Columns) -> tuple[list[_Pending], int]:
    if cols.joint is None or cols.pos is None:
        raise K4abtCsvError("long layout: expected a joint column and x, y, z position columns")
    frames: list[_Pending] = []
    cur: _Pending | None = None
    last_joint = -1
    body_of_block = -1
    n_rows = 0
    for ln, row in enumerate(rows[start:], start=start + 1):
        if not any(c.strip() for c in row):
            continue
        n_rows += 1

        def cell(i: int | None, row: list[str] = row) -> str:
            return row[i] if i is not None and i < len(row) else ""

        jtext = cell(cols.joint).strip()
        j = int(jtext) if jtext.isdigit() else _joint_of(jtext)
        if j is None or not 0 <= j < NUM_JOINTS:
            raise K4abtCsvError(f"line {ln}: joint {jtext!r} is not a K4ABT joint (0-31 or a name)")
        bt = cell(cols.body).strip()
        try:
            body = int(float(bt)) if bt else 0
        except ValueError:
            raise K4abtCsvError(f"line {ln}: body id {bt!r} is not a number") from None
        t = _number(cell(cols.time)) if cols.time is not None else None
        fr_t = cell(cols.frame).strip()
        fr = int(float(fr_t)) if cols.frame is not None and _number(fr_t) is not None else None
        keyed = cols.time is not None or cols.frame is not None
        if keyed:
            new = cur is None or t != cur.time or fr != cur.frame
        else:
            wrapped = j <= last_joint
            # a wrap starts a new body block; a body already seen in this frame starts a frame
            new = (
                cur is None
                or (wrapped and body in cur.bodies)
                or (wrapped and body == body_of_block)
            )
        if new:
            cur = _Pending(t, fr, {})
            frames.append(cur)
        assert cur is not None
        last_joint = j
        body_of_block = body
        if body not in cur.bodies:
            cur.bodies[body] = (
                np.full((NUM_JOINTS, 3), np.nan),
                np.tile([1.0, 0.0, 0.0, 0.0], (NUM_JOINTS, 1)),
                np.full(NUM_JOINTS, int(Confidence.MEDIUM), dtype=np.uint8),
                np.zeros(NUM_JOINTS, dtype=bool),
            )
        pos, quat, conf, seen = cur.bodies[body]
        xyz = [_number(cell(i)) for i in cols.pos]
        if any(v is None for v in xyz):
            raise K4abtCsvError(
                f"line {ln}: position {[cell(i) for i in cols.pos]} is not 3 numbers"
            )
        pos[j] = xyz
        if cols.quat is not None:
            q = [_number(cell(i)) for i in cols.quat]
            if all(v is not None for v in q):
                quat[j] = q
        if cols.conf is not None and cell(cols.conf).strip():
            try:
                conf[j] = int(parse_confidence(cell(cols.conf)))
            except ValueError as exc:
                raise K4abtCsvError(f"line {ln}: {exc}") from None
        seen[j] = True
    return frames, n_rows


def _parse_wide(rows: list[list[str]], start: int, names: list[str]) -> tuple[list[_Pending], int]:
    keys = [_key(n) for n in names]
    per_joint: dict[int, dict[str, int]] = {}
    for i, n in enumerate(names):
        j = _joint_base(n)
        if j is None:
            continue
        m = re.search(r"(q[wxyz]|conf(?:idence)?|[xyzw])$", re.sub(r"[^a-z]", "", n.lower()))
        base_key = re.sub(r"[^a-z0-9]", "", n.lower())
        if _NAME_KEYS.get(base_key) == j:
            per_joint.setdefault(j, {})["cell"] = i
        elif m is not None:
            per_joint.setdefault(j, {})[m.group(1)[:4]] = i
    missing = [JOINT_NAMES[j] for j in range(NUM_JOINTS) if j not in per_joint]
    if missing:
        raise K4abtCsvError(f"wide layout: no columns for the joints {missing}")
    time = next((i for i, k in enumerate(keys) if "timestamp" in k or k in ("time", "times")), None)
    body_col = next((i for i, k in enumerate(keys) if k in ("bodyid", "body", "id")), None)
    frames: list[_Pending] = []
    n_rows = 0
    for ln, row in enumerate(rows[start:], start=start + 1):
        if not any(c.strip() for c in row):
            continue
        n_rows += 1
        pos = np.full((NUM_JOINTS, 3), np.nan)
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (NUM_JOINTS, 1))
        conf = np.full(NUM_JOINTS, int(Confidence.MEDIUM), dtype=np.uint8)
        for j, c in per_joint.items():
            if "cell" in c:
                parts = row[c["cell"]].split() if c["cell"] < len(row) else []
                vals = [_number(p) for p in parts]
                if len(vals) < 3 or any(v is None for v in vals[:3]):
                    raise K4abtCsvError(
                        f"line {ln}: {JOINT_NAMES[j]}: expected 'x y z', got {parts}"
                    )
                pos[j] = vals[:3]
            else:
                try:
                    pos[j] = [float(row[c[a]]) for a in "xyz"]
                except (KeyError, IndexError, ValueError):
                    raise K4abtCsvError(
                        f"line {ln}: {JOINT_NAMES[j]}: expected numeric x, y, z columns"
                    ) from None
                if all(k in c for k in ("qw", "qx", "qy", "qz")):
                    quat[j] = [float(row[c[k]]) for k in ("qw", "qx", "qy", "qz")]
            ck = next((k for k in ("conf",) if k in c), None)
            if ck is not None and row[c[ck]].strip():
                try:
                    conf[j] = int(parse_confidence(row[c[ck]]))
                except ValueError as exc:
                    raise K4abtCsvError(f"line {ln}: {JOINT_NAMES[j]}: {exc}") from None
        t = _number(row[time]) if time is not None and time < len(row) else None
        body = 0
        if body_col is not None and body_col < len(row) and row[body_col].strip():
            body = int(float(row[body_col]))
        if frames and t is not None and frames[-1].time == t and body not in frames[-1].bodies:
            frames[-1].bodies[body] = (pos, quat, conf, np.ones(NUM_JOINTS, dtype=bool))
        else:
            frames.append(
                _Pending(t, None, {body: (pos, quat, conf, np.ones(NUM_JOINTS, dtype=bool))})
            )
    return frames, n_rows


def parse_k4abt_csv(
    text: str,
    *,
    units: Units = "auto",
    rate_hz: float = 30.0,
    orientation_order: OrientationOrder = "header",
) -> tuple[K4abtRecording, CsvReport]:
    """Parse a body-tracking CSV export (module docstring); raises :class:`K4abtCsvError`."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    dialect: type[csv.Dialect] | csv.Dialect
    try:
        dialect = csv.Sniffer().sniff(text[:4096], delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.reader(io.StringIO(text.lstrip("\ufeff")), dialect))
    if not rows:
        raise K4abtCsvError("empty CSV")
    head, names = _headed(rows)
    cols = _long_columns(names, orientation_order)
    layout: Literal["long", "wide"] = "long" if cols.joint is not None else "wide"
    if layout == "long":
        pending, n_rows = _parse_long(rows, head + 1, cols)
        conf_known = cols.conf is not None
        has_quat = cols.quat is not None
        scale = cols.time_scale_ns
    else:
        pending, n_rows = _parse_wide(rows, head + 1, names)
        conf_known = any("conf" in _key(n) for n in names)
        has_quat = any(re.search(r"q[wxyz]$", _key(n)) for n in names)
        scale = None
    if not pending:
        raise K4abtCsvError("no data rows after the header")
    times = [p.time for p in pending]
    synthetic = any(t is None for t in times)
    if synthetic:
        t_ns = [round(i * 1e9 / rate_hz) for i in range(len(pending))]
    else:
        tv = np.array(times, dtype=np.float64)
        if scale is None:  # seconds, unless too large to be seconds of a recording (then µs)
            scale = 1e3 if np.nanmax(np.abs(tv)) > 1e6 else 1e9
        t_ns = [round(float(t) * scale) for t in tv]
        t0 = min(t_ns)
        if t0 < 0:
            t_ns = [t - t0 for t in t_ns]
    torso = [
        abs(b[0][j, 2])
        for p in pending
        for b in p.bodies.values()
        for j in _TORSO
        if np.isfinite(b[0][j, 2])
    ]
    if units == "auto":
        if not torso:
            raise K4abtCsvError("no torso joint has a position: cannot tell the units")
        unit: Literal["mm", "m"] = "mm" if float(np.median(torso)) > _MM_DEPTH_THRESHOLD else "m"
    else:
        unit = units
    to_m = 1e-3 if unit == "mm" else 1.0
    frames: list[K4abtFrame] = []
    last_ns = -1
    for i, (p, t) in enumerate(zip(pending, t_ns, strict=True)):
        if t <= last_ns:
            raise K4abtCsvError(
                f"frame {i}: time {t} ns does not follow {last_ns} ns: expected increasing times"
            )
        last_ns = t
        bodies = []
        for bid, (pos, quat, conf, seen) in p.bodies.items():
            if not seen.all():
                absent = [JOINT_NAMES[j] for j in np.flatnonzero(~seen)]
                raise K4abtCsvError(f"frame {i}, body {bid}: joints missing: {absent}")
            try:
                bodies.append(
                    K4abtBody(
                        max(bid, 0),
                        pos * to_m,
                        _unit_quats(quat),
                        conf,
                        confidence_known=conf_known,
                    )
                )
            except ValueError as exc:
                raise K4abtCsvError(f"frame {i}, body {bid}: {exc}") from None
        try:
            frames.append(
                K4abtFrame(
                    time_ns=t, frame_id=p.frame if p.frame is not None else i, bodies=tuple(bodies)
                )
            )
        except ValueError as exc:
            raise K4abtCsvError(f"frame {i}: {exc}") from None
    rec = K4abtRecording(frames=tuple(frames))
    report = CsvReport(layout, unit, synthetic, conf_known, has_quat, len(frames), n_rows)
    return rec, report
