"""Data types of the MPC-NE interface (paper §III-B..D; DESIGN.md §4): the reference, the deck-tilt forecast
on the controller's grid, one solve's result and the z-axis landing problem of one tick.

Frames and units: world = PX4 local NED (x north, y east, z down), metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class LandingMode(str, Enum):
    """What the z axis does in one solve: ``OFF`` (no landing: z tracks the reference), ``HOLD`` (landing
    requested, J2 not allowed yet: held at least h_d + margin above the deck), ``J2`` (landing objective on)
    and ``DESCEND`` (blind descent onto the deck, J2 off: the standard baseline)."""

    OFF = "off"
    HOLD = "hold"
    J2 = "j2"
    DESCEND = "descend"


@dataclass(frozen=True)
class MpcReference:
    """Where to go: position (NED, m), heading ψ* (rad, the tag's yaw), deck height (NED z of the pad, m).

    The height above the deck used by J2 is z̃ = ``deck_z_ned_m`` − z (≥ 0 above the deck).

    ``committed``: the mission has committed the descent (below its committed height): the landing gate is held
    open, so that an x/y error or horizontal speed above the gate's thresholds this close to the deck never
    turns the descent into a hold (a climb to the waiting region) — the descent lands, off-centre if it must."""

    position_ned_m: np.ndarray
    heading_rad: float
    deck_z_ned_m: float
    committed: bool = False


@dataclass(frozen=True)
class DeckTilt:
    """Deck roll b4 and pitch b5 (rad) on a uniform grid k·``step_s`` (s) starting at the solve time, and
    optionally the deck heave ``heave_m`` (NED z of the pad centre, m) on the same grid.

    The MPC reads it at t + mΔ, m = 1..Mp, by linear interpolation; beyond the last sample the last value
    is held (and before the first, the first).  ``ready`` carries the forecaster's readiness: J2 is never
    switched on with a forecast that is not ready.  The heave (when given and finite) lets the controller
    plan the z axis relative to the moving deck (:mod:`companion.pipeline.mpc.response`).
    ``trusted_horizon_s`` (s, None = the whole horizon): J2 counts only the steps mΔ ≤ trusted_horizon_s, the
    lead times over which the forecast's measured error is acceptable (:mod:`companion.pipeline.forecast_quality`);
    0 switches J2's tilt weight off while keeping the landing objective's other terms.
    """

    step_s: float
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    ready: bool = True
    heave_m: np.ndarray | None = None
    trusted_horizon_s: float | None = None

    @classmethod
    def from_forecast(cls, forecast, t_s: float | None = None, step_s: float = 0.01, steps: int = 101,
                      trusted_horizon_s: float | None = None) -> "DeckTilt":
        """Resample a :class:`companion.messages.DeckForecast` onto the grid t_s + k·step_s, k = 0..steps−1.

        ``t_s`` is the solve time (default: the forecast's ``t0_s``).  The forecast may start slightly before
        ``t_s`` and have any step: values are interpolated linearly in time; outside the forecast the end value
        is held (so a forecast shorter than the horizon holds its last value — the deck is assumed to stay as
        last predicted, which keeps J2 conservative when the last predicted tilt is large).
        """
        roll = np.asarray(forecast.roll_rad, dtype=float)
        pitch = np.asarray(forecast.pitch_rad, dtype=float)
        ready = bool(forecast.ready)
        if roll.size == 0 or roll.shape != pitch.shape:
            return cls(step_s, np.full(steps, np.nan), np.full(steps, np.nan), False)
        t0 = float(forecast.t0_s) if t_s is None else float(t_s)
        src = float(forecast.t0_s) + float(forecast.step_s) * np.arange(roll.size)
        grid = t0 + step_s * np.arange(steps)
        heave = None
        if forecast.heave_m is not None:
            h = np.asarray(forecast.heave_m, dtype=float)
            if h.shape == roll.shape and np.isfinite(h).all():
                heave = np.interp(grid, src, h)
        return cls(step_s, np.interp(grid, src, roll), np.interp(grid, src, pitch), ready, heave, trusted_horizon_s)

    def sample(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Roll and pitch (rad) at times after the solve time (s), interpolated, end values held."""
        roll = np.asarray(self.roll_rad, dtype=float)
        pitch = np.asarray(self.pitch_rad, dtype=float)
        src = self.step_s * np.arange(roll.size)
        return np.interp(times_s, src, roll), np.interp(times_s, src, pitch)

    def sample_heave(self, times_s: np.ndarray) -> np.ndarray | None:
        """Deck heave (NED z, m) at times after the solve time (s), or None when not given / not finite."""
        if self.heave_m is None:
            return None
        h = np.asarray(self.heave_m, dtype=float)
        if h.ndim != 1 or h.size < 2 or not np.isfinite(h).all():
            return None
        return np.interp(times_s, self.step_s * np.arange(h.size), h)


@dataclass(frozen=True)
class MpcSolution:
    """One solve: the setpoint (NED velocity m/s, yaw rate rad/s), the plan and how it was found.

    ``predicted_states`` (Mp+1, 12) starts with the given state; ``inputs`` (Mc, 4) are the jerks.
    ``j1`` includes the soft-limit penalties of all four axes, ``j2`` is the landing term (0 while off), ``j3``
    the contact term of :mod:`companion.pipeline.mpc.landing_solver` (0 while J2 is off).
    ``iterations`` counts objective evaluations (NLopt) plus active-set iterations.  ``ok`` is false on the
    fallback, whose reason is ``fallback_reason``.  ``landing_active`` tells whether J2 was on.
    """

    velocity_ned_m_s: np.ndarray
    yaw_rate_rad_s: float
    predicted_states: np.ndarray
    inputs: np.ndarray
    j1: float
    j2: float
    iterations: int
    status: str
    fallback_reason: str | None = None
    ok: bool = True
    landing_active: bool = False
    j3: float = 0.0


@dataclass
class LandingProblem:
    """The z-axis problem of one solve with J2 on (kept for benchmarks and tests; see :func:`landing_objective`).

    ``x0`` (3,) z-axis state [z, vz, az] (NED), ``z_ref_m`` J1's z reference, ``u0`` the previous jerk,
    ``deck_z_m`` the deck height (NED), ``tilt_weight`` (Mp,) = α_L (b4² + b5²) at steps 1..Mp, and the
    controller's solution ``inputs`` (Mc,) with its objective ``objective``.
    """

    x0: np.ndarray
    z_ref_m: float
    u0: float
    deck_z_m: float
    tilt_weight: np.ndarray
    inputs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    objective: float = float("nan")


@dataclass(frozen=True)
class CheckedInputs:
    """Inputs of one solve after validation (:meth:`MpcNe.check_inputs`): state (12,) NED (paper eq. 13),
    reference position (3,) NED m, heading ψ* (rad), deck height (NED z, m) and the solve time (s) or None."""

    state: np.ndarray
    position_ned_m: np.ndarray
    heading_rad: float
    deck_z_ned_m: float
    t_s: float | None
