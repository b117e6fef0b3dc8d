"""The vehicle's answer to a velocity setpoint, and how the controller uses it (DESIGN.md §4).

PX4 in offboard velocity mode answers a velocity (or yaw-rate) setpoint u per axis roughly as a first-order
lag with dead time (FOPDT), plus a slowly varying disturbance d (wind, drag, the velocity loop's integral
creep, model error), all in the setpoint's units (m/s, rad/s for the heading):

    τ v̇(t) + v(t) = K u(t − θ) + d(t),      ṗ = v                                              (R1)

with gain K, time constant τ and dead time θ from ``mpc.{xy,z,heading}_response_*``.  MPC-NE (paper eq. 13–15)
plans a jerk-driven triple integrator and knows nothing of (R1); this module closes the gap in three steps:

1. **Dead time** (Smith-predictor style): a setpoint sent at t reaches the vehicle at t + θ, and the vehicle's
   motion until then is fixed by the setpoints already sent.  :meth:`ResponseCompensator.predict` integrates
   (R1) exactly (piecewise-constant inputs) from the measured state to t + θ (per axis: x/y, z and ψ have their
   own θ) and the MPC plans from that predicted state.  Its acceleration is the model's, a = (K u⁻ + d − v)/τ
   with u⁻ the last setpoint sent, so the plan continues the motion the vehicle really has.
2. **Lag**: the setpoint sent at t is held for one control period T from t + θ.  Over that hold (R1) is solved
   exactly for the constant u that brings the vehicle's velocity from the plan's v_0 to the plan's v(T):

       u = ((v_plan(T) − e^{−T/τ} v_0) / (1 − e^{−T/τ}) − d) / K                                   (R2)

   (→ (v + τ a − d)/K at mid-hold to first order in T/τ).  So the instant read from the plan is T (one control
   period ahead of the predicted state) and follows from the model: no tuned look-ahead constant.
3. **Disturbance** (offset-free): ``d`` is estimated per axis from the model residual, the measured velocity
   minus (R1)'s one-interval prediction from the previous measurement with the setpoints actually sent:
   d ← d + (h/T_d)·r/(1 − e^{−h/τ}) (h the interval, T_d = ``disturbance_time_constant_s``; the error of d then
   decays as (1 − h/T_d) per update), clamped to ±``disturbance_*_max`` (anti-windup).  (R2) then cancels it.
   An interval that is not usable (non-finite, non-positive, longer than ``disturbance_max_gap_s``) updates
   nothing and restarts from the new measurement.

The alternative to (R2), putting the lag into the prediction model, would make the MPC's states the vehicle's
and its input the setpoint; (R2) keeps the paper's model and solver and was measured to remove the limit cycle
(``companion bench landing-numeric --vehicle px4-like``; see the commit history for the figures).

Frames and units: PX4 local NED, metres, seconds, radians.  Axis order x, y, z, ψ; the 12-state is that of
paper eq. 13 ([p, v, a] per axis).  Pure: no clock, times come in as arguments.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.schema.mpc import MpcConfig

_POS = (0, 3, 6, 9)
_VEL = (1, 4, 7, 10)
_ACC = (2, 5, 8, 11)


@dataclass(frozen=True)
class AxisResponse:
    """(R1) of one axis: gain K (–), time constant τ (s), dead time θ (s)."""

    gain: float
    time_constant_s: float
    dead_time_s: float


def axis_responses(cfg: MpcConfig) -> tuple[AxisResponse, AxisResponse, AxisResponse, AxisResponse]:
    """The four axes' responses (x, y, z, ψ) from ``mpc.*_response_*``."""
    xy = AxisResponse(cfg.xy_response_gain, cfg.xy_response_time_constant_s, cfg.xy_response_dead_time_s)
    z = AxisResponse(cfg.z_response_gain, cfg.z_response_time_constant_s, cfg.z_response_dead_time_s)
    h = AxisResponse(cfg.heading_response_gain, cfg.heading_response_time_constant_s, cfg.heading_response_dead_time_s)
    return xy, xy, z, h


def propagate(p: float, v: float, w: float, tau_s: float, h_s: float) -> tuple[float, float]:
    """Exact solution of τ v̇ + v = w, ṗ = v over h_s seconds with w constant: (p, v) at the end."""
    if h_s <= 0.0:
        return p, v
    if tau_s <= 0.0:
        return p + w * h_s, w
    e = math.exp(-h_s / tau_s)
    return p + w * h_s + (v - w) * tau_s * (1.0 - e), w + (v - w) * e


class SetpointHistory:
    """The setpoints sent (send time t_s, [vx, vy, vz, ψ̇]), oldest first, kept for ``keep_s`` seconds."""

    def __init__(self, keep_s: float):
        self.keep_s = float(keep_s)
        self._items: deque[tuple[float, np.ndarray]] = deque()

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)

    def add(self, t_s: float, setpoint: np.ndarray) -> None:
        """Record a setpoint sent at ``t_s`` (a later one replaces an equal-time one; older times are ignored)."""
        u = np.asarray(setpoint, dtype=float).reshape(4)
        if not (math.isfinite(t_s) and np.all(np.isfinite(u))):
            return
        if self._items and t_s < self._items[-1][0]:
            return
        if self._items and t_s == self._items[-1][0]:
            self._items.pop()
        self._items.append((float(t_s), u.copy()))
        while len(self._items) > 2 and self._items[1][0] < t_s - self.keep_s:
            self._items.popleft()

    def last(self) -> np.ndarray | None:
        return self._items[-1][1] if self._items else None

    def segments(self, axis: int, t0_s: float, t1_s: float, dead_time_s: float, before: float) -> list[tuple[float, float]]:
        """The input reaching the vehicle on axis ``axis`` over [t0_s, t1_s] as (duration s, value) pieces:
        the setpoint sent at s acts from s + θ.  Before the first recorded setpoint, ``before`` acts."""
        out: list[tuple[float, float]] = []
        t = t0_s
        value = before
        for ts, u in self._items:
            ta = ts + dead_time_s
            if ta <= t:
                value = float(u[axis])
                continue
            if ta >= t1_s:
                break
            out.append((ta - t, value))
            t, value = ta, float(u[axis])
        out.append((max(t1_s - t, 0.0), value))
        return out


class ResponseCompensator:
    """Dead-time prediction, lag inversion (R2) and the disturbance observer of the module docstring."""

    def __init__(self, cfg: MpcConfig):
        self.cfg = cfg
        self.axes = axis_responses(cfg)
        self.d_max = (cfg.disturbance_xy_max_m_s, cfg.disturbance_xy_max_m_s, cfg.disturbance_z_max_m_s,
                      cfg.disturbance_heading_max_rad_s)
        keep = max(a.dead_time_s for a in self.axes) + cfg.disturbance_max_gap_s + 2.0 * cfg.control_period_s
        self.history = SetpointHistory(keep)
        self.reset()

    def reset(self) -> None:
        """Forget the setpoints, the disturbance estimate and the previous measurement."""
        self.history.clear()
        self.disturbance = np.zeros(4)
        self._prev: tuple[float, np.ndarray] | None = None

    # ---------------------------------------------------------------- observer

    def _before(self, i: int, v: float) -> float:
        """Input assumed before the first recorded setpoint: the one holding the velocity v steady."""
        k = self.axes[i].gain
        return (v - self.disturbance[i]) / k

    def observe(self, state: np.ndarray, t_s: float) -> None:
        """Update the disturbance estimate with a measured 12-state at ``t_s`` (see the module docstring)."""
        x = np.asarray(state, dtype=float).reshape(-1)
        if x.shape != (12,) or not (math.isfinite(t_s) and np.all(np.isfinite(x[list(_VEL)]))):
            return
        v_now = x[list(_VEL)]
        prev = self._prev
        if prev is not None and len(self.history) > 0:
            t0, v0 = prev
            h = t_s - t0
            if 0.0 < h <= self.cfg.disturbance_max_gap_s:
                for i, a in enumerate(self.axes):
                    d = self.disturbance[i]
                    v = v0[i]
                    p = 0.0
                    for dur, u in self.history.segments(i, t0, t_s, a.dead_time_s, self._before(i, v0[i])):
                        p, v = propagate(p, v, a.gain * u + d, a.time_constant_s, dur)
                    sens = 1.0 - math.exp(-h / a.time_constant_s) if a.time_constant_s > 0.0 else 1.0
                    r = v_now[i] - v
                    step = min(h / self.cfg.disturbance_time_constant_s, 1.0) * r / sens
                    self.disturbance[i] = min(max(d + step, -self.d_max[i]), self.d_max[i])
            elif h <= 0.0:
                return  # an old or repeated measurement: keep the newer reference point
        self._prev = (float(t_s), v_now.copy())

    # ---------------------------------------------------------------- prediction and inversion

    def predict(self, state: np.ndarray, state_t_s: float, t_s: float) -> np.ndarray:
        """The 12-state each axis will have when a setpoint sent at ``t_s`` reaches it (t_s + θ_axis), from the
        state measured at ``state_t_s`` and the setpoints already sent; acceleration = the model's just before."""
        x = np.asarray(state, dtype=float).reshape(12).copy()
        last = self.history.last()
        for i, a in enumerate(self.axes):
            p, v = float(x[_POS[i]]), float(x[_VEL[i]])
            d = self.disturbance[i]
            before = self._before(i, v)
            t_end = t_s + a.dead_time_s
            u = before
            for dur, u in self.history.segments(i, state_t_s, t_end, a.dead_time_s, before):
                p, v = propagate(p, v, a.gain * u + d, a.time_constant_s, dur)
            u_prev = float(last[i]) if last is not None else before
            x[_POS[i]] = p
            x[_VEL[i]] = v
            x[_ACC[i]] = (a.gain * u_prev + d - v) / a.time_constant_s if a.time_constant_s > 0.0 else 0.0
        return x

    def hold_steps(self) -> int:
        """Plan index (MPC steps Δ) of the end of one control period, the instant (R2) reads."""
        return max(1, int(round(self.cfg.control_period_s / self.cfg.step_s)))

    def setpoint(self, plan: np.ndarray) -> tuple[np.ndarray, float]:
        """(R2) on a plan (Mp+1, 12) that starts at the predicted state: velocity setpoint (3,) NED m/s and
        yaw-rate setpoint (rad/s), before any clipping."""
        k = min(self.hold_steps(), plan.shape[0] - 1)
        h = k * self.cfg.step_s
        out = np.empty(4)
        for i, a in enumerate(self.axes):
            v0, vk = float(plan[0, _VEL[i]]), float(plan[k, _VEL[i]])
            if a.time_constant_s > 0.0:
                e = math.exp(-h / a.time_constant_s)
                w = (vk - e * v0) / (1.0 - e)
            else:
                w = vk
            out[i] = (w - self.disturbance[i]) / a.gain
        return out[:3], float(out[3])

    def record(self, t_s: float, velocity_ned_m_s: np.ndarray, yaw_rate_rad_s: float) -> None:
        """Record the setpoint sent at ``t_s`` (after any clipping: what the vehicle really got)."""
        v = np.asarray(velocity_ned_m_s, dtype=float).reshape(3)
        self.history.add(float(t_s), np.array([v[0], v[1], v[2], float(yaw_rate_rad_s)]))
