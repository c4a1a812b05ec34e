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
