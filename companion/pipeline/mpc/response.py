"""The landing controller flying through the vehicle's response (:mod:`companion.pipeline.vehicle_response`).

:class:`ResponseCompensatedMpc` wraps MPC-NE or the standard baseline: per tick it updates the disturbance
estimate with the measured state, predicts the state each axis will have when this tick's setpoint reaches it
(t_s + θ, with the setpoints already sent), lets the MPC plan from there (the deck-tilt forecast shifted by the
z axis' dead time, so J2 sees the tilt at the plan's instants) and turns the plan into the setpoint with the
lag inversion (R2), which also cancels the estimated disturbance.

Moving deck: while landing with a heave forecast, the z axis is planned relative to the deck.  The deck's
motion over the first ``deck_motion_fit_s`` of the plan is fitted as d(τ) ≈ d0 + ḋ0 τ + d̈0 τ²/2 (least
squares on the forecast heave), the predicted z state is given to the MPC as (z, vz − ḋ0, az − d̈0) against
a deck fixed at the contact plane moved on to the plan's start, ``reference.deck_z_ned_m`` + d0 − d(0) (d(0)
the heave at the solve time; the reference's plane may lie above the pad centre by the gear height), i.e. in
the frame falling with the deck, so the plan's vertical speed where it meets the deck is the sink speed
relative to the deck, the quantity that ``landing_reference_below_deck_m``, the z weights and the flare bound
(:mod:`companion.pipeline.mpc.landing_solver`) set; the plan is mapped back to NED before the inversion.  With
``mpc.response_compensation`` false it passes the measured state through and sends the MPC's own setpoint (the
predicted velocity ``setpoint_lookahead_steps`` ahead), the behaviour of paper §III.

Contact lead: J2 prices the tilt over the whole passage through its barrier (0.1 m < z̃ < h_d), so its optimum
centres the passage on the low-tilt instant and contact, at the end of the passage, comes about half a passage
(longer with the flare bound) after it.  While landing, the tilt forecast given to the MPC is read
``landing_tilt_lead_s`` later than the plan's instants (on top of the dead time): each planned instant is priced
with the tilt that far ahead, which moves the passage earlier by that much and the contact back to the window.

Frames and units: PX4 local NED, metres, seconds, radians.  Times are arguments (no clock).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from companion.pipeline.mpc.controller import MpcNe, clip_setpoint
from companion.pipeline.mpc.standard import StandardMpc
from companion.pipeline.mpc.types import DeckTilt, MpcReference, MpcSolution
from companion.pipeline.vehicle_response import ResponseCompensator
from companion.schema.mpc import MpcConfig


class ResponseCompensatedMpc:
    """The controller of the daemon: ``inner`` (MPC-NE or the standard baseline) + the response compensation."""

    def __init__(self, cfg: MpcConfig, inner: MpcNe | StandardMpc):
        self.cfg = cfg
        self.inner = inner
        self.name = inner.name
        self.compensator = ResponseCompensator(cfg)
        self._last_t: float | None = None
        self.last_predicted_state: np.ndarray | None = None
        self._fit_key: tuple[int, float] | None = None  # the deck-motion fit's grid (points, step s) ...
        self._fit: tuple | None = None                   # ... and its (τ, scaled design matrix, scale, rcond)

    def reset(self) -> None:
        """Forget the MPC's warm start and gate, the setpoints sent and the disturbance estimate."""
        self.inner.reset()
        self.compensator.reset()
        self._last_t = None
        self.last_predicted_state = None

    def sent(self, setpoint) -> None:
        """The setpoint that really went out at this tick (:class:`companion.messages.Setpoint`, after the safety
        filter): it replaces the one this controller computed in the history of commands, so the dead-time
        prediction and the disturbance estimate see what the vehicle got, not what was asked."""
        if self.cfg.response_compensation and self._last_t is not None and setpoint.t_s == self._last_t:
            self.compensator.record(setpoint.t_s, np.asarray(setpoint.velocity_ned_m_s, dtype=float),
                                    float(setpoint.yaw_rate_rad_s))

    @property
    def last_landing_problem(self):
        """The inner MPC-NE's z landing problem of the last tick (None for the baseline or when J2 was off)."""
        return getattr(self.inner, "last_landing_problem", None)

    @property
    def disturbance(self) -> np.ndarray:
        """The current disturbance estimate d (4,) [x, y, z m/s, ψ rad/s] in setpoint units (R1)."""
        return self.compensator.disturbance.copy()

    def _deck_motion(self, deck: DeckTilt | None, start_s: float) -> tuple[float, float, float] | None:
        """(d0, ḋ0, d̈0): heave (NED z, m), its rate and acceleration at ``start_s`` after the solve time, a
        least-squares quadratic over [start_s, start_s + deck_motion_fit_s]; None without a usable heave."""
        if deck is None:
            return None
        n = max(3, int(round(self.cfg.deck_motion_fit_s / deck.step_s)) + 1)
        key = (n, float(deck.step_s))
        if self._fit_key != key:
            # np.polyfit(tau, h, 2) with its design matrix set up once for this grid: the Vandermonde matrix
            # scaled column-wise (as polyfit scales it), then the same least-squares solve per call
            tau = deck.step_s * np.arange(n) + 0.0
            lhs = np.vander(tau, 3)
            scale = np.sqrt((lhs * lhs).sum(axis=0))
            lhs /= scale
            self._fit_key, self._fit = key, (tau, lhs, scale, len(tau) * np.finfo(tau.dtype).eps)
        tau, lhs, scale, rcond = self._fit
        h = deck.sample_heave(start_s + tau)
        if h is None:
            return None
        c, _, rank, _ = np.linalg.lstsq(lhs, np.asarray(h) + 0.0, rcond)
        if rank != 3:
            warnings.warn("Polyfit may be poorly conditioned", np.exceptions.RankWarning, stacklevel=2)
        c2, c1, c0 = (c.T / scale).T
        return float(c0), float(c1), float(2.0 * c2)

    def _shift_deck(self, deck: DeckTilt | None, shift_s: float) -> DeckTilt | None:
        if deck is None or shift_s <= 0.0:
            return deck
        try:
            n = np.asarray(deck.roll_rad).size
            times = shift_s + deck.step_s * np.arange(n)
            roll, pitch = deck.sample(times)
        except (TypeError, ValueError):
            return deck
        heave = deck.sample_heave(times)
        trusted = getattr(deck, "trusted_horizon_s", None)
        trusted = None if trusted is None else max(0.0, float(trusted) - shift_s)
        return DeckTilt(deck.step_s, roll, pitch, deck.ready, heave, trusted)

    def solve(self, state: np.ndarray, reference: MpcReference, deck: DeckTilt | None, landing: bool,
              t_s: float | None = None, state_t_s: float | None = None) -> MpcSolution:
        """One tick at ``t_s`` (s) with the 12-state of paper eq. 13 measured at ``state_t_s`` (default t_s)."""
        cfg = self.cfg
        if not cfg.response_compensation:
            return self.inner.solve(state, reference, deck, landing, t_s=t_s)
        if t_s is None or not math.isfinite(float(t_s)):
            t_s = (self._last_t + cfg.control_period_s) if self._last_t is not None else 0.0
        t_s = float(t_s)
        if self._last_t is not None and not (0.0 < t_s - self._last_t <= cfg.disturbance_max_gap_s):
            # Setpoints were sent in between that we do not know (another mode flew), or time went back.
            self.compensator.reset()
        self._last_t = t_s
        t_meas = t_s if state_t_s is None or not math.isfinite(float(state_t_s)) else min(float(state_t_s), t_s)
        self.compensator.observe(state, t_meas)
        try:
            x_pred = self.compensator.predict(state, t_meas, t_s)
        except (TypeError, ValueError):
            x_pred = np.full(12, np.nan)  # malformed state: the MPC returns its fallback with the reason
        self.last_predicted_state = x_pred
        deck_dz = self._deck_motion(deck, cfg.z_response_dead_time_s) if landing else None
        reference_in = reference
        x_in = x_pred
        if deck_dz is not None:
            d0, d1, d2 = deck_dz
            x_in = x_pred.copy()
            x_in[7] -= d1
            x_in[8] -= d2
            # The contact plane the mission gave (reference.deck_z_ned_m, e.g. the pad minus the gear height)
            # moved on with the deck from the solve time to the plan's start.
            h_now = deck.sample_heave(np.zeros(1))
            reference_in = dataclasses.replace(reference,
                                               deck_z_ned_m=float(reference.deck_z_ned_m) + d0 - float(h_now[0]))
        tilt_shift_s = cfg.z_response_dead_time_s + (cfg.landing_tilt_lead_s if landing else 0.0)
        sol = self.inner.solve(x_in, reference_in, self._shift_deck(deck, tilt_shift_s), landing,
                               t_s=t_s)
        if sol.ok and deck_dz is not None:
            _, d1, d2 = deck_dz
            tau = cfg.step_s * np.arange(sol.predicted_states.shape[0])
            plan = sol.predicted_states.copy()
            plan[:, 6] += d1 * tau + 0.5 * d2 * tau * tau
            plan[:, 7] += d1 + d2 * tau
            plan[:, 8] += d2
            sol = dataclasses.replace(sol, predicted_states=plan)
        if not sol.ok:
            self.compensator.record(t_s, sol.velocity_ned_m_s, sol.yaw_rate_rad_s)
            return sol
        vel, yaw_rate = self.compensator.setpoint(sol.predicted_states)
        vel, yaw_rate = clip_setpoint(cfg, vel, yaw_rate)
        if not (np.isfinite(vel).all() and math.isfinite(yaw_rate)):
            self.compensator.reset()
            return dataclasses.replace(sol, velocity_ned_m_s=np.zeros(3), yaw_rate_rad_s=0.0, ok=False,
                                       status="fallback", fallback_reason="non-finite response inversion")
        self.compensator.record(t_s, vel, yaw_rate)
        return dataclasses.replace(sol, velocity_ned_m_s=vel, yaw_rate_rad_s=yaw_rate)
