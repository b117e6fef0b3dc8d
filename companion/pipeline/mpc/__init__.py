"""The landing controller: MPC-NE (paper §III-B..D, eq. 13–18; DESIGN.md §4) and the paper's "standard
MPC" baseline (§IV).

Modules, by concern:

* :mod:`~companion.pipeline.mpc.types` — the interface's data types (reference, deck tilt, solution, the
  landing problem of one tick, validated inputs, the landing mode);
* :mod:`~companion.pipeline.mpc.axis` — one axis' quadratic problem (J1) and its exact solver;
* :mod:`~companion.pipeline.mpc.landing_solver` — the non-convex z axis with J2, solved with NLopt;
* :mod:`~companion.pipeline.mpc.controller` — :class:`MpcNe`: the four axes, the landing gate, the output;
* :mod:`~companion.pipeline.mpc.standard` — :class:`StandardMpc`, the baseline.

Both controllers have the same :meth:`solve` (state, reference, deck tilt, landing, t_s).
"""

from __future__ import annotations

from companion.pipeline.mpc.controller import MpcNe
from companion.pipeline.mpc.landing_solver import landing_objective
from companion.pipeline.mpc.standard import StandardMpc
from companion.pipeline.mpc.types import CheckedInputs, DeckTilt, LandingMode, LandingProblem, MpcReference, MpcSolution
from companion.schema.mpc import MpcConfig

__all__ = ["CheckedInputs", "DeckTilt", "LandingMode", "LandingProblem", "MpcNe", "MpcReference", "MpcSolution",
           "StandardMpc", "landing_objective", "make_controller"]


def make_controller(cfg: MpcConfig) -> MpcNe | StandardMpc:
    """The controller selected by ``cfg.controller``: MPC-NE or the "standard" baseline (same solve())."""
    if cfg.controller == "standard":
        return StandardMpc(cfg)
    return MpcNe(cfg)
