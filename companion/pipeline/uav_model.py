"""UAV prediction model of MPC-NE (paper §III-B, eq. 13–15; DESIGN.md §4) and its lifted form.

Model (world frame PX4 local NED; metres, seconds, radians):

    x^(k+1) = D x^(k) + E u^(k)                                     (paper eq. 13)
    D = I4 ⊗ [[1, Δ, Δ²/2], [0, 1, Δ], [0, 0, 1]]                      (eq. 14)
    E = I4 ⊗ [Δ³/6, Δ²/2, Δ]ᵀ                                         (eq. 15)

State x (12,) = [x, vx, ax, y, vy, ay, z, vz, az, ψ, ψ̇, ψ̈] (position / velocity / acceleration per axis,
heading ψ last), input u (4,) = jerk per axis [m/s³, m/s³, m/s³, rad/s³], Δ = 0.01 s.

Horizon convention (paper eq. 16 constraints): states x_1..x_Mp are predicted from x_0 with
x_m = D x_{m-1} + E u_m for m ≤ Mc and x_m = D x_{m-1} + E u_Mc for m > Mc (the last of the Mc
decision inputs is held until the end of the prediction horizon Mp).  So the first decision input u_1
drives x_0 → x_1 (the state 0.01 s ahead).

Because the four axes are decoupled and identical, the lifted prediction is built for one axis:

    X = F x0_axis + G U,   X = [p_1..p_Mp, v_1..v_Mp, a_1..a_Mp] (3·Mp,),   U = [u_1..u_Mc] (Mc,)

F (3Mp × 3) and G (3Mp × Mc) are built once per (Δ, Mp, Mc) and cached (:func:`lifted_axis`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

AXES = ("x", "y", "z", "heading")
"""Axis order of the 12-state vector (3 states per axis)."""

STATE_SIZE = 12
INPUT_SIZE = 4


def axis_matrices(step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis of eq. 14–15: A (3×3) and B (3,) for a jerk-driven triple integrator with step Δ = ``step_s``."""
    d = float(step_s)
    a = np.array([[1.0, d, d * d / 2.0], [0.0, 1.0, d], [0.0, 0.0, 1.0]])
    b = np.array([d**3 / 6.0, d * d / 2.0, d])
    return a, b


def model_matrices(step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Full model of eq. 13–15: D = I4 ⊗ A (12×12), E = I4 ⊗ B (12×4)."""
    a, b = axis_matrices(step_s)
    return np.kron(np.eye(4), a), np.kron(np.eye(4), b.reshape(3, 1))


@dataclass(frozen=True)
class LiftedAxis:
    """Lifted prediction of one axis over the horizon: X = F x0 + G U (see the module docstring).

    Row blocks of X: positions ``[0:Mp]``, velocities ``[Mp:2Mp]``, accelerations ``[2Mp:3Mp]`` at steps
    m = 1..Mp.  ``step_s`` Δ, ``prediction_steps`` Mp, ``control_steps`` Mc.
    """

    step_s: float
    prediction_steps: int
    control_steps: int
    F: np.ndarray
    G: np.ndarray

    def predict(self, x0_axis: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Stacked prediction X (3Mp,) for an initial axis state (3,) and Mc inputs."""
        return self.F @ np.asarray(x0_axis, float) + self.G @ np.asarray(u, float)


@lru_cache(maxsize=16)
def lifted_axis(step_s: float, prediction_steps: int, control_steps: int) -> LiftedAxis:
    """Build (once per configuration, cached) the lifted matrices F, G of one axis.

    Column j of G is the response to a unit input at step j+1; the last column (u_Mc) acts on every step
    from Mc to Mp (input held after the control horizon).
    """
    mp, mc = int(prediction_steps), int(control_steps)
    if mp < 1 or not 1 <= mc <= mp:
        raise ValueError(f"need 1 <= control_steps ({mc}) <= prediction_steps ({mp})")
    a, b = axis_matrices(step_s)
    # Powers A^m for m = 0..mp and impulse responses A^(m-1) B.
    powers = np.empty((mp + 1, 3, 3))
    powers[0] = np.eye(3)
    for m in range(1, mp + 1):
        powers[m] = a @ powers[m - 1]
    impulse = powers[:mp] @ b  # impulse[k] = A^k B, shape (mp, 3)
    # State at step m (1-based) from x0: A^m x0.
    f_blocks = powers[1:]  # (mp, 3, 3)
    # Response at step m to u at step j (1-based, j <= m): A^(m-j) B.  Input j = Mc is held for j in Mc..Mp.
    g = np.zeros((mp, 3, mc))
    for m in range(1, mp + 1):
        for j in range(1, min(m, mc - 1) + 1):
            g[m - 1, :, j - 1] = impulse[m - j]
        if m >= mc:
            # Sum of A^(m-j) B for j = Mc..m.
            g[m - 1, :, mc - 1] = impulse[: m - mc + 1].sum(axis=0)
    # Reorder rows to [p_1..p_Mp, v_1..v_Mp, a_1..a_Mp].
    F = np.concatenate([f_blocks[:, i, :] for i in range(3)], axis=0)
    G = np.concatenate([g[:, i, :] for i in range(3)], axis=0)
    F.setflags(write=False)
    G.setflags(write=False)
    return LiftedAxis(float(step_s), mp, mc, F, G)


def expand_inputs(u: np.ndarray, prediction_steps: int) -> np.ndarray:
    """Mc decision inputs (Mc, ...) → the Mp applied inputs u_1..u_Mp (the last one held after Mc)."""
    u = np.asarray(u, float)
    mc = u.shape[0]
    if prediction_steps <= mc:
        return u[:prediction_steps].copy()
    tail = np.repeat(u[-1:], prediction_steps - mc, axis=0)
    return np.concatenate([u, tail], axis=0)


def simulate(x0: np.ndarray, u: np.ndarray, step_s: float, prediction_steps: int) -> np.ndarray:
    """Step eq. 13 forward: states x_0..x_Mp (Mp+1, 12) from x0 (12,) and Mc inputs u (Mc, 4).

    This is the plain recursion (independent of the lifted matrices) used to report predicted trajectories
    and as a check of :func:`lifted_axis`.
    """
    d, e = model_matrices(step_s)
    applied = expand_inputs(u, prediction_steps)
    out = np.empty((prediction_steps + 1, STATE_SIZE))
    out[0] = np.asarray(x0, float)
    for m in range(prediction_steps):
        out[m + 1] = d @ out[m] + e @ applied[m]
    return out


def axis_slice(axis: int) -> slice:
    """Slice of the 12-state vector holding axis ``axis`` (0 x, 1 y, 2 z, 3 heading)."""
    return slice(3 * axis, 3 * axis + 3)
