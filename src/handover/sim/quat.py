"""Batched quaternion helpers for the simulation's hot loops (w, x, y, z order).

scipy's Rotation validates and converts on every call, which costs more than the arithmetic
for the 32 joints of one frame; these do the arithmetic only (tests check them against scipy).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["quat_from_matrices_wxyz", "quat_multiply_wxyz"]

F = NDArray[np.float64]


def quat_from_matrices_wxyz(R: F) -> F:
    """(N, 3, 3) rotation matrices → (N, 4) unit quaternions with w ≥ 0 (Shepperd's method)."""
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((R.shape[0], 4))
    # k = 0: w largest
    s = (
        np.sqrt(
            np.maximum(1.0 + np.choose(k, [tr, 2 * m00 - tr, 2 * m11 - tr, 2 * m22 - tr]), 1e-12)
        )
        * 2
    )
    w0 = 0.25 * s
    r21, r12 = R[:, 2, 1], R[:, 1, 2]
    r02, r20 = R[:, 0, 2], R[:, 2, 0]
    r10, r01 = R[:, 1, 0], R[:, 0, 1]
    q[:, 0] = np.choose(k, [w0, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s])
    q[:, 1] = np.choose(k, [(r21 - r12) / s, w0, (r01 + r10) / s, (r02 + r20) / s])
    q[:, 2] = np.choose(k, [(r02 - r20) / s, (r01 + r10) / s, w0, (r12 + r21) / s])
    q[:, 3] = np.choose(k, [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, w0])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q


def quat_multiply_wxyz(a: F, b: F) -> F:
    """Hamilton product a ⊗ b, broadcasting over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )
