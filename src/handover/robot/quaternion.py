"""Unit-quaternion orientation error (paper eq. 9-11, after Chiaverini & Siciliano [54]).

A unit quaternion ``{η, ε}`` with ``η = cos(θ/2)``, ``ε = sin(θ/2) r`` (eq. 9-10) is stored here
as ``[w, x, y, z] = [η, ε]`` (scipy's ``Rotation.as_quat`` uses ``[x, y, z, w]``: convert with
:func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`).

Eq. 11, ``e_o = η_c ε_d − η_d ε_c − ε_d × ε_c``, is the vector part of ``Q_d ⊗ Q_c⁻¹``, i.e. of the
rotation ``R_d R_cᵀ`` that takes the current orientation to the desired one, expressed in the
*base* frame. This is the sign convention of Chiaverini-Siciliano (their ``e_O = η_e ε_d −
η_d ε_e − S(ε_d) ε_e`` with ``S(a) b = a × b``); ``e_o ≈ (θ/2) r`` for small errors, with ``r``
the axis of ``R_d R_cᵀ`` in the base frame, so ``e_o`` pairs with the angular rows of a
LOCAL_WORLD_ALIGNED Jacobian and ``K e_o`` rotates the gripper toward the target.

Double cover: ``q`` and ``−q`` are the same rotation, but eq. 11 evaluated blindly gives the
error of the *long* way round (magnitude ``sin(θ'/2)`` with ``θ' = 2π − θ``, direction
reversed) when ``Q_d · Q_c < 0``. We flip ``Q_c`` in that case, so the result depends only on
the rotations, ``‖e_o‖ = sin(θ/2)`` with ``θ ∈ [0, π]`` the angle between them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from handover.robot.targets import FloatArray, as_finite_vector

__all__ = [
    "matrix_to_wxyz",
    "normalize_wxyz",
    "quaternion_angle_rad",
    "quaternion_error",
    "quaternion_error_scalar",
    "quaternion_multiply_wxyz",
    "slerp_wxyz",
    "wxyz_to_matrix",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]


def quaternion_error_scalar(
    q_desired_wxyz: Sequence[float], q_current_wxyz: Sequence[float]
) -> tuple[float, float, float, float]:
    """Eq. 11 on plain floats (the controller's fast path; inputs assumed unit and finite).

    Returns ``(ex, ey, ez, dot)`` where ``dot = |Q_d · Q_c| = cos(θ/2)`` after the
    double-cover flip.
    """
    wd, xd, yd, zd = q_desired_wxyz
    wc, xc, yc, zc = q_current_wxyz
    dot = wd * wc + xd * xc + yd * yc + zd * zc
    if dot < 0.0:
        wc, xc, yc, zc, dot = -wc, -xc, -yc, -zc, -dot
    # e_o = η_c ε_d − η_d ε_c − ε_d × ε_c
    ex = wc * xd - wd * xc - (yd * zc - zd * yc)
    ey = wc * yd - wd * yc - (zd * xc - xd * zc)
    ez = wc * zd - wd * zc - (xd * yc - yd * xc)
    return ex, ey, ez, dot


def _unit(q: ArrayLike, name: str) -> FloatArray:
    arr = np.array(as_finite_vector(q, 4, name))
    norm = float(np.sqrt(arr @ arr))
    if not norm > 1e-9:
        raise ValueError(f"{name}: zero quaternion")
    return arr / norm


def normalize_wxyz(q_wxyz: ArrayLike) -> FloatArray:
    """``q / ‖q‖`` (``ValueError`` for a wrong shape, NaN, or a zero quaternion)."""
    return _unit(q_wxyz, "q_wxyz")


def quaternion_error(q_desired_wxyz: ArrayLike, q_current_wxyz: ArrayLike) -> FloatArray:
    """Orientation error ``e_o`` (3,) of eq. 11, in the base frame; see the module docstring.

    Inputs are normalised first; the result is the same for ``q`` and ``−q`` on either side.
    """
    d = _unit(q_desired_wxyz, "q_desired_wxyz")
    c = _unit(q_current_wxyz, "q_current_wxyz")
    ex, ey, ez, _ = quaternion_error_scalar(d.tolist(), c.tolist())
    return np.array([ex, ey, ez])


def quaternion_angle_rad(q_a_wxyz: ArrayLike, q_b_wxyz: ArrayLike) -> float:
    """The rotation angle (rad, in [0, π]) between two orientations, double-cover safe."""
    a = _unit(q_a_wxyz, "q_a_wxyz")
    b = _unit(q_b_wxyz, "q_b_wxyz")
    return 2.0 * math.acos(min(1.0, abs(float(a @ b))))


def quaternion_multiply_wxyz(q_a_wxyz: ArrayLike, q_b_wxyz: ArrayLike) -> FloatArray:
    """Hamilton product ``q_a ⊗ q_b`` (rotation ``R_a R_b``), wxyz in and out."""
    w1, x1, y1, z1 = (float(v) for v in as_finite_vector(q_a_wxyz, 4, "q_a_wxyz"))
    w2, x2, y2, z2 = (float(v) for v in as_finite_vector(q_b_wxyz, 4, "q_b_wxyz"))
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def matrix_to_wxyz(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) of a 3×3 rotation matrix, with ``w ≥ 0``."""
    rot = np.array(rotation, dtype=np.float64)
    if rot.shape != (3, 3) or not np.isfinite(rot).all():
        raise ValueError(f"rotation: expected a finite 3x3 matrix, got shape {rot.shape}")
    quat = pin.Quaternion(rot)
    out = np.array([quat.w, quat.x, quat.y, quat.z])
    out /= float(np.sqrt(out @ out))
    return out if out[0] >= 0.0 else -out


def wxyz_to_matrix(q_wxyz: ArrayLike) -> FloatArray:
    """3×3 rotation matrix of a (normalised) quaternion in w, x, y, z order."""
    w, x, y, z = (float(v) for v in _unit(q_wxyz, "q_wxyz"))
    return np.asarray(pin.Quaternion(w, x, y, z).toRotationMatrix(), dtype=np.float64)


def wxyz_to_xyzw(q_wxyz: ArrayLike) -> FloatArray:
    """Reorder w, x, y, z → x, y, z, w (scipy's ``Rotation.from_quat`` order)."""
    q = as_finite_vector(q_wxyz, 4, "q_wxyz")
    return np.array([q[1], q[2], q[3], q[0]])


def xyzw_to_wxyz(q_xyzw: ArrayLike) -> FloatArray:
    """Reorder x, y, z, w (scipy's ``Rotation.as_quat`` order) → w, x, y, z."""
    q = as_finite_vector(q_xyzw, 4, "q_xyzw")
    return np.array([q[3], q[0], q[1], q[2]])


def slerp_wxyz(q_from_wxyz: ArrayLike, q_to_wxyz: ArrayLike, fraction: float) -> FloatArray:
    """Spherical interpolation, the short way round: ``fraction`` 0 → ``q_from``, 1 → ``q_to``."""
    if not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
        raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
    a = _unit(q_from_wxyz, "q_from_wxyz")
    b = _unit(q_to_wxyz, "q_to_wxyz")
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:
        out = a + fraction * (b - a)
        return out / float(np.sqrt(out @ out))
    theta = math.acos(dot)
    sin_theta = math.sin(theta)
    out = (math.sin((1.0 - fraction) * theta) / sin_theta) * a + (
        math.sin(fraction * theta) / sin_theta
    ) * b
    return out / float(np.sqrt(out @ out))
