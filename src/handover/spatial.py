"""The one vocabulary for poses, sides and small arrays, shared by every layer.

Poses
    :class:`Pose` is the one rigid-transform type of perception, planning, robot and simulation.
    A pose named ``a_T_b`` maps a point expressed in frame ``b`` to frame ``a``:
    ``p_in_a = a_T_b.apply(p_in_b)``, and ``a_T_b.compose(b_T_c)`` (or ``a_T_b @ b_T_c``) is
    ``a_T_c``. The frames are in the variable's name (``robot_T_gripper``, ``world_T_camera``,
    ``top_T_bottom``), the unit in the field's: ``translation_m`` is the origin of ``b`` in
    ``a`` (metres), ``wxyz`` and ``rotation`` are the rotation ``a_R_b`` as a unit quaternion
    (w, x, y, z; scipy's order is x, y, z, w) and as a 3×3 matrix (columns: ``b``'s axes in
    ``a``). Lengths are metres.

    The robot frame is the URDF ``base`` frame (x forward, y left, z up); camera frames follow
    K4A (x right, y down, z forward).

    A pose keeps the rotation in the form it was built from and derives the other one from it
    on first use: from a quaternion (the controller's and the planner's form, and the wire's),
    the matrix by pinocchio; from a matrix (calibration, the simulated sensors and world), the
    quaternion by scipy, with ``w ≥ 0``. Those are the conversions these paths used before they
    shared the type, so their results did not change by a bit.

    pinocchio's ``SE3`` stays the type of the kinematics (forward kinematics, Jacobians, IK,
    the grasp algebra): :meth:`Pose.from_se3` / :meth:`Pose.to_se3` convert at that edge, as
    the wire schemas do at theirs (``PoseTarget.position_in_robot_m`` and
    ``orientation_in_robot_wxyz`` are ``robot_T_gripper.translation_m`` and ``.wxyz``).

Sides and arrays
    :data:`Side` names an arm or a hand (``"left"``/``"right"``), :data:`FloatArray` is the
    float64 array alias; :func:`as_finite_vector` and :func:`as_frozen_array` are the
    validating, read-only copies the frozen value types hold.

Quaternion helpers
    All in w, x, y, z order. :func:`quaternion_error` is the orientation error of paper eq. 11;
    the ``*_scalar`` variants work on plain floats for the 1 kHz control path;
    :func:`matrices_to_wxyz` is the batched, numpy-only conversion of the simulation's hot loops.
    Matrix → quaternion thus exists in three implementations (pinocchio in
    :func:`matrix_to_wxyz`, scipy in a matrix-built :class:`Pose`, Shepperd in
    :func:`matrices_to_wxyz`) that agree to rounding but not to the bit; each path kept the one
    it used, because merging them would move the simulation's results in the last bits.

This module imports only numpy when loaded (the wire schemas import :data:`Side` from it and
must stay light); pinocchio and scipy are imported by the functions that need them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import FrozenInstanceError
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import pinocchio as pin
    from scipy.spatial.transform import Rotation

__all__ = [
    "SIDES",
    "STANDARD_GRAVITY_MPS2",
    "FloatArray",
    "Pose",
    "Side",
    "as_finite_vector",
    "as_frozen_array",
    "check_side",
    "matrices_to_wxyz",
    "matrix_to_wxyz",
    "normalize_wxyz",
    "quaternion_angle_rad",
    "quaternion_error",
    "quaternion_error_scalar",
    "quaternion_multiply_wxyz",
    "slerp_wxyz",
    "slerp_wxyz_scalar",
    "wxyz_to_matrix",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

FloatArray = NDArray[np.float64]
Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")
#: What an accelerometer at rest reads (m/s²; the conventional standard gravity).
STANDARD_GRAVITY_MPS2 = 9.80665

#: Accepted deviation of a quaternion's norm from 1 before it is renormalised.
_UNIT_TOL = 1e-2
#: Rotation matrices further than this from orthonormal are rejected, not silently fixed.
_ORTHO_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# Sides and arrays
# --------------------------------------------------------------------------------------------


def check_side(side: str) -> Side:
    """Return ``side`` typed as :data:`Side`, or raise ``ValueError`` listing the choices."""
    if side == "left":
        return "left"
    if side == "right":
        return "right"
    raise ValueError(f"invalid arm side {side!r}: expected one of {list(SIDES)}")


def as_finite_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """A read-only float64 copy of ``value`` with shape ``(size,)``; ``ValueError`` otherwise."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {arr.shape}")
    # Fast path: NaN/inf propagate into the dot product (overflow falls back to the full test).
    if not math.isfinite(arr.dot(arr)) and not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or infinity: {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def as_frozen_array(
    value: ArrayLike, shape: tuple[int, ...], name: str, dtype: Any = np.float64
) -> NDArray[Any]:
    """A private read-only copy of ``value`` as ``dtype`` with exactly ``shape``.

    ``ValueError`` naming ``name`` for another shape; the values are not checked (see
    :func:`as_finite_vector` for that).
    """
    arr = np.array(value, dtype=dtype)  # private copy, so the caller cannot mutate it later
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _as_unit_quaternion(value: ArrayLike, name: str) -> FloatArray:
    arr = as_finite_vector(value, 4, name)
    norm = math.sqrt(arr.dot(arr))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"{name}: not a unit quaternion (norm {norm:.6g})")
    if norm != 1.0:
        arr = arr / norm
        arr.flags.writeable = False
    return arr


def _check_proper_rotation(rotation: FloatArray, translation_m: FloatArray) -> None:
    """``ValueError`` unless both are finite and ``rotation`` is orthonormal with det +1."""
    # On plain floats: a handful of numpy calls on 3×3 arrays cost ten times the arithmetic,
    # and the simulation builds a few poses from matrices per sensor frame.
    r = rotation.tolist()
    values = [*r[0], *r[1], *r[2], *translation_m.tolist()]
    if not all(math.isfinite(v) for v in values):
        raise ValueError("Pose: expected a finite rotation and translation")
    (a, b, c), (d, e, f), (g, h, i) = r
    ortho_err = max(
        abs(a * a + b * b + c * c - 1.0),
        abs(d * d + e * e + f * f - 1.0),
        abs(g * g + h * h + i * i - 1.0),
        abs(a * d + b * e + c * f),
        abs(a * g + b * h + c * i),
        abs(d * g + e * h + f * i),
    )
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if ortho_err > _ORTHO_TOL or det <= 0.0:
        raise ValueError(
            "Pose: expected a proper rotation matrix (R Rᵀ = I, det R = +1); "
            f"got |R Rᵀ - I|max = {ortho_err:.2e}, det = {det:.6f}"
        )


def _wxyz_of_pinocchio_quaternion(rotation: FloatArray) -> list[float]:
    import pinocchio as pin

    quat = pin.Quaternion(rotation)
    return [quat.w, quat.x, quat.y, quat.z]


def _matrix_of_unit_wxyz(q_wxyz: FloatArray) -> FloatArray:
    """Pinocchio's matrix of a quaternion assumed unit (no renormalisation), read-only."""
    import pinocchio as pin

    w, x, y, z = (float(c) for c in q_wxyz)
    rot = np.asarray(pin.Quaternion(w, x, y, z).toRotationMatrix(), dtype=np.float64)
    rot.flags.writeable = False
    return rot


def _canonical_wxyz_of_matrix(rotation: FloatArray) -> FloatArray:
    """scipy's unit quaternion of a rotation matrix with ``w ≥ 0``, read-only."""
    from scipy.spatial.transform import Rotation

    q: FloatArray = Rotation.from_matrix(rotation).as_quat(canonical=True, scalar_first=True)
    q = q / float(np.linalg.norm(q))
    q.flags.writeable = False
    return q


# --------------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------------


class Pose:
    """A proper rigid transform ``a_T_b``: ``p_in_a = rotation @ p_in_b + translation_m``.

    Build it from a unit quaternion (``Pose(translation_m, wxyz)``, validated: finite, norm
    within 1e-2 of 1, renormalised), from a rotation matrix (:meth:`from_rotation`, validated:
    orthonormal with determinant +1 within 1e-6, never silently re-orthonormalised), from
    scipy, a rotation vector, a 4×4 matrix or a pinocchio ``SE3``. Every array it holds is a
    private read-only float64 copy, and the value cannot be changed after construction.

    Equality is exact and element-wise on ``translation_m`` and ``wxyz`` (``q`` and ``−q``
    compare unequal although they are the same rotation: use :meth:`angle_to_rad` for a
    geometric comparison).
    """

    __slots__ = ("_rotation", "translation_m", "wxyz")

    translation_m: FloatArray
    wxyz: FloatArray
    _rotation: FloatArray

    def __init__(self, translation_m: ArrayLike, wxyz: ArrayLike) -> None:
        object.__setattr__(
            self, "translation_m", as_finite_vector(translation_m, 3, "translation_m")
        )
        object.__setattr__(self, "wxyz", _as_unit_quaternion(wxyz, "wxyz"))

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def trusted(cls, translation_m: FloatArray, wxyz: FloatArray) -> Pose:
        """Build without validation or copies from read-only arrays the caller will not mutate.

        For the 1 kHz loop only (values computed from pinocchio, already finite and unit): two
        slot writes and nothing else.
        """
        obj = object.__new__(Pose)
        object.__setattr__(obj, "translation_m", translation_m)
        object.__setattr__(obj, "wxyz", wxyz)
        return obj

    @classmethod
    def identity(cls) -> Pose:
        """The identity transform (kept as a matrix)."""
        return Pose.from_rotation(np.zeros(3), np.eye(3))

    @classmethod
    def from_rotation(
        cls,
        translation_m: ArrayLike,
        rotation: ArrayLike,
        *,
        keep: Literal["matrix", "quaternion"] = "matrix",
    ) -> Pose:
        """From a translation (m) and a 3×3 rotation matrix (columns: ``b``'s axes in ``a``).

        ``keep="matrix"`` keeps the matrix as given and derives ``wxyz`` from it (scipy,
        ``w ≥ 0``). ``keep="quaternion"`` converts the matrix to a quaternion now (pinocchio,
        with the sign pinocchio gives) and keeps only that, like a pose built from a
        quaternion: its matrix is then re-derived from the quaternion, so the controller (which
        works on the quaternion) and the kinematics (on the matrix) see the same rotation.
        Raises ``ValueError`` naming the problem for a non-finite or improper matrix.
        """
        rot = as_frozen_array(rotation, (3, 3), "rotation")
        trans = as_frozen_array(translation_m, (3,), "translation_m")
        _check_proper_rotation(rot, trans)
        if keep == "quaternion":
            return Pose(trans, np.array(_wxyz_of_pinocchio_quaternion(rot)))
        if keep != "matrix":
            raise ValueError(f"keep: expected 'matrix' or 'quaternion', got {keep!r}")
        obj = object.__new__(_PoseFromMatrix)
        object.__setattr__(obj, "translation_m", trans)
        object.__setattr__(obj, "_rotation", rot)
        return obj

    @classmethod
    def from_scipy(cls, translation_m: ArrayLike, rotation: Rotation) -> Pose:
        """From a translation (m) and a scipy ``Rotation`` (kept as its matrix)."""
        return Pose.from_rotation(np.asarray(translation_m, dtype=np.float64), rotation.as_matrix())

    @classmethod
    def from_rotvec(cls, translation_m: ArrayLike, rotvec_rad: ArrayLike) -> Pose:
        """From a translation (m) and a rotation vector (axis × angle, radians)."""
        from scipy.spatial.transform import Rotation

        return Pose.from_scipy(translation_m, Rotation.from_rotvec(np.asarray(rotvec_rad, float)))

    @classmethod
    def from_homogeneous(cls, matrix: ArrayLike) -> Pose:
        """From a 4×4 homogeneous matrix whose last row is (0, 0, 0, 1)."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"expected a 4x4 homogeneous matrix, got shape {m.shape}")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
            raise ValueError(f"expected last row (0, 0, 0, 1), got {m[3].tolist()}")
        return Pose.from_rotation(m[:3, 3], m[:3, :3])

    @classmethod
    def from_se3(cls, se3: pin.SE3) -> Pose:
        """From a pinocchio ``SE3`` (its quaternion is kept)."""
        import pinocchio as pin

        x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(se3).tolist()
        return Pose(np.array([x, y, z]), np.array([qw, qx, qy, qz]))

    # -- conversion -----------------------------------------------------------------------
    @property
    def rotation(self) -> FloatArray:
        """The 3×3 rotation matrix ``a_R_b`` (read-only)."""
        try:
            return self._rotation
        except AttributeError:
            rot = _matrix_of_unit_wxyz(self.wxyz)
            object.__setattr__(self, "_rotation", rot)
            return rot

    def to_se3(self) -> pin.SE3:
        """As a fresh pinocchio ``SE3``."""
        import pinocchio as pin

        return pin.SE3(self.rotation, np.array(self.translation_m))

    def as_homogeneous(self) -> FloatArray:
        """The 4×4 homogeneous matrix (a fresh array)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    def as_scipy_rotation(self) -> Rotation:
        """The rotation part as a scipy ``Rotation``."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(self.rotation)

    @property
    def rotation_angle_rad(self) -> float:
        """Angle of the rotation part, in [0, π]."""
        return float(np.linalg.norm(self.as_scipy_rotation().as_rotvec()))

    # -- algebra --------------------------------------------------------------------------
    def apply(self, points_m: ArrayLike) -> FloatArray:
        """Map points of shape (3,) or (..., 3) from frame b to frame a."""
        p = np.asarray(points_m, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"expected points of shape (..., 3), got {p.shape}")
        out: FloatArray = p @ self.rotation.T + self.translation_m
        return out

    def apply_inverse(self, points_m: ArrayLike) -> FloatArray:
        """Map points of shape (3,) or (..., 3) from frame a to frame b (``inverse().apply``)."""
        p = np.asarray(points_m, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"expected points of shape (..., 3), got {p.shape}")
        out: FloatArray = (p - self.translation_m) @ self.rotation
        return out

    def inverse(self) -> Pose:
        """``b_T_a`` from ``a_T_b`` (keeps the matrix)."""
        rot_t = self.rotation.T
        return Pose.from_rotation(-rot_t @ self.translation_m, rot_t)

    def compose(self, other: Pose) -> Pose:
        """``a_T_b.compose(b_T_c) == a_T_c`` (apply ``other`` first; keeps the matrix)."""
        return Pose.from_rotation(
            self.rotation @ other.translation_m + self.translation_m,
            self.rotation @ other.rotation,
        )

    def __matmul__(self, other: Pose) -> Pose:
        return self.compose(other)

    def distance_to_m(self, other: Pose) -> float:
        """Euclidean distance between the two origins (m)."""
        d = self.translation_m - other.translation_m
        return math.sqrt(float(d @ d))

    def angle_to_rad(self, other: Pose) -> float:
        """Rotation angle between the two orientations (rad, in [0, π]), double-cover safe."""
        dot = abs(float(self.wxyz @ other.wxyz))
        return 2.0 * math.acos(min(1.0, dot))

    # -- value semantics ------------------------------------------------------------------
    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}: Pose is immutable")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}: Pose is immutable")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Pose):
            return NotImplemented
        return bool(
            np.array_equal(self.translation_m, other.translation_m)
            and np.array_equal(self.wxyz, other.wxyz)
        )

    def __hash__(self) -> int:
        return hash((tuple(self.translation_m.tolist()), tuple(self.wxyz.tolist())))

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickle and copy go through here (the default would assign to the frozen slots).
        return (_restore_pose, (self.translation_m, self.wxyz))

    def __repr__(self) -> str:
        return (
            f"Pose(translation_m={np.round(self.translation_m, 6).tolist()}, "
            f"wxyz={np.round(self.wxyz, 6).tolist()})"
        )


class _PoseFromMatrix(Pose):
    """A :class:`Pose` built from a rotation matrix: its quaternion is derived on first use.

    A subclass so that a pose built from a quaternion (the 1 kHz path's) keeps ``wxyz`` as a
    plain slot: an attribute that may be computed costs a property call on every read.
    """

    __slots__ = ()

    @property
    def wxyz(self) -> FloatArray:  # type: ignore[override]
        """The unit quaternion (w, x, y, z) of the matrix, ``w ≥ 0`` (read-only)."""
        try:
            q: FloatArray = _WXYZ_SLOT.__get__(self, Pose)
        except AttributeError:
            q = _canonical_wxyz_of_matrix(self._rotation)
            _WXYZ_SLOT.__set__(self, q)
        return q

    def __reduce__(self) -> tuple[Any, ...]:
        return (_restore_pose_from_matrix, (self.translation_m, self._rotation))


#: The slot that holds ``wxyz`` (the base class's member descriptor, which the subclass shadows).
_WXYZ_SLOT: Any = Pose.__dict__["wxyz"]


def _restore_pose(translation_m: FloatArray, wxyz: FloatArray) -> Pose:
    return Pose.trusted(
        as_frozen_array(translation_m, (3,), "translation_m"), as_frozen_array(wxyz, (4,), "wxyz")
    )


def _restore_pose_from_matrix(translation_m: FloatArray, rotation: FloatArray) -> Pose:
    obj = object.__new__(_PoseFromMatrix)
    object.__setattr__(obj, "translation_m", as_frozen_array(translation_m, (3,), "translation_m"))
    object.__setattr__(obj, "_rotation", as_frozen_array(rotation, (3, 3), "rotation"))
    return obj


# --------------------------------------------------------------------------------------------
# Quaternion helpers (w, x, y, z)
# --------------------------------------------------------------------------------------------


def quaternion_error_scalar(
    q_desired_wxyz: Sequence[float], q_current_wxyz: Sequence[float]
) -> tuple[float, float, float, float]:
    """Eq. 11 on plain floats (the controller's fast path; inputs assumed unit and finite).

    Returns ``(ex, ey, ez, dot)`` where ``dot = |Q_d · Q_c| = cos(θ/2)`` after the
    double-cover flip; see :func:`quaternion_error`.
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
    """Orientation error ``e_o`` (3,) of paper eq. 9-11, after Chiaverini & Siciliano [54].

    A unit quaternion ``{η, ε}`` with ``η = cos(θ/2)``, ``ε = sin(θ/2) r`` (eq. 9-10) is
    ``[w, x, y, z] = [η, ε]``. Eq. 11, ``e_o = η_c ε_d − η_d ε_c − ε_d × ε_c``, is the vector part
    of ``Q_d ⊗ Q_c⁻¹``, i.e. of the rotation ``R_d R_cᵀ`` that takes the current orientation to
    the desired one, expressed in the *base* frame (Chiaverini-Siciliano's sign convention,
    ``e_O = η_e ε_d − η_d ε_e − S(ε_d) ε_e``). ``e_o ≈ (θ/2) r`` for small errors, with ``r`` the
    axis of ``R_d R_cᵀ`` in the base frame, so ``e_o`` pairs with the angular rows of a
    LOCAL_WORLD_ALIGNED Jacobian and ``K e_o`` rotates the gripper toward the target.

    Double cover: ``q`` and ``−q`` are the same rotation, but eq. 11 evaluated blindly gives
    the error of the *long* way round when ``Q_d · Q_c < 0``; ``Q_c`` is flipped in that case,
    so ``‖e_o‖ = sin(θ/2)`` with ``θ ∈ [0, π]`` the angle between them. Inputs are normalised
    first; the result is the same for ``q`` and ``−q`` on either side.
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
    """Hamilton product ``q_a ⊗ q_b`` (rotation ``R_a R_b``), broadcasting over leading axes.

    Arithmetic only, for the simulation's hot loops: the last axis must be 4 (``ValueError``
    otherwise); NaN propagates.
    """
    a = np.asarray(q_a_wxyz)
    b = np.asarray(q_b_wxyz)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise ValueError(f"expected quaternions of shape (..., 4), got {a.shape} and {b.shape}")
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


def matrix_to_wxyz(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) of a 3×3 rotation matrix, with ``w ≥ 0`` (pinocchio)."""
    rot = np.array(rotation, dtype=np.float64)
    if rot.shape != (3, 3) or not np.isfinite(rot).all():
        raise ValueError(f"rotation: expected a finite 3x3 matrix, got shape {rot.shape}")
    out = np.array(_wxyz_of_pinocchio_quaternion(rot))
    out /= float(np.sqrt(out @ out))
    return out if out[0] >= 0.0 else -out


def matrices_to_wxyz(rotations: FloatArray) -> FloatArray:
    """(N, 3, 3) rotation matrices → (N, 4) unit quaternions with w ≥ 0 (Shepperd's method).

    numpy only and unvalidated, for the simulation's hot loops: scipy's ``Rotation`` validates
    and converts on every call, which costs more than the arithmetic for the 32 joints of a
    frame. Agrees with :func:`matrix_to_wxyz` to rounding.
    """
    R = rotations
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


def wxyz_to_matrix(q_wxyz: ArrayLike) -> FloatArray:
    """3×3 rotation matrix of a (normalised) quaternion in w, x, y, z order (pinocchio)."""
    return np.array(_matrix_of_unit_wxyz(_unit(q_wxyz, "q_wxyz")))


def wxyz_to_xyzw(q_wxyz: ArrayLike) -> FloatArray:
    """Reorder w, x, y, z → x, y, z, w (scipy's ``Rotation.from_quat`` order)."""
    q = as_finite_vector(q_wxyz, 4, "q_wxyz")
    return np.array([q[1], q[2], q[3], q[0]])


def xyzw_to_wxyz(q_xyzw: ArrayLike) -> FloatArray:
    """Reorder x, y, z, w (scipy's ``Rotation.as_quat`` order) → w, x, y, z."""
    q = as_finite_vector(q_xyzw, 4, "q_xyzw")
    return np.array([q[3], q[0], q[1], q[2]])


def slerp_wxyz(q_from_wxyz: ArrayLike, q_to_wxyz: ArrayLike, fraction: float) -> FloatArray:
    """Spherical interpolation, the short way round: ``fraction`` 0 → ``q_from``, 1 → ``q_to``.

    Near-parallel quaternions (dot > 0.9995) are interpolated linearly and renormalised.
    """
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


def slerp_wxyz_scalar(a: Sequence[float], b: Sequence[float], fraction: float) -> list[float]:
    """:func:`slerp_wxyz` on plain floats (the safety governor's 1 kHz path; unit inputs).

    Unvalidated; near-parallel quaternions are blended with weights ``1 − f`` and ``f``.
    """
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0.0:
        b = [-b[0], -b[1], -b[2], -b[3]]
        dot = -dot
    if dot > 0.9995:
        wa, wb = 1.0 - fraction, fraction
    else:
        theta = math.acos(dot)
        sin_theta = math.sin(theta)
        wa = math.sin((1.0 - fraction) * theta) / sin_theta
        wb = math.sin(fraction * theta) / sin_theta
    out = [wa * a[i] + wb * b[i] for i in range(4)]
    norm = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3])
    return [v / norm for v in out]
