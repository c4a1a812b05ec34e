"""Occlusion geometry: rays from a sensor against capsules and oriented boxes, vectorised.

Every test is "does the segment from the sensor to a point pass through a primitive", with the
distance along the ray of the first contact (the occluder's depth, which the sensor model needs
for mixed-depth flicker). Capsules model limbs and arm links; oriented boxes model the carried
box and ladder parts.

:func:`cast_rays` and :func:`points_inside` run the compiled :mod:`handover._fastgeom` when it is
built (one call per sensor frame instead of some forty numpy calls; ``compiled=None``), else the
numpy functions below, which are the specification: the compiled code does the same arithmetic in
the same order, and only numpy's matrix products (BLAS) may differ from it in the last bits.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from handover.spatial import FloatArray

__all__ = [
    "Boxes",
    "Capsules",
    "RayHits",
    "cast_rays",
    "compiled_geometry",
    "compiled_module",
    "points_inside",
    "segment_box_hits",
    "segment_capsule_hits",
]


def _load_compiled() -> ModuleType | None:
    try:
        from handover import _fastgeom
    except ImportError:  # not built (HANDOVER_FASTARM=OFF, or the build failed): numpy
        return None
    return _fastgeom


_compiled: ModuleType | None = _load_compiled()


def compiled_geometry() -> bool:
    """Whether :func:`cast_rays` and :func:`points_inside` run compiled by default."""
    return _compiled is not None


def compiled_module(compiled: bool | None) -> ModuleType | None:
    """:mod:`handover._fastgeom` for ``compiled`` None (when built) or True (required: an
    error when not built); None for False (numpy)."""
    return _use(compiled)


def _use(compiled: bool | None) -> ModuleType | None:
    if compiled is None or compiled is False:
        return _compiled if compiled is None else None
    if _compiled is None:
        raise RuntimeError("handover._fastgeom is not built: compiled geometry is unavailable")
    return _compiled


@dataclass(frozen=True, slots=True)
class Capsules:
    a: FloatArray  # (C, 3) segment starts
    b: FloatArray  # (C, 3) segment ends
    r: FloatArray  # (C,) radii

    @staticmethod
    def empty() -> Capsules:
        return Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return int(self.r.shape[0])


@dataclass(frozen=True, slots=True)
class Boxes:
    center: FloatArray  # (B, 3)
    rotation: FloatArray  # (B, 3, 3): columns are the box axes in the world frame
    half_extent: FloatArray  # (B, 3)

    @staticmethod
    def empty() -> Boxes:
        return Boxes(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)))

    def __len__(self) -> int:
        return int(self.center.shape[0])


@dataclass(frozen=True, slots=True)
class RayHits:
    blocked: NDArray[np.bool_]  # (R,)
    first_hit_m: FloatArray  # (R,) distance from the origin to the first contact (inf if none)


def segment_capsule_hits(
    origin: FloatArray,
    targets: FloatArray,
    caps: Capsules,
    ignore: NDArray[np.bool_] | None,
    end_margin_m: float,
) -> FloatArray:
    """Distance along each ray (origin→target) to the closest approach inside a capsule.

    Returns (R,) distances (inf where no capsule is touched before ``target − end_margin``).
    ``ignore`` (R, C) masks capsules a ray must not test (a joint's own limb).

    All rays share one origin (the sensor), so the closest-point computation between the ray
    segments and the capsule axes (Ericson, Real-Time Collision Detection 5.1.9) needs only
    (R, C) dot products: no (R, C, 3) intermediates.
    """
    R = targets.shape[0]
    if len(caps) == 0 or R == 0:
        return np.full(R, np.inf)
    d1 = targets - origin  # (R,3) ray segments
    L = np.sqrt(np.einsum("ij,ij->i", d1, d1))
    d1 = d1 * (np.maximum(L - end_margin_m, 0.0) / np.maximum(L, 1e-12))[:, None]
    d2 = caps.b - caps.a  # (C,3)
    r = origin[None, :] - caps.a  # (C,3): origin − capsule start, shared by every ray
    a = np.einsum("ij,ij->i", d1, d1)[:, None]  # (R,1)
    e = np.einsum("ij,ij->i", d2, d2)[None, :]  # (1,C)
    f = np.einsum("ij,ij->i", d2, r)[None, :]  # (1,C)
    rr = np.einsum("ij,ij->i", r, r)[None, :]  # (1,C)
    c = d1 @ r.T  # (R,C)
    b = d1 @ d2.T  # (R,C)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e > 1e-12, (b * s + f) / e, 0.0)
        s = np.where(
            t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s)
        )
        # a capsule of zero length is a sphere: the closest ray point to its centre
        s = np.where(e > 1e-12, s, np.clip(-c / a, 0.0, 1.0))
    t = np.clip(t, 0.0, 1.0)
    # |r + s d1 − t d2|² expanded in the dot products above
    dist2 = rr + s * s * a + t * t * e + 2.0 * s * c - 2.0 * t * f - 2.0 * s * t * b
    hit = dist2 < (caps.r[None, :] ** 2)
    if ignore is not None:
        hit &= ~ignore
    # depth of contact ≈ closest-approach parameter along the ray, pulled back by the radius
    depth = np.where(hit, np.maximum(s * np.sqrt(a) - caps.r[None, :], 0.0), np.inf)
    return depth.min(axis=1)  # type: ignore[no-any-return]


def segment_box_hits(
    origin: FloatArray, targets: FloatArray, boxes: Boxes, end_margin_m: float
) -> FloatArray:
    """Distance along each ray to its entry into an oriented box (slab test)."""
    R = targets.shape[0]
    if len(boxes) == 0 or R == 0:
        return np.full(R, np.inf)
    d = targets - origin
    L = np.linalg.norm(d, axis=1)
    Lm = np.maximum(L - end_margin_m, 0.0)
    u = d / np.maximum(L, 1e-12)[:, None]
    # into each box frame: (B, R, 3)
    o_local = np.einsum("bji,bj->bi", boxes.rotation, origin[None, :] - boxes.center)  # (B,3)
    u_local = np.einsum("bji,rj->bri", boxes.rotation, u)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / u_local
        t1 = (-boxes.half_extent[:, None, :] - o_local[:, None, :]) * inv
        t2 = (boxes.half_extent[:, None, :] - o_local[:, None, :]) * inv
    # 0 · inf (the origin on a slab's face, the ray along it): the slab does not bound it
    t1[np.isnan(t1)] = -np.inf
    t2[np.isnan(t2)] = np.inf
    tmin = np.minimum(t1, t2).max(axis=2)  # (B,R)
    tmax = np.maximum(t1, t2).min(axis=2)
    hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin <= Lm[None, :])
    entry = np.where(hit, np.maximum(tmin, 0.0), np.inf)
    return entry.min(axis=0)  # type: ignore[no-any-return]


def cast_rays(
    origin: FloatArray,
    targets: FloatArray,
    caps: Capsules,
    boxes: Boxes,
    ignore: NDArray[np.bool_] | None = None,
    end_margin_m: float = 0.0,
    *,
    compiled: bool | None = None,
) -> RayHits:
    """Which segments origin→target are blocked, and at what depth the first occluder is.

    ``compiled``: None runs :mod:`handover._fastgeom` when built, else numpy; True requires
    it; False runs numpy (the reference)."""
    fast = _use(compiled)
    if fast is not None:
        first = fast.first_hits(
            _f64(origin), _f64(targets), _f64(caps.a), _f64(caps.b), _f64(caps.r),
            None if ignore is None else np.ascontiguousarray(ignore, dtype=bool),
            _f64(boxes.center), _f64(boxes.rotation), _f64(boxes.half_extent),
            float(end_margin_m),
        )  # fmt: skip
        return RayHits(np.isfinite(first), first)
    hc = segment_capsule_hits(origin, targets, caps, ignore, end_margin_m)
    hb = segment_box_hits(origin, targets, boxes, end_margin_m)
    first = np.minimum(hc, hb)
    return RayHits(np.isfinite(first), first)


def points_inside(
    points: FloatArray, caps: Capsules, boxes: Boxes, *, compiled: bool | None = None
) -> NDArray[np.bool_]:
    """Which points lie inside any capsule or box (occupied space); ``compiled`` as in
    :func:`cast_rays`."""
    fast = _use(compiled)
    if fast is not None:
        out: NDArray[np.bool_] = fast.inside(
            _f64(points), _f64(caps.a), _f64(caps.b), _f64(caps.r),
            _f64(boxes.center), _f64(boxes.rotation), _f64(boxes.half_extent),
        )  # fmt: skip
        return out
    inside = np.zeros(points.shape[0], dtype=bool)
    if len(boxes):
        local = np.einsum("bji,pbj->pbi", boxes.rotation, points[:, None, :] - boxes.center[None])
        inside |= np.all(np.abs(local) <= boxes.half_extent[None], axis=2).any(axis=1)
    if len(caps):
        d = caps.b - caps.a
        L2 = np.maximum(np.einsum("cj,cj->c", d, d), 1e-12)
        rel = points[:, None, :] - caps.a[None]
        t = np.clip(np.einsum("pcj,cj->pc", rel, d) / L2, 0.0, 1.0)
        closest = caps.a[None] + t[:, :, None] * d[None]
        dist2 = np.einsum("pcj,pcj->pc", points[:, None, :] - closest, points[:, None, :] - closest)
        inside |= (dist2 < caps.r[None] ** 2).any(axis=1)
    return inside


def _f64(a: FloatArray) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)
