"""Type stub of the compiled module (src/handover/_fastgeom.cpp); see handover.sim.geometry."""

import numpy as np
from numpy.typing import NDArray

def first_hits(
    origin: NDArray[np.float64],
    targets: NDArray[np.float64],
    caps_a: NDArray[np.float64],
    caps_b: NDArray[np.float64],
    caps_r: NDArray[np.float64],
    ignore: NDArray[np.bool_] | None,
    box_center: NDArray[np.float64],
    box_rotation: NDArray[np.float64],
    box_half: NDArray[np.float64],
    end_margin_m: float,
) -> NDArray[np.float64]: ...
def inside(
    points: NDArray[np.float64],
    caps_a: NDArray[np.float64],
    caps_b: NDArray[np.float64],
    caps_r: NDArray[np.float64],
    box_center: NDArray[np.float64],
    box_rotation: NDArray[np.float64],
    box_half: NDArray[np.float64],
) -> NDArray[np.bool_]: ...
def receiver_joints(
    axes: NDArray[np.float64],
    posture: NDArray[np.float64],
    trunk_idx: NDArray[np.int64],
    trunk_coef: NDArray[np.float64],
    leg_idx: NDArray[np.int64],
    leg_coef: NDArray[np.float64],
    arms: NDArray[np.int64],
    chain_parents: NDArray[np.int64],
    chain_children: NDArray[np.int64],
    chain_from_pelvis: NDArray[np.bool_],
    lengths: NDArray[np.float64],
    palm_down: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
def sensor_visibility(
    cam_t: NDArray[np.float64],
    cam_R: NDArray[np.float64],
    joints: NDArray[np.float64],
    traced: NDArray[np.int64],
    hand_like: NDArray[np.int64],
    rim: NDArray[np.float64],
    hand_radius: float,
    view: NDArray[np.float64],
    occ_a: NDArray[np.float64],
    occ_b: NDArray[np.float64],
    occ_r: NDArray[np.float64],
    body_a: NDArray[np.float64],
    body_b: NDArray[np.float64],
    body_r: NDArray[np.float64],
    ignore_body: NDArray[np.bool_],
    box_center: NDArray[np.float64],
    box_rotation: NDArray[np.float64],
    box_half: NDArray[np.float64],
    owners: NDArray[np.int64],
    end_margin_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]: ...
