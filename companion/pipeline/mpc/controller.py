"""MPC-NE, the landing controller of the paper (§III-B..D, eq. 13–18; DESIGN.md §4).

Frames and units: world = PX4 local NED (x north, y east, z down), metres, seconds, radians.  State (12,)
= [x, vx, ax, y, vy, ay, z, vz, az, ψ, ψ̇, ψ̈] (paper eq. 13), inputs = jerk per axis (eq. 13–15,
:mod:`companion.pipeline.uav_model`).

Objective (paper eq. 16), per axis i ∈ {x, y, z, ψ} (they are decoupled):

    J1_i = Σ_{m=1..Mp} x̃_mᵀ S_i x̃_m + T_i h_m²  +  w_v Σ (|v_m| − v_max)₊² + w_a Σ (|a_m| − a_max)₊²
    x̃_m = [p_m − p*, v_m, a_m],  h_m = u_m − u_{m−1} (u_0 = the input applied before the solve),
    J2   = α_L Σ_{m=1..Mp} f(z̃_m)(b4,m² + b5,m²)    (z axis only, :mod:`companion.pipeline.landing_cost`)
    subject to |u_m| ≤ u_max (jerk bounds), inputs held after Mc.

The "soft constraints" of §III-C are the two quadratic hinge terms; the paper gives no form, this is the
usual C¹ one.  Single-point references (p* constant over the horizon, v* = a* = 0).  x, y, ψ (and z while
J2 is off) are solved exactly (:mod:`companion.pipeline.mpc.axis`); z with J2 on by NLopt
(:mod:`companion.pipeline.mpc.landing_solver`).  When α_L Σ(b4² + b5²) (an upper bound of J2 for every
plan) plus the contact term J3 at the J1-only optimum is at most ``j2_negligible_rel`` times the
unconstrained quadratic minimum of J1_z (a lower bound of J1_z), z is solved as the quadratic problem (its
relative gap is then at most that ratio).  J3 (:mod:`companion.pipeline.mpc.landing_solver`) prices the
vertical speed at and after contact while J2 is on (reported as ``j3``, not part of ``j1``).  The Mc = 40
decision inputs are kept as in the paper (no move blocking).

J2 is on only when ``landing`` is requested, a ready, finite deck-tilt forecast is given, and the x/y
error and horizontal speed are below the gate thresholds (with hysteresis), or the mission has committed the
descent (``reference.committed``: the gate is held open below the committed height).  While J2 is on, J1's z
reference is the deck (``reference.deck_z_ned_m``) plus ``landing_reference_below_deck_m`` (a target inside
the deck, so contact happens at a finite sink speed), but at most ``landing_reference_max_step_m`` below the
vehicle (a moving "carrot"; the paper allows trajectory references): far above the deck J1's pull then
does not overwhelm the J2 barrier, so the vehicle settles in the waiting region instead of diving on
arrival.  While landing is requested but the gate is closed, the z reference is
``reference.position_ned_m[2]`` but never lower than h_d + ``hold_height_margin_m`` above the deck.  With
``landing`` false the z reference is ``reference.position_ned_m[2]`` and J2 is off.

Output: the velocity (NED) and heading rate of the predicted state ``setpoint_lookahead_steps`` steps
ahead, clipped to the configured speed and yaw-rate limits (the horizontal velocity is scaled, keeping its
direction).  Non-finite inputs or a solver failure give the safe fallback: zero velocity and yaw rate
(hold) with the reason; a NaN never leaves :meth:`MpcNe.solve`.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.mpc.axis import make_axes
from companion.pipeline.mpc.landing_solver import LandingSolver
from companion.pipeline.mpc.types import CheckedInputs, DeckTilt, LandingMode, LandingProblem, MpcReference, MpcSolution
from companion.pipeline.uav_model import lifted_axis
from companion.schema.mpc import MpcConfig


def clip_setpoint(cfg: MpcConfig, vel: np.ndarray, yaw_rate: float) -> tuple[np.ndarray, float]:
    """Clip a setpoint (NED velocity (3,) m/s, modified in place; yaw rate rad/s) to the output limits: the
    horizontal velocity is scaled (direction kept), the vertical one and the yaw rate are clipped."""
    hmax = cfg.setpoint_horizontal_speed_max_m_s
    hs = math.hypot(vel[0], vel[1])
    if hs > hmax:
        vel[:2] *= hmax / hs
    vel[2] = min(max(vel[2], -cfg.setpoint_vertical_speed_max_m_s), cfg.setpoint_vertical_speed_max_m_s)
    ymax = cfg.setpoint_yaw_rate_max_rad_s
    return vel, min(max(yaw_rate, -ymax), ymax)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class MpcNe:
    """MPC-NE (paper §III-B..D).  See the module docstring for the objective, the gate and the output."""

    name = "mpc_ne"

    def __init__(self, cfg: MpcConfig):
        problems = cfg.validate()
        if problems:
            raise ValueError("invalid MpcConfig: " + "; ".join(f"{k}: {m}" for k, m in problems))
        self.cfg = cfg
        self.axes = make_axes(cfg)
        self.lifted = lifted_axis(cfg.step_s, cfg.prediction_steps, cfg.control_steps)
        self.landing_solver = LandingSolver(self.axes[2], cfg)
        self._KP_xy_T = np.ascontiguousarray(self.axes[0].KP.T)  # (5, Mc + 3Mp)
        self._KP_h = self.axes[3].KP
        self._times = cfg.step_s * np.arange(1, cfg.prediction_steps + 1)
        self._ones_ux = np.ones(4 * (cfg.control_steps + 3 * cfg.prediction_steps))
        self._ones_mp = np.ones(cfg.prediction_steps)
        self.last_landing_problem: LandingProblem | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the warm start, the previous input and the landing gate."""
        self._prev_u: np.ndarray | None = None
        self._prev_t: float | None = None
        self._gate_open = False
        self.last_landing_problem = None

    # ---------------------------------------------------------------- public API

    def solve(self, state: np.ndarray, reference: MpcReference, deck: DeckTilt | None, landing: bool,
              t_s: float | None = None) -> MpcSolution:
        """One MPC tick.  ``state`` (12,) NED (paper eq. 13), ``reference``, deck-tilt forecast from the solve
        time (or None), ``landing`` requests the landing phase; ``t_s`` (optional, s) the solve time, used to
        shift the warm start by the time elapsed (else one ``control_period_s``)."""
        checked = self.check_inputs(state, reference, landing, t_s)
        if isinstance(checked, MpcSolution):
            return checked
        w = self._tilt_weight(deck) if landing else None
        mode = self._landing_mode(checked.state, checked.position_ned_m, w, landing, bool(reference.committed))
        return self._solve_mode(checked, w, mode)

    def check_inputs(self, state: np.ndarray, reference: MpcReference, landing: bool,
                     t_s: float | None = None) -> CheckedInputs | MpcSolution:
        """Validate one solve's inputs: the :class:`CheckedInputs`, or the hold fallback (an
        :class:`MpcSolution` with ``ok`` false and the reason) when something is malformed or non-finite
        (the deck height only matters while ``landing``)."""
        ok, reason, data = self._check(state, reference, landing, t_s)
        if not ok:
            return self._fallback(data[0], reason)
        x0, pos, heading_ref, deck_z = data
        return CheckedInputs(x0, pos, heading_ref, deck_z, None if t_s is None else float(t_s))

    def solve_checked(self, checked: CheckedInputs, mode: LandingMode) -> MpcSolution:
        """Solve all four axes for a landing mode without J2 (``OFF``, ``HOLD`` or ``DESCEND``; the landing
        gate is not consulted).  Used by the standard baseline (:mod:`companion.pipeline.mpc.standard`)."""
        if mode is LandingMode.J2:
            raise ValueError("solve_checked: J2 needs a deck-tilt forecast, use solve()")
        return self._solve_mode(checked, None, mode)

    # ---------------------------------------------------------------- internals

    def _check(self, state, reference, landing, t_s):
        try:
            x0 = np.asarray(state, dtype=float).reshape(-1)
            pos = np.asarray(reference.position_ned_m, dtype=float).reshape(-1)
            heading_ref = float(reference.heading_rad)
            deck_z = float(reference.deck_z_ned_m)
        except (TypeError, ValueError, AttributeError) as exc:
            return False, f"bad input: {exc}", (np.zeros(12),)
        if x0.shape != (12,):
            return False, f"state must have shape (12,), got {x0.shape}", (np.zeros(12),)
        if pos.shape != (3,):
            return False, f"reference position must have shape (3,), got {pos.shape}", (np.nan_to_num(x0),)
        if not math.isfinite(float(x0.dot(x0))):  # one reduction: NaN/inf anywhere (or overflow) → fallback
            return False, "non-finite state", (np.nan_to_num(x0),)
        if not (math.isfinite(float(pos.dot(pos))) and math.isfinite(heading_ref)):
            return False, "non-finite reference", (x0,)
        if landing and not math.isfinite(deck_z):
            return False, "non-finite deck height while landing", (x0,)
        if t_s is not None and not math.isfinite(float(t_s)):
            return False, "non-finite solve time", (x0,)
        return True, None, (x0, pos, heading_ref, deck_z)

    def _tilt_weight(self, deck: DeckTilt | None) -> np.ndarray | None:
        """α_L (b4² + b5²) at t + mΔ, m = 1..Mp (0 beyond ``deck.trusted_horizon_s`` when given), or None when
        the forecast is unusable (missing, not ready, non-finite).  A forecast on the MPC's own grid is sliced; any other grid is interpolated
        (:meth:`DeckTilt.sample`, end values held)."""
        if deck is None or not deck.ready:
            return None
        mp = self.cfg.prediction_steps
        try:
            roll = np.asarray(deck.roll_rad, dtype=float)
            pitch = np.asarray(deck.pitch_rad, dtype=float)
            if roll.ndim == 1 and roll.shape == pitch.shape and roll.size > mp and deck.step_s == self.cfg.step_s:
                roll, pitch = roll[1: mp + 1], pitch[1: mp + 1]
            else:
                if not (float(deck.step_s) > 0.0):
                    return None
                roll, pitch = deck.sample(self._times)
        except (TypeError, ValueError):
            return None
        w = roll * roll
        w += pitch * pitch
        w *= self.cfg.alpha_landing
        if w.shape != self._times.shape or not math.isfinite(float(w.dot(self._ones_mp))):
            return None
        trusted = getattr(deck, "trusted_horizon_s", None)
        if trusted is not None:
            w[self._times > float(trusted) + 1e-9] = 0.0  # J2 only over the forecast's trusted lead times
        return w

    def _landing_mode(self, x0, pos, w, landing, committed: bool = False) -> LandingMode:
        """``OFF`` (no landing), ``HOLD`` (landing requested, J2 not allowed yet) or ``J2``; ``w`` the tilt
        weight.  A ``committed`` descent (:class:`MpcReference`) holds the gate open."""
        if not landing:
            self._gate_open = False
            return LandingMode.OFF
        cfg = self.cfg
        err = math.hypot(x0[0] - pos[0], x0[3] - pos[1])
        speed = math.hypot(x0[1], x0[4])
        k = cfg.landing_gate_hysteresis if self._gate_open else 1.0
        gate = committed or (err <= k * cfg.landing_xy_error_max_m and speed <= k * cfg.landing_horizontal_speed_max_m_s)
        self._gate_open = gate
        return LandingMode.J2 if gate and w is not None else LandingMode.HOLD

    def _warm(self, t_s):
        """(previous z inputs shifted by the elapsed steps (Mc,) or None, u0 (4,) the jerks applied before
        this solve).  Only the z axis is warm-started (x, y and ψ are solved exactly)."""
        cfg = self.cfg
        if self._prev_u is None:
            return None, np.zeros(4)
        if t_s is not None and self._prev_t is not None:
            shift = int(round((float(t_s) - self._prev_t) / cfg.step_s))
        else:
            shift = int(round(cfg.control_period_s / cfg.step_s))
        shift = min(max(shift, 0), cfg.control_steps)
        prev = self._prev_u  # (4, Mc), row = axis
        if shift == 0:
            return prev[2].copy(), self._prev_u0.copy()
        u0 = prev[:, shift - 1].copy()
        warm_z = np.empty(cfg.control_steps)
        n = cfg.control_steps - shift
        warm_z[:n] = prev[2, shift:]
        warm_z[n:] = prev[2, -1]
        return warm_z, u0

    def _solve_mode(self, checked: CheckedInputs, w: np.ndarray | None, mode: LandingMode) -> MpcSolution:
        """Solve all four axes for a landing mode with tilt weight ``w`` (J2 only in ``J2``)."""
        x0, pos, heading_ref = checked.state, checked.position_ned_m, checked.heading_rad
        deck_z, t_s = checked.deck_z_ned_m, checked.t_s
        cfg = self.cfg
        mp, mc = cfg.prediction_steps, cfg.control_steps
        ax_z = self.axes[2]
        warm_z, u0 = self._warm(t_s)
        xl = x0.tolist()
        ul = u0.tolist()
        zs = x0[6:9]
        heading_target = xl[9] + _wrap(heading_ref - xl[9])
        if mode is LandingMode.J2 or mode is LandingMode.DESCEND:
            z_ref = deck_z + cfg.landing_reference_below_deck_m
            if cfg.landing_reference_max_step_m > 0.0:
                z_ref = min(z_ref, xl[6] + cfg.landing_reference_max_step_m)
        elif mode is LandingMode.HOLD:
            z_ref = min(pos[2], deck_z - cfg.wait_height_m - cfg.hold_height_margin_m)
        else:
            z_ref = pos[2]
        refs = (float(pos[0]), float(pos[1]), float(z_ref), heading_target)
        # Row i of ux = [U_i (Mc); X_i (3Mp)] of axis i (x, y, z, ψ).
        ux = np.empty((4, mc + 3 * mp))
        u = ux[:, :mc]
        xs = ux[:, mc:]
        iterations = 0
        statuses = []
        # x, y, ψ: unconstrained optimum and its prediction, [U*; X*] = KP [x0, p*, u0] (one product per axis
        # group, written in place; x and y share their data).
        v = np.array([[xl[0], xl[1], xl[2], refs[0], ul[0]], [xl[3], xl[4], xl[5], refs[1], ul[1]]])
        np.dot(v, self._KP_xy_T, out=ux[:2])
        np.dot(self._KP_h, np.array([xl[9], xl[10], xl[11], refs[3], ul[3]]), out=ux[3])
        self.last_landing_problem = None
        j1 = 0.0
        j2 = 0.0
        j3 = 0.0
        if mode is LandingMode.J2:
            hold_ref = min(xl[6], deck_z - cfg.wait_height_m - cfg.hold_height_margin_m)
            solver = self.landing_solver
            solver.setup(zs, z_ref, ul[2], deck_z, w)
            quadratic = None
            if solver.j2_negligible():
                # J2 ≤ Σw for every plan, J3 ≥ 0 and J1_z ≥ c: the quadratic optimum is within the bound if J3
                # at it is small too.
                uq, it, st = ax_z.solve(zs, z_ref, ul[2])
                terms = solver.terms_u(uq)
                if solver.j2_negligible(terms[2]):
                    quadratic = (uq, it, st, terms)
            if quadratic is not None:
                uz, it, st, (fz, j2, j3) = quadratic
                iterations += it
                statuses.append(f"z:quadratic:{st}")
            else:
                dive_ref = deck_z + cfg.landing_reference_below_deck_m + 1.0
                land_ref = deck_z + 2.0 * cfg.landing_reference_below_deck_m
                uz, fz, j2, evals, st = solver.solve(warm_z, lambda: ax_z.rollout(zs, dive_ref, 10.0),
                                                     lambda: ax_z.rollout(zs, hold_ref, 2.5),
                                                     lambda: ax_z.unconstrained(zs, land_ref, ul[2]))
                iterations += evals
                statuses.append(st)
                j3 = solver.terms_u(uz)[2] if cfg.landing_contact_speed_weight > 0.0 or cfg.landing_flare_weight > 0.0 \
                    else 0.0
            # The solver's objective is J1_z + J2 + J3 (J2 tracked with it: eq. 18 is not evaluated again).
            j1 += fz - j2 - j3
            self.last_landing_problem = LandingProblem(zs.copy(), z_ref, ul[2], deck_z, w, uz.copy(), fz)
        else:
            uz, it, st = ax_z.solve(zs, z_ref, ul[2])
            iterations += it
            if st == "closed_form":
                j1 += ax_z.optimal_cost(xl[6], xl[7], xl[8], z_ref, ul[2])
            else:
                statuses.append(f"z:{st}")
                _, jq, js = ax_z.cost(zs, z_ref, ul[2], uz)
                j1 += jq + js
        u[2] = uz
        # Prediction of z (x, y, ψ above): X (3Mp,) = F x0 + G U.
        lifted = self.lifted
        np.dot(lifted.G, uz, out=xs[2])
        xs[2] += lifted.F @ zs
        # x, y, ψ: keep the closed form when nothing binds (a cheap bound, else the exact check), else the
        # exact piecewise-quadratic solve; J1 of a closed-form axis is dᵀQd (no soft-limit excess).
        for i in (0, 1, 3):
            ax = self.axes[i]
            k = 3 * i
            if not ax.limits_hold_bound(xl[k], xl[k + 1], xl[k + 2], refs[i], ul[i]):
                ui = u[i]
                if (np.abs(xs[i, mp:]) > ax.lim).any() or ui.item(ui.argmax()) > ax.u_max \
                        or ui.item(ui.argmin()) < -ax.u_max:
                    x0i = x0[k: k + 3]
                    ui, it, st = ax.solve(x0i, refs[i], ul[i])
                    u[i] = ui
                    xs[i], jq, js = ax.cost(x0i, refs[i], ul[i], ui)
                    j1 += jq + js
                    iterations += it
                    statuses.append(f"{'xy?h'[i]}:{st}")
                    continue
            j1 += ax.optimal_cost(xl[k], xl[k + 1], xl[k + 2], refs[i], ul[i])
        states = np.empty((mp + 1, 12))
        states[0] = x0
        states[1:] = xs.reshape(4, 3, mp).transpose(2, 0, 1).reshape(mp, 12)
        # One reduction: NaN/inf anywhere in the plan or the inputs (or overflow) → fallback.
        if not math.isfinite(j1 + j2 + ux.ravel().dot(self._ones_ux)):
            return self._fallback(x0, "solver produced a non-finite plan")
        k = min(cfg.setpoint_lookahead_steps, mp)
        sk = states[k]
        vel = np.array([sk[1], sk[4], sk[7]])
        vel, yaw_rate = self._clip(vel, float(sk[10]))
        self._prev_u = u
        self._prev_u0 = u0
        self._prev_t = None if t_s is None else float(t_s)
        status = mode.value if not statuses else mode.value + " " + " ".join(statuses)
        return MpcSolution(vel, yaw_rate, states, np.ascontiguousarray(u.T), j1, j2, int(iterations), status,
                           None, True, mode is LandingMode.J2, j3)

    def _clip(self, vel: np.ndarray, yaw_rate: float) -> tuple[np.ndarray, float]:
        return clip_setpoint(self.cfg, vel, yaw_rate)

    def _fallback(self, x0: np.ndarray, reason: str) -> MpcSolution:
        cfg = self.cfg
        self._prev_u = None
        self._prev_t = None
        hold = np.nan_to_num(np.asarray(x0, float).reshape(-1)[:12], nan=0.0, posinf=0.0, neginf=0.0)
        if hold.shape != (12,):
            hold = np.zeros(12)
        states = np.tile(hold, (cfg.prediction_steps + 1, 1))
        return MpcSolution(np.zeros(3), 0.0, states, np.zeros((cfg.control_steps, 4)), 0.0, 0.0, 0,
                           "fallback", reason, False, False)
