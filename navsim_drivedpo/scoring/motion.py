"""The simulation of proposals together with their ego boxes, numpy and compiled (:class:`..simulation.backend.Stage`).

Both scorers (v1.1, v2) start every proposal batch here: (P, 41, 3) global reference poses and the (11,) start
state -> simulated states (P, 41, 11), box coordinates (P, 41, 5, 2) in BBCoordsIndex order, and the cosines and
sines (P, 41) of the simulated headings that the contact search reuses.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from ..simulation.backend import Stage
from ..simulation.pdm_simulator import simulate, simulate_with_boxes
from .ego_geometry import ego_coords


class _NumpyMotion:
    @staticmethod
    def simulate_boxes(
        global_poses: np.ndarray, start_state: np.ndarray, pose_trig: Optional[tuple] = None
    ) -> Tuple[np.ndarray, np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        """The numpy simulation, then :func:`.ego_geometry.ego_coords`; ``pose_trig`` is not used."""
        states = simulate(global_poses, start_state, "numpy")
        return states, ego_coords(states), (np.cos(states[..., 2]), np.sin(states[..., 2]))


class _CompiledMotion:
    @staticmethod
    def simulate_boxes(
        global_poses: np.ndarray, start_state: np.ndarray, pose_trig: Optional[tuple] = None
    ) -> Tuple[np.ndarray, np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        """The compiled simulation fused with the boxes (:func:`..simulation.pdm_simulator.simulate_with_boxes`);
        ``pose_trig``: (sin, cos) of the reference headings when stage A computed them."""
        states, coords, cos, sin = simulate_with_boxes(global_poses, start_state, pose_trig)
        return states, coords, (cos, sin)


#: simulation + ego boxes, numpy and compiled
MOTION = Stage("simulation + boxes", numpy=_NumpyMotion, numba=_CompiledMotion)
