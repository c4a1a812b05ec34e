"""Occlusion geometry: rays against capsules and oriented boxes.

Every test runs on both implementations (the ``geometry`` fixture): numpy, the specification,
and :mod:`handover._fastgeom`, the compiled one the simulation takes when it is built.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handover.sim import geometry as geometry_module
from handover.sim.fast_arm import compiled_step_error
from handover.sim.geometry import Boxes, Capsules, cast_rays, points_inside

ORIGIN = np.zeros(3)
NO_CAPS, NO_BOXES = Capsules.empty(), Boxes.empty()


def capsule(a, b, r: float) -> Capsules:
    return Capsules(np.array([a], float), np.array([b], float), np.array([r], float))


def box(center, half, rotation=None) -> Boxes:
    R = np.eye(3) if rotation is None else np.asarray(rotation, float)
    return Boxes(np.array([center], float), R[None], np.array([half], float))


BAR = capsule((1.0, -1.0, 0.0), (1.0, 1.0, 0.0), 0.1)  # along y through x = 1
WALL = box((1.0, 0.0, 0.0), (0.1, 0.5, 0.5))  # x from 0.9 to 1.1


@pytest.fixture(autouse=True, params=["numpy", "compiled"])
def geometry(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """The default path of cast_rays / points_inside, set to each implementation in turn."""
    if request.param == "numpy":
        monkeypatch.setattr(geometry_module, "_compiled", None)
    elif not geometry_module.compiled_geometry():
        pytest.skip("handover._fastgeom is not built")
    return str(request.param)


# -- capsules -------------------------------------------------------------------------------------


def test_ray_through_a_capsule_hits_at_closest_approach_minus_radius() -> None:
    hits = cast_rays(ORIGIN, np.array([[2.0, 0.0, 0.0], [2.0, 1.5, 0.0]]), BAR, NO_BOXES)
    assert hits.blocked.tolist() == [True, True]
    assert hits.first_hit_m[0] == pytest.approx(0.9)  # closest approach at x = 1, minus r


@pytest.mark.parametrize(
    "target",
    [
        (0.5, 0.0, 0.0),  # stops short of the capsule
        (2.0, 0.0, 0.5),  # passes 0.2425 m from the axis
        (-2.0, 0.0, 0.0),  # the other way
        (2.0, 2.5, 0.0),  # past the end: 0.156 m from the end point (1, 1, 0)
    ],
)
def test_rays_missing_a_capsule(target) -> None:
    hits = cast_rays(ORIGIN, np.array([target], float), BAR, NO_BOXES)
    assert not hits.blocked[0] and hits.first_hit_m[0] == np.inf


def test_capsule_end_cap_is_round() -> None:
    # the ray to (2, 2.5, 0) passes 0.156 m from the end point (1, 1, 0): a 0.2 m cap hits it
    fat = capsule((1.0, -1.0, 0.0), (1.0, 1.0, 0.0), 0.2)
    assert cast_rays(ORIGIN, np.array([[2.0, 2.5, 0.0]]), fat, NO_BOXES).blocked[0]


def test_sphere_capsule_blocks_a_ray_through_its_centre() -> None:
    sphere = capsule((1.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.1)
    hits = cast_rays(ORIGIN, np.array([[2.0, 0.0, 0.0]]), sphere, NO_BOXES)
    assert hits.blocked[0]
    assert hits.first_hit_m[0] == pytest.approx(0.9)


def test_ignore_mask_skips_a_capsule_for_chosen_rays() -> None:
    targets = np.array([[2.0, 0.0, 0.0], [2.0, 0.1, 0.0]])
    ignore = np.array([[True], [False]])
    hits = cast_rays(ORIGIN, targets, BAR, NO_BOXES, ignore=ignore)
    assert hits.blocked.tolist() == [False, True]


def test_end_margin_shortens_rays_into_capsules() -> None:
    target = np.array([[1.05, 0.0, 0.0]])  # a joint inside the capsule
    assert cast_rays(ORIGIN, target, BAR, NO_BOXES).blocked[0]
    # ends 5 cm from the axis: still inside
    assert cast_rays(ORIGIN, target, BAR, NO_BOXES, end_margin_m=0.1).blocked[0]
    assert not cast_rays(ORIGIN, target, BAR, NO_BOXES, end_margin_m=0.2).blocked[0]  # 15 cm


# -- boxes ----------------------------------------------------------------------------------------


def test_ray_into_a_box_hits_at_its_face() -> None:
    targets = np.array([[2.0, 0.0, 0.0], [2.0, 0.9, 0.0], [2.0, 1.2, 0.0]])
    hits = cast_rays(ORIGIN, targets, NO_CAPS, WALL)
    assert hits.blocked.tolist() == [True, True, False]
    assert hits.first_hit_m[0] == pytest.approx(0.9)
    # enters the face x = 0.9 at y = 0.405: |(0.9, 0.405, 0)| = √0.974025
    assert hits.first_hit_m[1] == pytest.approx(np.sqrt(0.974025))


def test_rotated_box_is_hit_at_its_corner() -> None:
    R = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    diamond = box((1, 0, 0), (0.1, 0.1, 0.1), R)
    hits = cast_rays(ORIGIN, np.array([[2.0, 0.0, 0.0]]), NO_CAPS, diamond)
    assert hits.blocked[0]
    assert hits.first_hit_m[0] == pytest.approx(1.0 - 0.1 * np.sqrt(2))
    # a parallel ray 0.15 m to the side passes the diamond's corner (half-diagonal 0.1414 m)
    off = cast_rays(
        np.array([0.0, 0.15, 0.0]),
        np.array([[2.0, 0.15, 0.0]]),
        NO_CAPS,
        box((1, 0, 0), (0.1, 0.1, 0.1), R),
    )
    assert not off.blocked[0]


def test_ray_parallel_to_a_face_outside_misses_inside_hits() -> None:
    out = cast_rays(np.array([0.0, 0.6, 0.0]), np.array([[2.0, 0.6, 0.0]]), NO_CAPS, WALL)
    assert not out.blocked[0]
    inside = cast_rays(np.array([0.0, 0.4, 0.0]), np.array([[2.0, 0.4, 0.0]]), NO_CAPS, WALL)
    assert inside.blocked[0] and inside.first_hit_m[0] == pytest.approx(0.9)


def test_origin_inside_a_box_is_blocked_at_zero() -> None:
    hits = cast_rays(np.array([1.0, 0.0, 0.0]), np.array([[3.0, 0.0, 0.0]]), NO_CAPS, WALL)
    assert hits.blocked[0] and hits.first_hit_m[0] == 0.0


def test_box_behind_the_origin_does_not_block() -> None:
    hits = cast_rays(np.array([2.0, 0.0, 0.0]), np.array([[3.0, 0.0, 0.0]]), NO_CAPS, WALL)
    assert not hits.blocked[0]


def test_end_margin_shortens_rays_into_boxes() -> None:
    target = np.array([[0.95, 0.0, 0.0]])  # 5 cm past the face at 0.9
    assert cast_rays(ORIGIN, target, NO_CAPS, WALL).blocked[0]
    assert cast_rays(ORIGIN, target, NO_CAPS, WALL, end_margin_m=0.04).blocked[0]
    assert not cast_rays(ORIGIN, target, NO_CAPS, WALL, end_margin_m=0.06).blocked[0]


def test_first_hit_is_the_nearest_occluder() -> None:
    targets = np.array([[3.0, 0.0, 0.0], [3.0, 1.8, 0.0]])  # the second passes over the wall
    far_bar = capsule((1.5, -1.0, 0.0), (1.5, 1.0, 0.0), 0.1)
    hits = cast_rays(ORIGIN, targets, far_bar, WALL)
    assert hits.blocked.tolist() == [True, True]
    assert hits.first_hit_m[0] == pytest.approx(0.9)  # the wall before the bar
    # crosses the bar's axis at (1.5, 0.9, 0): depth = distance there minus the radius
    assert hits.first_hit_m[1] == pytest.approx(np.hypot(1.5, 0.9) - 0.1, abs=1e-9)


def test_no_occluders_and_no_rays() -> None:
    hits = cast_rays(ORIGIN, np.array([[1.0, 0.0, 0.0]]), NO_CAPS, NO_BOXES)
    assert hits.blocked.tolist() == [False] and hits.first_hit_m.tolist() == [np.inf]
    empty = cast_rays(ORIGIN, np.zeros((0, 3)), BAR, WALL)
    assert empty.blocked.shape == (0,)


def _seg_point_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    t = np.clip((p - a) @ d / max(float(d @ d), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


vec = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5))


@settings(max_examples=80, deadline=None)
@given(a=vec, b=vec, r=st.floats(0.02, 0.4), target=vec)
def test_capsule_hits_match_brute_force(a, b, r, target) -> None:
    a, b, target = np.array(a), np.array(b), np.array(target) + np.array([3.0, 0.0, 0.0])
    assume(np.linalg.norm(b - a) > 0.01)  # proper capsules (see the sphere case above)
    assume(min(np.linalg.norm(a), np.linalg.norm(b)) > r + 0.01)  # origin outside
    s = np.linspace(0.0, 1.0, 4001)
    dist = _seg_point_dist(s[:, None] * target, a, b)
    assume(abs(float(dist.min()) - r) > 2e-3)  # not grazing
    hits = cast_rays(ORIGIN, target[None], capsule(a, b, r), NO_BOXES)
    assert hits.blocked[0] == bool(dist.min() < r)


@settings(max_examples=80, deadline=None)
@given(
    center=vec,
    half=st.tuples(st.floats(0.05, 0.5), st.floats(0.05, 0.5), st.floats(0.05, 0.5)),
    rotvec=vec,
    target=vec,
)
def test_box_hits_match_brute_force(center, half, rotvec, target) -> None:
    c, h = np.array(center) + np.array([1.5, 0.0, 0.0]), np.array(half)
    R = Rotation.from_rotvec(rotvec).as_matrix()
    target = np.array(target) + np.array([3.0, 0.0, 0.0])
    b = box(c, h, R)
    assume(not points_inside(ORIGIN[None], NO_CAPS, b)[0])
    s = np.linspace(0.0, 1.0, 4001)
    pts = s[:, None] * target
    inside = points_inside(pts, NO_CAPS, b)
    hits = cast_rays(ORIGIN, target[None], NO_CAPS, b)
    if inside.any():
        assert hits.blocked[0]
        first = float(np.linalg.norm(pts[np.argmax(inside)]))
        step = float(np.linalg.norm(target)) / 4000
        assert first - step - 1e-9 <= hits.first_hit_m[0] <= first + 1e-9
    elif hits.blocked[0]:
        # the analytic test may find a chord thinner than the sampling; it must be real
        u = target / np.linalg.norm(target)
        local = R.T @ (u * (hits.first_hit_m[0] + 1e-12) - c)
        assert np.all(np.abs(local) <= h + 1e-6)


# -- points_inside --------------------------------------------------------------------------------


def test_points_inside_boxes_and_capsules() -> None:
    R = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    boxes = box((1.0, 0.0, 0.0), (0.1, 0.1, 0.1), R)
    caps = capsule((0.0, 2.0, 0.0), (0.0, 3.0, 0.0), 0.1)
    pts = np.array(
        [
            [1.0, 0.0, 0.0],  # box centre
            [1.0 + 0.1 * np.sqrt(2) - 1e-6, 0.0, 0.0],  # just inside the rotated corner
            [1.1, 0.1, 0.0],  # inside the axis-aligned extent but outside the rotated box
            [0.0, 2.5, 0.09],  # inside the capsule body
            [0.0, 3.09, 0.0],  # inside the end cap
            [0.0, 3.0, 0.11],  # just outside the end cap
            [0.0, 1.85, 0.0],  # beyond the other end
        ]
    )
    assert points_inside(pts, caps, boxes).tolist() == [True, True, False, True, True, False, False]
    assert points_inside(pts, NO_CAPS, NO_BOXES).tolist() == [False] * len(pts)


# -- the compiled implementation against numpy's --------------------------------------------------


def _random_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, Capsules, Boxes]:
    """A sensor, 60 rays and a clutter of capsules and boxes the rays pass near and through,
    with the degenerate cases: a zero-length capsule, a box face through the origin's plane,
    rays along a box axis, a target at the origin."""
    origin = rng.uniform(-0.2, 0.2, 3)
    targets = rng.uniform(-1.0, 1.0, (60, 3)) + np.array([2.0, 0.0, 0.0])
    targets[0] = origin  # zero-length ray
    targets[1] = origin + np.array([1.0, 0.0, 0.0])  # along the axis-aligned box's x
    n_c = 12
    a = rng.uniform(-0.8, 0.8, (n_c, 3)) + np.array([1.2, 0.0, 0.0])
    b = a + rng.normal(0.0, 0.3, (n_c, 3))
    b[0] = a[0]  # a sphere
    caps = Capsules(a, b, rng.uniform(0.02, 0.2, n_c))
    n_b = 4
    R = Rotation.from_rotvec(rng.normal(0.0, 1.0, (n_b, 3))).as_matrix()
    R[0] = np.eye(3)
    centers = rng.uniform(-0.6, 0.6, (n_b, 3)) + np.array([1.4, 0.0, 0.0])
    centers[0] = np.array([1.4, origin[1] + 0.3, origin[2]])  # its face y = origin's y
    half = rng.uniform(0.05, 0.4, (n_b, 3))
    half[0, 1] = 0.3
    return origin, targets, caps, Boxes(centers, R, half)


@pytest.mark.parametrize("seed", range(40))
def test_compiled_rays_and_points_are_numpys(geometry: str, seed: int) -> None:
    if geometry == "numpy":
        pytest.skip("compares the compiled implementation with numpy's")
    rng = np.random.default_rng(seed)
    origin, targets, caps, boxes = _random_scene(rng)
    ignore = rng.random((len(targets), len(caps))) < 0.2
    for margin in (0.0, 0.02, 0.5):
        for msk in (None, ignore):
            for c, bx in ((caps, boxes), (caps, NO_BOXES), (NO_CAPS, boxes)):
                ref = cast_rays(origin, targets, c, bx, msk, margin, compiled=False)
                got = cast_rays(origin, targets, c, bx, msk, margin, compiled=True)
                assert np.array_equal(got.blocked, ref.blocked)
                # equal but for BLAS's last bits in numpy's ray-capsule products
                np.testing.assert_allclose(got.first_hit_m, ref.first_hit_m, rtol=0, atol=1e-12)
    pts = np.vstack([targets, rng.uniform(-0.5, 0.5, (200, 3)) + np.array([1.3, 0.0, 0.0])])
    for c, bx in ((caps, boxes), (caps, NO_BOXES), (NO_CAPS, boxes), (NO_CAPS, NO_BOXES)):
        assert np.array_equal(
            points_inside(pts, c, bx, compiled=True), points_inside(pts, c, bx, compiled=False)
        )


def test_compiled_geometry_says_when_it_is_not_built(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(geometry_module, "_compiled", None)
    with pytest.raises(RuntimeError, match="_fastgeom is not built"):
        cast_rays(ORIGIN, np.array([[1.0, 0.0, 0.0]]), BAR, WALL, compiled=True)
    with pytest.raises(RuntimeError, match="_fastgeom is not built"):
        points_inside(ORIGIN[None], BAR, WALL, compiled=True)
    assert not cast_rays(ORIGIN, np.array([[0.5, 0.0, 0.0]]), BAR, WALL).blocked[0]


def test_compiled_geometry_is_built_wherever_the_compiled_arm_step_is() -> None:
    """The same CMake sub-project builds both: a skip above cannot hide a broken build."""
    if compiled_step_error() is not None:
        pytest.skip(f"the compiled arm step is not built either: {compiled_step_error()}")
    assert geometry_module._load_compiled() is not None


def test_compiled_geometry_rejects_mis_shaped_arrays(geometry: str) -> None:
    if geometry == "numpy":
        pytest.skip("the compiled module's own argument checks")
    fast = geometry_module._compiled
    assert fast is not None
    z3, z1, r0 = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3, 3))
    with pytest.raises(ValueError, match="targets must be"):
        fast.first_hits(ORIGIN, np.zeros((2, 2)), z3, z3, z1, None, z3, r0, z3, 0.0)
    with pytest.raises(ValueError, match="ignore must be"):
        fast.first_hits(
            ORIGIN, np.ones((2, 3)), BAR.a, BAR.b, BAR.r, np.zeros((3, 1), bool),
            z3, r0, z3, 0.0,
        )  # fmt: skip
