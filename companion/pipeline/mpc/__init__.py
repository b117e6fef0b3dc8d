"""The landing controller: MPC-NE (paper §III-B..D, eq. 13–18; DESIGN.md §4) and the paper's "standard
MPC" baseline (§IV).

Modules, by concern:

* :mod:`~companion.pipeline.mpc.types` — the interface's data types (reference, deck tilt, solution, the
  landing problem of one tick, validated inputs, the landing mode);
* :mod:`~companion.pipeline.mpc.axis` — one axis' quadratic problem (J1) and its exact solver;
* :mod:`~companion.pipeline.mpc.landing_solver` — the non-convex z axis with J2, solved with NLopt;
* :mod:`~companion.pipeline.mpc.controller` — :class:`MpcNe`: the four axes, the landing gate, the output;
* :mod:`~companion.pipeline.mpc.standard` — :class:`StandardMpc`, the baseline;
* :mod:`~companion.pipeline.mpc.response` — :class:`ResponseCompensatedMpc`, either of them flying through
  the vehicle's response model (dead time, lag, disturbance; :mod:`companion.pipeline.vehicle_response`).

All have the same :meth:`solve` (state, reference, deck tilt, landing, t_s); :func:`make_controller` gives the
daemon's one (the compensated wrapper, which also takes the state's measurement time).
"""

from __future__ import annotations

from companion.pipeline.mpc.controller import MpcNe
from companion.pipeline.mpc.landing_solver import landing_objective
from companion.pipeline.mpc.response import ResponseCompensatedMpc
from companion.pipeline.mpc.standard import StandardMpc
from companion.pipeline.mpc.types import CheckedInputs, DeckTilt, LandingMode, LandingProblem, MpcReference, MpcSolution
from companion.schema.mpc import MpcConfig

__all__ = ["CheckedInputs", "DeckTilt", "LandingMode", "LandingProblem", "MpcNe", "MpcReference", "MpcSolution",
           "ResponseCompensatedMpc", "StandardMpc", "landing_objective", "make_controller"]


def make_controller(cfg: MpcConfig) -> ResponseCompensatedMpc:
    """The controller selected by ``cfg.controller`` (MPC-NE or the "standard" baseline), flying through the
    vehicle's response model (:class:`ResponseCompensatedMpc`; a pass-through with
    ``response_compensation`` false)."""
    inner: MpcNe | StandardMpc = StandardMpc(cfg) if cfg.controller == "standard" else MpcNe(cfg)
    return ResponseCompensatedMpc(cfg, inner)
