"""PDM simulation of proposals: LQR tracking of 41 reference poses with the kinematic bicycle model.

State layout (11 columns, NAVSIM ``StateIndex``): x, y, heading (rear axle, global), vx, vy, ax, ay,
steering angle, steering rate, angular velocity, angular acceleration.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .backend import Stage
from .kinematic_bicycle import propagate
from .lqr_tracker import BatchLQRTracker, fit_profiles_compiled

STATE_SIZE = 11


def initial_state_array(rear_axle: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """(11,) start state: footprint rear axle, logged (float32) ego-frame velocity and acceleration, steering 0."""
    s = np.zeros(STATE_SIZE)
    s[0:3] = rear_axle
    s[3:5] = velocity
    s[5:7] = acceleration
    return s


def simulate_with_boxes(reference_poses: np.ndarray, start_state: np.ndarray, trig=None):
    """The compiled simulation (backend "numba") fused with the ego boxes: (P, 41, 3) global reference poses,
    (11,) start state -> states (P, 41, 11), box coordinates (P, 41, 5, 2) and the heading cosines and sines
    (P, 41) (:func:`.kernels.simulate_boxes`). ``trig``: (sin, cos) (P, 41) of the reference headings when
    already computed (:func:`.trajectory_interpolation.candidates_to_global_states` with ``return_trig``)."""
    from .kernels import simulate_boxes

    poses = np.ascontiguousarray(reference_poses, dtype=np.float64)
    v_prof, k_prof, sin, cos = fit_profiles_compiled(poses, trig)
    start = np.ascontiguousarray(start_state, dtype=np.float64)
    return simulate_boxes(poses, sin, cos, v_prof, k_prof, start)


class _NumpySimulation:
    """The simulation in numpy: the batch LQR tracker and the bicycle model, step by step (the reference)."""

    @staticmethod
    def simulate(reference_poses: np.ndarray, start_state: np.ndarray) -> np.ndarray:
        P, T, _ = reference_poses.shape
        tracker = BatchLQRTracker(reference_poses)
        out = np.empty((P, T, STATE_SIZE))
        out[:, 0] = start_state
        for t in range(1, T):
            accel, rate = tracker.command(t - 1, out[:, t - 1])
            out[:, t] = propagate(out[:, t - 1], accel, rate)
        return out


class _CompiledSimulation:
    """The simulation in one fused compiled loop over proposals and steps (:func:`simulate_with_boxes`)."""

    @staticmethod
    def simulate(reference_poses: np.ndarray, start_state: np.ndarray) -> np.ndarray:
        return simulate_with_boxes(reference_poses, start_state)[0]


#: the simulation, numpy and compiled (:class:`.backend.Stage`)
SIMULATION = Stage("simulation", numpy=_NumpySimulation, numba=_CompiledSimulation)


def simulate(reference_poses: np.ndarray, start_state: np.ndarray, backend: Optional[str] = None) -> np.ndarray:
    """(P, 41, 3) global reference poses, (11,) start state -> (P, 41, 11) simulated states. ``backend``: see
    :func:`.backend.resolve_backend` (numba: one fused compiled loop over proposals and steps)."""
    return SIMULATION(backend).simulate(reference_poses, start_state)
