"""The "standard MPC" baseline of the paper's comparison (§IV): MPC-NE's J1 controller with J2 off.

Frames and units as in :mod:`companion.pipeline.mpc.controller`.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.mpc.controller import MpcNe
from companion.pipeline.mpc.types import DeckTilt, LandingMode, MpcReference, MpcSolution
from companion.schema.mpc import MpcConfig


class StandardMpc:
    """The paper's comparison baseline, "standard MPC" (§IV): the same J1 controller with J2 off, which waits
    at the hold height and then descends onto the deck after a delay drawn uniformly from
    [``standard_delay_min_s``, ``standard_delay_max_s``] (numpy ``default_rng(standard_seed)``; one draw per
    landing attempt), ignoring the deck tilt.

    The delay is counted from the first tick at which the landing gate (x/y error, horizontal speed) is
    open, with the ``t_s`` given to :meth:`solve` (or ``control_period_s`` per call when none is given).
    """

    name = "standard"

    def __init__(self, cfg: MpcConfig):
        self.cfg = cfg
        self.core = MpcNe(cfg)
        self.rng = np.random.default_rng(cfg.standard_seed)
        self.reset()

    def reset(self) -> None:
        self.core.reset()
        self.delay_s: float | None = None
        self._elapsed_s = 0.0
        self._last_t: float | None = None
        self._descending = False

    def solve(self, state: np.ndarray, reference: MpcReference, deck: DeckTilt | None, landing: bool,
              t_s: float | None = None) -> MpcSolution:
        checked = self.core.check_inputs(state, reference, landing, t_s)
        if isinstance(checked, MpcSolution):
            return checked
        x0, pos = checked.state, checked.position_ned_m
        cfg = self.cfg
        if not landing:
            self.delay_s, self._elapsed_s, self._last_t, self._descending = None, 0.0, None, False
            return self.core.solve_checked(checked, LandingMode.OFF)
        dt = cfg.control_period_s
        if t_s is not None:
            dt = 0.0 if self._last_t is None else max(float(t_s) - self._last_t, 0.0)
            self._last_t = float(t_s)
        if reference.committed:
            self._descending = True  # a committed descent is never held (MpcReference.committed)
        if not self._descending:
            err = math.hypot(x0[0] - pos[0], x0[3] - pos[1])
            speed = math.hypot(x0[1], x0[4])
            gate = err <= cfg.landing_xy_error_max_m and speed <= cfg.landing_horizontal_speed_max_m_s
            if self.delay_s is None and gate:
                self.delay_s = float(self.rng.uniform(cfg.standard_delay_min_s, cfg.standard_delay_max_s))
                self._elapsed_s = 0.0
            elif self.delay_s is not None:
                self._elapsed_s += dt
            if self.delay_s is not None and self._elapsed_s >= self.delay_s:
                self._descending = True
        mode = LandingMode.DESCEND if self._descending else LandingMode.HOLD
        return self.core.solve_checked(checked, mode)
