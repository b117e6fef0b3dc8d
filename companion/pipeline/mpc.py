"""MPC-NE, the landing controller of the paper (§III-B..D, eq. 13–18; DESIGN.md §4), and the "standard MPC"
baseline of its comparison (§IV).

Frames and units: world = PX4 local NED (x north, y east, z down), metres, seconds, radians.  State (12,)
= [x, vx, ax, y, vy, ay, z, vz, az, ψ, ψ̇, ψ̈] (paper eq. 13), inputs = jerk per axis (eq. 13–15,
:mod:`companion.pipeline.uav_model`).

Objective (paper eq. 16), per axis i ∈ {x, y, z, ψ} (they are decoupled):

    J1_i = Σ_{m=1..Mp} x̃_mᵀ S_i x̃_m + T_i h_m²  +  w_v Σ (|v_m| − v_max)₊² + w_a Σ (|a_m| − a_max)₊²
    x̃_m = [p_m − p*, v_m, a_m],  h_m = u_m − u_{m−1} (u_0 = the input applied before the solve),
    J2   = α_L Σ_{m=1..Mp} f(z̃_m)(b4,m² + b5,m²)    (z axis only, :mod:`companion.pipeline.landing_cost`)
    subject to |u_m| ≤ u_max (jerk bounds), inputs held after Mc.

The "soft constraints" of §III-C are the two quadratic hinge terms; the paper gives no form, this is the
usual C¹ one.  Single-point references (p* constant over the horizon, v* = a* = 0).

How it is solved
----------------
* x, y and ψ (and z while J2 is off) are convex piecewise-quadratic QPs in the Mc inputs.  Their
  unconstrained optimum is linear in (x0, p*, u0): U* = Kx x0 + Kr p* + Ku u0 with gains from a Cholesky
  factorisation of the Hessian H = GᵀWG + T DᵀD built once per configuration; U* and its prediction
  X* = F x0 + G U* come from one precomputed (Mc + 3Mp) × 5 map per axis (one small product per axis
  and tick), and its J1 is a precomputed quadratic form dᵀQd in d = [p − p*, v, a, u0].  Whether U*
  leaves the jerk bounds or its predicted v/a cross a soft limit is first decided by a cheap sound bound
  (Σ c_j |d_j| ≤ 1), else exactly; if it does, a projected Newton method (Bertsekas 1982) on the exact
  piecewise-quadratic objective takes over, from a cheap limit-respecting start; on a piecewise quadratic
  it ends at the exact KKT point.
* z with J2 on is non-convex.  NLopt (``solver_algorithm``, default LD_LBFGS) with the analytic gradient
  works in whitened inputs y = Lᵀ U (H = L Lᵀ), in which J1's quadratic part is ‖y + b̃‖² + const: perfectly
  conditioned, so few evaluations are needed (median 9 on the bench), each one stacked matrix-vector
  product for the value and one for the gradient (see ``_LandingSolver._make_objective``).  Basin guard:
  NLopt runs from the previous solution shifted by the elapsed ticks (``solver_max_evals``), then from the
  start(s) of the other basin(s), each with ``solver_probe_evals``: "descend" (a dive at the velocity
  limit) or "land" (the J1-only optimum towards 2 × ``landing_reference_below_deck_m`` inside the deck, a
  smooth touchdown; the one whose start screens lower is run) unless the warm plan already reaches the
  deck within the horizon, "wait" (climb/hold to h_d + ``hold_height_margin_m``) if it dips below
  h_d − 0.3 m; a probe start whose objective exceeds (1 + ``solver_probe_screen``) times the best
  solution so far is dropped after that one evaluation; a probe that is already better is continued with
  the rest of the budget; the best plan wins.  All runs of a tick share ``solver_tick_max_evals`` evaluations
  (a deterministic cap on the work per tick; a plan cut short is continued at the next tick from the warm
  start).  When α_L Σ(b4² + b5²) (an upper bound of J2 for every plan) is at most ``j2_negligible_rel``
  times the unconstrained quadratic minimum of J1_z (a lower bound of J1_z), z is solved as the quadratic
  problem (its relative gap is then at most that ratio).  The "descend" and "wait" starts are rolled out
  by a cascaded tracking law on the model (they respect the limits); "land" is the closed-form U*.  The
  jerk bounds are not passed to the whitened problem; if its solution leaves them the problem is re-solved
  in U with NLopt bounds from the clipped point (in practice only on a first tick from rest).
  No randomness, no clock: same inputs and history, same output.
* The Mc = 40 decision inputs are kept as in the paper (no move blocking).

J2 is on only when ``landing`` is requested, a ready, finite deck-tilt forecast is given, and the x/y
error and horizontal speed are below the gate thresholds (with hysteresis).  While J2 is on, J1's z
reference is the deck (``reference.deck_z_ned_m``) plus ``landing_reference_below_deck_m`` (a target inside
the deck, so contact happens at a finite sink speed), but at most ``landing_reference_max_step_m`` below the
vehicle (a moving "carrot"; the paper allows trajectory references): far above the deck J1's pull then
does not overwhelm the J2 barrier, so the vehicle settles in the waiting region instead of diving on
arrival (measured with ``companion bench landing-numeric``).  While landing is requested but the gate is closed,
the z reference is ``reference.position_ned_m[2]`` but never lower than h_d + ``hold_height_margin_m``
above the deck.  With ``landing`` false the z reference is ``reference.position_ned_m[2]`` and J2 is off.

Output: the velocity (NED) and heading rate of the predicted state ``setpoint_lookahead_steps`` steps
ahead, clipped
to the configured speed and yaw-rate limits (the horizontal velocity is scaled, keeping its direction).
The instant was chosen with the landing benchmark (200 runs, first-order vehicle, τ = 0.2 s): 0.01 s
ahead (the paper) gives 34 % of touchdowns under 10° (100 runs; the vehicle barely accelerates, because
the state 0.01 s ahead hardly differs from the measured one), 0.05 s (next tick) 56 % (100 runs), 0.2 s
(≈ the velocity loop's time constant, i.e. v + τ·a) 98.5 %.  Default 20 steps; retune it to the
autopilot's velocity response.
Non-finite inputs or a solver failure give the safe fallback: zero velocity and yaw rate (hold) with the
reason; a NaN never leaves :meth:`MpcNe.solve`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import nlopt
import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.special import expit

from companion.pipeline import landing_cost
from companion.pipeline.uav_model import LiftedAxis, lifted_axis
from companion.schema.mpc import MpcConfig

# NLopt signals roundoff limits, forced stops and generic failures (nlopt.runtime_error) as exceptions; the
# objective closures track the best point seen, so a failure still leaves a usable iterate.
_NLOPT_ERRORS = (nlopt.RoundoffLimited, nlopt.ForcedStop, nlopt.runtime_error, ValueError, RuntimeError)

_ALGORITHMS = {
    "LD_LBFGS": nlopt.LD_LBFGS,
    "LD_SLSQP": nlopt.LD_SLSQP,
    "LD_MMA": nlopt.LD_MMA,
    "LD_CCSAQ": nlopt.LD_CCSAQ,
}


# --------------------------------------------------------------------------------------------- data types


@dataclass(frozen=True)
class MpcReference:
    """Where to go: position (NED, m), heading ψ* (rad, the tag's yaw), deck height (NED z of the pad, m).

    The height above the deck used by J2 is z̃ = ``deck_z_ned_m`` − z (≥ 0 above the deck)."""

    position_ned_m: np.ndarray
    heading_rad: float
    deck_z_ned_m: float


@dataclass(frozen=True)
class DeckTilt:
    """Deck roll b4 and pitch b5 (rad) on a uniform grid k·``step_s`` (s) starting at the solve time.

    The MPC reads it at t + mΔ, m = 1..Mp, by linear interpolation; beyond the last sample the last value
    is held (and before the first, the first).  ``ready`` carries the forecaster's readiness: J2 is never
    switched on with a forecast that is not ready.
    """

    step_s: float
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    ready: bool = True

    @classmethod
    def from_forecast(cls, forecast, t_s: float | None = None, step_s: float = 0.01, steps: int = 101) -> "DeckTilt":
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
        return cls(step_s, np.interp(grid, src, roll), np.interp(grid, src, pitch), ready)

    def sample(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Roll and pitch (rad) at times after the solve time (s), interpolated, end values held."""
        roll = np.asarray(self.roll_rad, dtype=float)
        pitch = np.asarray(self.pitch_rad, dtype=float)
        src = self.step_s * np.arange(roll.size)
        return np.interp(times_s, src, roll), np.interp(times_s, src, pitch)


@dataclass(frozen=True)
class MpcSolution:
    """One solve: the setpoint (NED velocity m/s, yaw rate rad/s), the plan and how it was found.

    ``predicted_states`` (Mp+1, 12) starts with the given state; ``inputs`` (Mc, 4) are the jerks.
    ``j1`` includes the soft-limit penalties of all four axes, ``j2`` is the landing term (0 while off).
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


# ------------------------------------------------------------------------------------ quadratic axis data


class _Axis:
    """Quadratic data of one axis: lifted model, weights, gains of the unconstrained optimum, limits.

    With X = F x0 + G U and e = X − r p*, J = eᵀWe + T‖D U − u0 e1‖² = UᵀHU + 2bᵀU + c,
    H = GᵀWG + T DᵀD, b = GᵀW(F x0 − r p*) − T u0 e1.
    """

    def __init__(self, lifted: LiftedAxis, weights: tuple[float, float, float], rate_weight: float,
                 v_max: float, a_max: float, w_v: float, w_a: float, u_max: float, max_iterations: int):
        mp, mc = lifted.prediction_steps, lifted.control_steps
        self.mp, self.mc = mp, mc
        self.F, self.G = lifted.F, lifted.G
        self.W = np.concatenate([np.full(mp, weights[0]), np.full(mp, weights[1]), np.full(mp, weights[2])])
        self.r = np.concatenate([np.ones(mp), np.zeros(2 * mp)])
        self.t = float(rate_weight)
        d = np.eye(mc) - np.eye(mc, k=-1)
        self.H = self.G.T @ (self.W[:, None] * self.G) + self.t * (d.T @ d)
        self.chol = cho_factor(self.H, lower=True)
        self.L = np.tril(self.chol[0])
        self.GW = self.G.T * self.W  # (mc, 3mp)
        self.GWF = self.GW @ self.F  # (mc, 3)
        self.GWr = self.GW @ self.r  # (mc,)
        self.Kx = -cho_solve(self.chol, self.GWF)
        self.Kr = cho_solve(self.chol, self.GWr)
        e1 = np.zeros(mc)
        e1[0] = 1.0
        self.Ku = self.t * cho_solve(self.chol, e1)
        self.lim = np.concatenate([np.full(mp, v_max), np.full(mp, a_max)])
        self.wl = np.concatenate([np.full(mp, w_v), np.full(mp, w_a)])
        self.u_max = float(u_max)
        self.step_s = float(lifted.step_s)
        self.max_iterations = int(max_iterations)
        self.Gva = self.G[mp:]
        self.K_aug = np.hstack([self.Kx, self.Kr[:, None], self.Ku[:, None]])  # U* = K_aug [x0, p*, u0]
        # Carrot start: [U; v/a rows] = C_aug [x0, p, u0]; its p-column c_p gives the direction.
        self.C_aug = np.vstack([self.K_aug, self.F[mp:] @ np.hstack([np.eye(3), np.zeros((3, 2))]) + self.Gva @ self.K_aug])
        c_p = self.C_aug[:, 3]
        self.C_p_sign = np.sign(c_p)
        with np.errstate(divide="ignore"):
            self.C_p_inv_abs = np.where(c_p != 0.0, 1.0 / np.abs(c_p), np.inf)
        self.C_lim = np.concatenate([np.full(mc, self.u_max), self.lim])
        # Unconstrained optimum and its prediction as one precomputed map of v = [x0, p*, u0]:
        # [U*; X*] = KP v, X* = F x0 + G U* = P v (P = F [I3 0] + G K_aug).
        p_aug = self.F @ np.hstack([np.eye(3), np.zeros((3, 2))]) + self.G @ self.K_aug
        self.KP = np.ascontiguousarray(np.vstack([self.K_aug, p_aug]))
        # Sound cheap test that U* respects the jerk bounds and the soft v/a limits: every such row of
        # C_aug v, divided by its limit, is at most Σ_j c_j |d_j| + c_t |p*| with d = [p − p*, v, a, u0]
        # (the rows depend on p and p* only through p − p*, up to roundoff, bounded by c_t |p*|).
        cn = self.C_aug / self.C_lim[:, None]
        self.bound_coef = tuple(float(c) for c in np.abs(cn[:, [0, 1, 2, 4]]).max(axis=0))
        self.bound_shift = float(np.abs(cn[:, 0] + cn[:, 3]).max())
        # J1 at U* (nothing binding) as a quadratic form in d: J* = c − bᵀH⁻¹b = dᵀ Q d (the objective
        # depends on p and p* only through p − p*, so p* = 0 and p = d_0).
        e_map = np.hstack([self.F, np.zeros((3 * mp, 1))])  # e = X − r p* at p* = 0 for [x0, u0]
        b_map = np.hstack([self.GWF, np.zeros((mc, 1))])
        b_map[0, 3] = -self.t
        q = e_map.T @ (self.W[:, None] * e_map)
        q[3, 3] += self.t
        q -= b_map.T @ cho_solve(self.chol, b_map)
        q = 0.5 * (q + q.T)
        self.Q_opt = q
        # Upper triangle, off-diagonal terms doubled: dᵀQd = Σ_i q_ii d_i² + Σ_{i<j} 2 q_ij d_i d_j.
        self._q = tuple(float(q[i, j] * (1.0 if i == j else 2.0)) for i in range(4) for j in range(i, 4))

    def limits_hold_bound(self, p: float, v: float, a: float, p_ref: float, u0: float) -> bool:
        """True if the cheap bound proves that U* (and its prediction) leaves no jerk bound and no soft
        limit active (state p, v, a, reference p*, previous jerk u0; floats).  False means: check exactly."""
        c = self.bound_coef
        bound = (c[0] * abs(p - p_ref) + c[1] * abs(v) + c[2] * abs(a) + c[3] * abs(u0)
                 + self.bound_shift * abs(p_ref))
        return bound <= 1.0 - 1e-9

    def optimal_cost(self, p: float, v: float, a: float, p_ref: float, u0: float) -> float:
        """J1 of the axis (quadratic part; the soft limits are 0) at the unconstrained optimum U*, dᵀQd."""
        d0 = p - p_ref
        q00, q01, q02, q03, q11, q12, q13, q22, q23, q33 = self._q
        return (d0 * (q00 * d0 + q01 * v + q02 * a + q03 * u0) + v * (q11 * v + q12 * a + q13 * u0)
                + a * (q22 * a + q23 * u0) + q33 * u0 * u0)

    # J1 of one axis (quadratic + soft limits) for inputs U; returns (X, j_quadratic, j_soft)
    def cost(self, x0: np.ndarray, p_ref: float, u0: float, u: np.ndarray) -> tuple[np.ndarray, float, float]:
        x = self.F @ x0 + self.G @ u
        e = x - self.r * p_ref
        h = np.diff(u, prepend=u0)
        jq = float(e @ (self.W * e) + self.t * (h @ h))
        ex = np.maximum(np.abs(x[self.mp:]) - self.lim, 0.0)
        return x, jq, float(self.wl @ (ex * ex))

    def linear_term(self, x0: np.ndarray, p_ref: float, u0: float) -> np.ndarray:
        """b of J = UᵀHU + 2bᵀU + c."""
        b = self.GWF @ x0 - self.GWr * p_ref
        b[0] -= self.t * u0
        return b

    def unconstrained(self, x0: np.ndarray, p_ref: float, u0: float) -> np.ndarray:
        """Minimiser of UᵀHU + 2bᵀU (bounds and soft limits ignored): U* = Kx x0 + Kr p* + Ku u0."""
        return self.K_aug @ np.array([x0[0], x0[1], x0[2], p_ref, u0])

    def carrot(self, x0: np.ndarray, p_ref: float, u0: float) -> np.ndarray:
        """A cheap start that (nearly) respects the limits: the unconstrained optimum towards the reference
        moved from the current position p0 by the largest fraction λ ∈ [0, 1] of (p* − p0) for which no jerk
        bound and no v/a soft limit is exceeded (limits already exceeded at λ = 0 are not made worse).
        Inputs and predicted v/a are affine in λ, c0 + λ c1 with c1 = c_p (p* − p0), so λ is closed-form."""
        p0 = float(x0[0])
        dp = float(p_ref) - p0
        c0 = self.C_aug @ np.array([x0[0], x0[1], x0[2], p0, u0])
        if dp == 0.0:
            return np.clip(c0[: self.mc], -self.u_max, self.u_max)
        # |c0 + λ c1| ≤ L with L = max(limit, |c0|): λ ≤ (L − sgn(c1)·c0) / |c1|.
        sgn = self.C_p_sign if dp > 0 else -self.C_p_sign
        room = np.maximum(self.C_lim, np.abs(c0)) - sgn * c0
        lam = min(1.0, max(0.0, float(np.min(room * self.C_p_inv_abs)) / abs(dp)))
        return np.clip(c0[: self.mc] + (lam * dp) * self.Kr, -self.u_max, self.u_max)

    def rollout(self, x0: np.ndarray, p_target: float, position_gain: float) -> np.ndarray:
        """A cheap start that respects the limits: a cascaded tracking law rolled out on the model in blocks
        of 5 steps (jerk constant per block, propagated exactly): v* = clip(k_p (p_target − p), ±v_max),
        a* = clip(8 (v* − v), ±a_max) (a* = 0 in the last two blocks), u = clip(0.8 (a* − a)/T_block, ±u_max);
        the last (held) input is 0.
        Used as the "descend" (a dive at the velocity limit: large k_p, target beneath the deck) and "wait"
        starts of the non-convex z problem."""
        p, v, a = float(x0[0]), float(x0[1]), float(x0[2])
        block = 5
        t = block * self.step_s
        t2, t3 = t * t / 2.0, t * t * t / 6.0
        vm, am, um = float(self.lim[0]), float(self.lim[self.mp]), self.u_max
        ka = 0.8 / t
        jerks = []
        settle = self.mc - 2 * block  # the last two blocks bring the acceleration to 0 (held jerk is 0)
        for k in range(0, self.mc - 1, block):
            vt = position_gain * (p_target - p)
            vt = vm if vt > vm else (-vm if vt < -vm else vt)
            if k < settle:
                at = 8.0 * (vt - v)
                at = am if at > am else (-am if at < -am else at)
            else:
                at = 0.0
            j = ka * (at - a)
            j = um if j > um else (-um if j < -um else j)
            jerks.append(j)
            p += v * t + a * t2 + j * t3
            v += a * t + j * t2
            a += j * t
        out = np.repeat(jerks, block)[: self.mc]
        out[-1] = 0.0
        return out

    def solve(self, x0: np.ndarray, p_ref: float, u0: float) -> tuple[np.ndarray, int, str]:
        """Exact minimiser of the convex piecewise-quadratic axis problem; returns (U, iterations, status).

        Closed form when nothing binds; otherwise a projected Newton method (Bertsekas 1982) on the exact
        piecewise-quadratic objective: Newton steps on the variables not held at a bound, with the Hessian
        of the hinge pieces active at the iterate, and an Armijo search along the projection arc.  On a
        piecewise quadratic it stops at the exact KKT point (a full step with unchanged active pieces)."""
        u = self.Kx @ x0 + self.Kr * p_ref + self.Ku * u0
        xva = self.F[self.mp:] @ x0 + self.Gva @ u
        if np.all(np.abs(u) <= self.u_max) and np.all(np.abs(xva) <= self.lim):
            return u, 0, "closed_form"
        return self._projected_newton(x0, p_ref, u0, self.carrot(x0, p_ref, u0))

    def _objective(self, b, x0va, u):
        xva = x0va + self.Gva @ u
        ex = np.abs(xva) - self.lim
        act = ex > 0.0
        exa = np.where(act, ex, 0.0)
        hu = self.H @ u
        return float(u @ hu + 2.0 * (b @ u) + self.wl @ (exa * exa)), hu, xva, act, exa

    def _projected_newton(self, x0, p_ref, u0, u):
        um = self.u_max
        b = self.linear_term(x0, p_ref, u0)
        x0va = self.F[self.mp:] @ x0
        value, hu, xva, act, exa = self._objective(b, x0va, u)
        scale = 1.0 + float(np.max(np.abs(b)))
        for it in range(1, self.max_iterations + 1):
            g = 2.0 * (hu + b)
            if act.any():
                g += self.Gva[act].T @ (2.0 * self.wl[act] * exa[act] * np.sign(xva[act]))
            bind = ((u <= -um) & (g > 0.0)) | ((u >= um) & (g < 0.0))
            free = ~bind
            if not free.any() or float(np.max(np.abs(g[free]))) <= 1e-10 * scale:
                return u, it, "projected_newton"
            hk = self.H
            if act.any():
                ga = self.Gva[act]
                hk = self.H + ga.T @ (self.wl[act][:, None] * ga)
            d = np.zeros(self.mc)
            d[free] = -0.5 * np.linalg.solve(hk[np.ix_(free, free)], g[free])
            step = 1.0
            while True:
                un = np.clip(u + step * d, -um, um)
                vn, hun, xvan, actn, exan = self._objective(b, x0va, un)
                if vn <= value + 1e-4 * float(g @ (un - u)) or step < 1e-6:
                    break
                step *= 0.5
            if vn > value:
                return u, it, "projected_newton"
            u, value, hu, xva, act, exa = un, vn, hun, xvan, actn, exan
        return u, self.max_iterations, "projected_newton:max_iterations"


# ------------------------------------------------------------------------------------ the landing z axis


class _LandingSolver:
    """The z axis with J2 (non-convex), solved with NLopt in whitened inputs y = Lᵀ U (see module docs)."""

    def __init__(self, axis: _Axis, cfg: MpcConfig):
        self.axis = axis
        self.cfg = cfg
        mp, mc = axis.mp, axis.mc
        self.mp, self.mc = mp, mc
        self.M = solve_triangular(axis.L.T, np.eye(mc), lower=False)  # U = M y, M = L⁻ᵀ
        self.hd = float(cfg.wait_height_m)
        # Branch constants of eq. 18 as s = a·h + c (σ(s) = f): upper a = −1/0.15, c = h_d/0.15; lower
        # a = 1/0.01, c = −0.1/0.01.
        self._up_a = -1.0 / landing_cost.UPPER_SCALE_M
        self._up_c = self.hd / landing_cost.UPPER_SCALE_M
        self._lo_a = 1.0 / landing_cost.LOWER_SCALE_M
        self._lo_c = -landing_cost.LOWER_CENTRE_M / landing_cost.LOWER_SCALE_M
        self._s_switch = self._up_a * landing_cost.SWITCH_HEIGHT_M + self._up_c
        # Lower-branch argument as a function of s: a_lo h + c_lo with h = (s − c_up)/a_up.
        self._lo_k = self._lo_a / self._up_a
        self._lo_s = self._lo_c - self._lo_a * self._up_c / self._up_a
        # Rows of the lifted map in whitened inputs, rescaled so that the objective needs few operations:
        # position rows give the upper-branch sigmoid argument s = a_up (deck − z) + c_up directly, v/a rows
        # are in units of their soft limit.
        self._row_scale = np.concatenate([np.full(mp, -self._up_a), 1.0 / axis.lim])
        g3w = (axis.G @ self.M) * self._row_scale[:, None]
        self.G3w = g3w
        # One stacked map per evaluation: X = A y + X0 = [y + b̃ (Mc); s (Mp); v/v_max, a/a_max (2Mp)].
        self._A = np.asfortranarray(np.vstack([np.eye(mc), g3w]))
        self._X0 = np.zeros(mc + 3 * mp)
        self._X = np.zeros(mc + 3 * mp)
        self._T = np.zeros(2 * mp)  # scratch
        self._F = np.zeros(mp)  # f(z̃_m) of the current evaluation
        self._W = np.zeros(mp)  # the tick's tilt weights α_L(b4² + b5²) (set in setup())
        self._ones = np.ones(mp)
        self._low = np.zeros(mp, dtype=bool)
        # Transposed maps for the gradient, dJ/dy = Aᵀ r with r = [y + b̃; f(1 − f); 2 w_l ℓ² ex]: the 2 of
        # d‖y + b̃‖²/dy is in the identity block, the tick's tilt weights α_L(b4² + b5²) are folded into the
        # position block by setup() (so the sigmoid slope needs no multiplication by them per evaluation).
        # _AT_s covers [yb; s] (no soft limit binding), _AT the full stack.
        self._AT = np.ascontiguousarray(np.vstack([np.eye(mc), g3w]).T)
        self._AT[:, :mc] *= 2.0
        self._AT_s = np.ascontiguousarray(self._AT[:, : mc + mp])
        self._GpT = np.ascontiguousarray(g3w[:mp].T)
        self._wl2_scaled = 2.0 * axis.wl * axis.lim**2  # soft-limit weights in limit units, doubled
        self._no_grad = np.zeros(0)
        self._F_aug = np.hstack([axis.F * self._row_scale[:, None],
                                 np.concatenate([np.ones(mp), np.zeros(2 * mp)])[:, None]])
        # b̃ = L⁻¹ b is affine in v = [x0 (3), z_ref, u0] (c, the J1_z minimum, is the axis' optimal_cost()).
        linv = solve_triangular(axis.L, np.eye(mc), lower=True)
        b_map = np.hstack([axis.GWF, -axis.GWr[:, None], np.zeros((mc, 1))])
        b_map[0, 4] = -axis.t
        self._bw_map = linv @ b_map
        # Per-solve data (set in setup()); _state = [c, evaluations, best f, best max s, best y, J2 of best y].
        self._c = 0.0
        self._deck = 0.0
        self._w = np.zeros(mp)
        self._state = [0.0, 0, math.inf, -math.inf, np.zeros(mc), 0.0]
        self.algorithm = _ALGORITHMS[cfg.solver_algorithm]
        self.opt = nlopt.opt(self.algorithm, mc)
        self._objective = self._make_objective()
        self.opt.set_min_objective(self._objective)
        self.opt.set_ftol_rel(cfg.solver_ftol_rel)
        # The re-solve in U with the jerk bounds (see _bounded()).
        self._LT = np.ascontiguousarray(axis.L.T)
        self._gy = np.zeros(mc)
        self._bounded_opt = nlopt.opt(nlopt.LD_LBFGS, mc)
        self._bounded_opt.set_lower_bounds(np.full(mc, -axis.u_max))
        self._bounded_opt.set_upper_bounds(np.full(mc, axis.u_max))
        self._bounded_opt.set_ftol_rel(cfg.solver_ftol_rel)

    @property
    def _evals(self) -> int:
        """Objective evaluations since the start of the current solve()."""
        return self._state[1]

    def _make_objective(self):
        """The objective in whitened coordinates with its analytic gradient (NLopt callback signature):
        J1_z + soft limits + J2 at y, gradient into ``grad`` (skipped when ``grad`` is empty).

        Written for few numpy calls per evaluation (the arrays are small, so the cost is the calls): one
        product X = A y + X0 gives y + b̃ (J1's quadratic part is ‖y + b̃‖² + c, c its minimum), the
        upper sigmoid argument s of every step and v, a in units of their soft limit (a limit binds where
        |row| > 1, the signed excess is row − clip(row, −1, 1)); the gradient is one product Aᵀ r with r
        written into X itself.  Heights on the lower branch of eq. 18 (z̃ < 0.16 m, i.e. s > s(0.16 m))
        use the lower branch's argument, affine in s: k s + c with k = a_lo/a_up; their slope is scaled by
        k.  Also tracks the number of evaluations and the best point (with its largest s)."""
        mc, mp = self.mc, self.mp
        A, X0, X, T, F, W, low = self._A, self._X0, self._X, self._T, self._F, self._W, self._low
        AT, AT_s = self._AT, self._AT_s
        yb = X[:mc]
        S = X[mc: mc + mp]
        VA = X[mc + mp:]
        X_s = X[: mc + mp]
        T_s = T[:mp]
        wl2 = self._wl2_scaled
        state = self._state
        s_switch = self._s_switch
        add, multiply, subtract, maximum, minimum = np.add, np.multiply, np.subtract, np.maximum, np.minimum
        copyto, greater = np.copyto, np.greater
        # ndarray methods and argmax/argmin are used where they are cheaper per call than the numpy functions
        # and ufunc reductions, and constants as arrays (a ufunc with a Python float converts it every call).
        SW, LOK, LOS = np.full(mp, s_switch), np.full(mp, self._lo_k), np.full(mp, self._lo_s)
        NEG1, POS1 = np.full(2 * mp, -1.0), np.full(2 * mp, 1.0)

        def objective(y, grad):
            state[1] += 1
            A.dot(y, out=X)
            add(X, X0, out=X)
            s_max = S.item(S.argmax())
            lower = s_max > s_switch
            if lower:
                greater(S, SW, out=low)
                multiply(S, LOK, out=T_s)
                add(T_s, LOS, out=T_s)
                copyto(S, T_s, where=low)
            expit(S, out=F)
            j2 = W.dot(F)
            value = yb.dot(yb) + state[0] + j2
            hinge = VA.item(VA.argmax()) > 1.0 or VA.item(VA.argmin()) < -1.0
            if hinge:
                maximum(VA, NEG1, out=T)
                minimum(T, POS1, out=T)
                subtract(VA, T, out=T)  # signed excess beyond the limit (limit units)
                multiply(wl2, T, out=VA)
                value += 0.5 * VA.dot(T)
            if grad.size:
                multiply(F, F, out=T_s)
                subtract(F, T_s, out=S)  # f(1 − f) = df/ds
                if lower:
                    multiply(S, LOK, out=T_s)
                    copyto(S, T_s, where=low)
                if hinge:
                    AT.dot(X, out=grad)
                else:
                    AT_s.dot(X_s, out=grad)
            value = float(value)
            if value < state[2]:
                state[2] = value
                state[3] = s_max
                state[4] = y.copy()
                state[5] = j2
            return value

        return objective

    def setup(self, x0: np.ndarray, z_ref: float, u0: float, deck_z: float, tilt_weight: np.ndarray) -> None:
        """Load one problem: z-axis state x0 [z, vz, az] (NED), J1 reference, previous jerk, deck height,
        α_L(b4² + b5²) at steps 1..Mp."""
        mc, mp = self.mc, self.mp
        z, vz, az = float(x0[0]), float(x0[1]), float(x0[2])
        np.dot(self._bw_map, np.array([z, vz, az, z_ref, u0]), out=self._X0[:mc])
        # c = e0ᵀWe0 + T u0² − ‖b̃‖², the unconstrained minimum of J1_z (as dᵀQd: no cancellation)
        self._c = self.axis.optimal_cost(z, vz, az, float(z_ref), float(u0))
        self._state[0] = self._c
        # s = a_up·deck + c_up − a_up·z on the position rows (the constant through the last column of F_aug).
        np.dot(self._F_aug, np.array([z, vz, az, self._up_a * deck_z + self._up_c]), out=self._X0[mc:])
        self._deck = float(deck_z)
        w = np.asarray(tilt_weight, dtype=float)
        self._w = w
        self._W[:] = w
        np.multiply(self._GpT, w, out=self._AT[:, mc: mc + mp])
        self._AT_s[:, mc:] = self._AT[:, mc: mc + mp]

    def j2_negligible(self) -> bool:
        """True when J2 cannot matter (after :meth:`setup`): J2 ≤ Σ α_L(b4² + b5²) for every plan (f ≤ 1),
        and every plan's J1_z is at least c − ‖b̃‖² (the unconstrained quadratic minimum), so if Σw is at
        most ``j2_negligible_rel`` times that, the J1-only optimum is within that relative gap."""
        return float(self._W.dot(self._ones)) <= self.cfg.j2_negligible_rel * self._c

    def objective_u(self, u: np.ndarray) -> float:
        """Objective J1_z + J2 at inputs U (after :meth:`setup`)."""
        return self.terms_u(u)[0]

    def terms_u(self, u: np.ndarray) -> tuple[float, float]:
        """(J1_z + J2, J2) at inputs U (after :meth:`setup`); leaves the solve's tracking untouched."""
        y = self.axis.L.T @ u
        saved = list(self._state)
        self._state[2] = math.inf
        value = self._objective(y, self._no_grad)
        j2 = float(self._state[5])
        self._state[:] = saved
        return value, j2

    def _run(self, y0: np.ndarray, max_evals: int) -> tuple[np.ndarray, float, int, float, float]:
        """One NLopt local solve from y0; returns (best y, best f, NLopt result code, largest s of best y,
        J2 of best y)."""
        state = self._state
        state[2] = math.inf
        state[3] = math.nan
        state[4] = y0.copy()
        state[5] = math.nan
        self.opt.set_maxeval(int(max_evals))
        code = 0
        try:
            self.opt.optimize(y0)
            code = self.opt.last_optimize_result()
        except nlopt.RoundoffLimited:
            code = nlopt.ROUNDOFF_LIMITED
        except _NLOPT_ERRORS:
            code = nlopt.FAILURE
        s_max = state[3]
        if not math.isfinite(state[2]):
            s_max = self._s_max(state[4])
        return state[4], state[2], code, s_max, float(state[5])

    def _s_max(self, y: np.ndarray) -> float:
        return float(np.max(self._X0[self.mc: self.mc + self.mp] + self.G3w[: self.mp] @ y))

    def min_height(self, y: np.ndarray) -> float:
        """Lowest predicted height above the deck (m) of the plan y (after :meth:`setup`)."""
        return self._height_of_s(self._s_max(y))

    def _height_of_s(self, s_max: float) -> float:
        return (s_max - self._up_c) / self._up_a

    def solve(self, warm: np.ndarray | None, descend, wait, land=None) -> tuple[np.ndarray, float, float, int, str]:
        """Basin-guarded solve; returns (U, objective J1_z + J2, J2, evaluations, status).

        NLopt from the warm start (``solver_max_evals``, at most ``solver_tick_max_evals`` −
        ``solver_probe_evals``); then probes from the starts of the other basins: "descend" (or "land" when
        that callable is given and its start has the lower objective; one more screening evaluation) unless
        the warm plan already reaches the deck (z̃ < 0.1 m) within the horizon, "wait" if it dips below h_d − 0.3 m
        (both while it is part-way down).  A probe start is screened first (one evaluation, no gradient): it
        is run (``solver_probe_evals``) only if its objective is at most (1 + ``solver_probe_screen``) times
        the best solution so far, and continued with the rest of the budget only if it is already better than
        that.  Every run of the tick draws from one budget of ``solver_tick_max_evals`` evaluations
        (counted, so the work is capped deterministically).  Without a warm start (first tick) "wait" takes
        the warm start's place.  ``descend`` and ``wait`` are callables returning the start inputs (only the
        needed one is built).
        """
        cfg = self.cfg
        self._state[1] = 0
        budget = cfg.solver_tick_max_evals
        probe_evals = cfg.solver_probe_evals
        lt = self._LT
        name_w = "warm"
        if warm is None:
            name_w, warm = "wait", wait()
        y_w, f_w, c_w, s_w, j_w = self._run(lt @ warm, min(cfg.solver_max_evals, budget - probe_evals))
        runs = [(name_w, y_w, f_w, c_w, j_w)]
        lowest = self._height_of_s(s_w)
        probes = []
        if lowest > landing_cost.LOWER_CENTRE_M:
            # not on the deck within the horizon: try diving, or landing smoothly (the better start of the two)
            probes.append(("descend", descend) if land is None else ("descend", descend, "land", land))
        if lowest < self.hd - 0.3:
            probes.append(("wait", wait))  # going through the barrier: try aborting
        f_best = f_w
        for probe in probes:
            left = budget - self._evals
            if left < 2:
                break
            name_p = probe[0]
            y0 = lt @ probe[1]()
            f0 = self._objective(y0, self._no_grad)
            if len(probe) > 2 and left >= 3:
                y1 = lt @ probe[3]()
                f1 = self._objective(y1, self._no_grad)
                if f1 < f0:
                    name_p, y0, f0 = probe[2], y1, f1
                left -= 1
            if not f0 <= (1.0 + cfg.solver_probe_screen) * f_best:
                continue
            y_p, f_p, c_p, _, j_p = self._run(y0, min(probe_evals, left - 1))
            left = budget - self._evals
            if f_p < f_best and c_p == nlopt.MAXEVAL_REACHED and left >= 1:
                y2, f2, c2, _, j2 = self._run(y_p, min(max(cfg.solver_max_evals - probe_evals, 1), left))
                if f2 <= f_p:
                    y_p, f_p, c_p, j_p = y2, f2, c2, j2
            runs.append((name_p, y_p, f_p, c_p, j_p))
            f_best = min(f_best, f_p)
        name, y, f, code, j2 = runs[0]
        for run in runs[1:]:
            if run[2] < f:
                name, y, f, code, j2 = run
        u = self.M @ y
        status = f"nlopt:{name}:{_RESULT_NAMES.get(code, code)}"
        um = self.axis.u_max
        if u.item(u.argmax()) > um or u.item(u.argmin()) < -um:
            u, f = self._bounded(np.clip(u, -um, um), max(budget - self._evals, 2 * probe_evals))
            j2 = self.terms_u(u)[1]
            status += "+bounded"
        return u, f, j2, self._evals, status

    def _bounded(self, u_start: np.ndarray, max_evals: int) -> tuple[np.ndarray, float]:
        """Re-solve in U with NLopt bounds (used only when the whitened solution leaves the jerk bounds),
        at most ``max_evals`` evaluations."""
        lt, l_, gy, no_grad, objective = self._LT, self.axis.L, self._gy, self._no_grad, self._objective
        best = [self.objective_u(u_start), u_start.copy()]

        def tracked(u, grad):
            if grad.size:
                value = objective(lt.dot(u), gy)
                l_.dot(gy, out=grad)  # dJ/dU = L dJ/dy
            else:
                value = objective(lt.dot(u), no_grad)
            if value < best[0]:
                best[0], best[1] = value, u.copy()
            return value

        opt = self._bounded_opt
        opt.set_min_objective(tracked)
        opt.set_maxeval(int(max_evals))
        try:
            opt.optimize(u_start)
        except _NLOPT_ERRORS:
            pass
        return np.clip(best[1], -self.axis.u_max, self.axis.u_max), float(best[0])


_RESULT_NAMES = {
    nlopt.SUCCESS: "success",
    nlopt.STOPVAL_REACHED: "stopval",
    nlopt.FTOL_REACHED: "ftol",
    nlopt.XTOL_REACHED: "xtol",
    nlopt.MAXEVAL_REACHED: "maxeval",
    nlopt.MAXTIME_REACHED: "maxtime",
    nlopt.ROUNDOFF_LIMITED: "roundoff",
    nlopt.FAILURE: "failure",
}


def landing_objective(cfg: MpcConfig, problem: LandingProblem, u: np.ndarray) -> float:
    """J1_z (quadratic + soft limits) + J2 of a :class:`LandingProblem` at inputs ``u`` (Mc,), computed
    directly from the lifted model and :mod:`landing_cost` (independent of the solver's whitened form)."""
    ax = _make_axes(cfg)[2]
    _, jq, js = ax.cost(problem.x0, problem.z_ref_m, problem.u0, np.asarray(u, float))
    x = ax.F @ problem.x0 + ax.G @ np.asarray(u, float)
    f = landing_cost.landing_weight(problem.deck_z_m - x[: ax.mp], cfg.wait_height_m)
    return jq + js + float(problem.tilt_weight @ f)


def solve_landing_reference(cfg: MpcConfig, problem: LandingProblem, random_starts: int = 12, seed: int = 0,
                            ) -> tuple[np.ndarray, float]:
    """Tight-tolerance multi-start reference solve of a :class:`LandingProblem` (for the objective gap).

    Starts: the controller's own solution, "descend now", "wait", J1-only optima towards 11 heights between
    the deck and 2 m above h_d, and ``random_starts`` seeded random perturbations; NLopt LD_LBFGS in U with
    the jerk bounds, ftol_rel 1e-13, up to 3000 evaluations each.  Returns (U, objective).
    """
    ax = _make_axes(cfg)[2]
    rng = np.random.default_rng(seed)
    x0, u0 = problem.x0, problem.u0
    starts = []
    if problem.inputs.size == ax.mc:
        starts.append(np.asarray(problem.inputs, float))
    for height in np.linspace(-cfg.landing_reference_below_deck_m, cfg.wait_height_m + 2.0, 11):
        starts.append(ax.solve(x0, problem.deck_z_m - height, u0)[0])
    starts.append(ax.solve(x0, problem.z_ref_m, u0)[0])
    starts.append(ax.solve(x0, min(x0[0], problem.deck_z_m - cfg.wait_height_m - cfg.hold_height_margin_m), u0)[0])
    for _ in range(random_starts):
        base = starts[int(rng.integers(len(starts)))]
        starts.append(np.clip(base + rng.normal(0.0, 0.3 * ax.u_max, ax.mc), -ax.u_max, ax.u_max))

    def obj(u, grad):
        x = ax.F @ x0 + ax.G @ u
        h = problem.deck_z_m - x[: ax.mp]
        f, slope = landing_cost.landing_weight_and_slope(h, cfg.wait_height_m)
        e = x - ax.r * problem.z_ref_m
        hu = np.diff(u, prepend=u0)
        ex = np.maximum(np.abs(x[ax.mp:]) - ax.lim, 0.0)
        value = e @ (ax.W * e) + ax.t * (hu @ hu) + ax.wl @ (ex * ex) + problem.tilt_weight @ f
        if grad.size:
            gx = 2.0 * ax.W * e
            gx[ax.mp:] += 2.0 * ax.wl * ex * np.sign(x[ax.mp:])
            gx[: ax.mp] -= problem.tilt_weight * slope
            gh = 2.0 * ax.t * hu
            grad[:] = ax.G.T @ gx + gh - np.append(gh[1:], 0.0)
        return float(value)

    best_u, best_f = None, math.inf
    seen = [math.inf, None]

    def tracked(u, grad):
        value = obj(u, grad)
        if value < seen[0]:
            seen[0], seen[1] = value, u.copy()
        return value

    for u_start in starts:
        seen[0], seen[1] = math.inf, None
        opt = nlopt.opt(nlopt.LD_LBFGS, ax.mc)
        opt.set_min_objective(tracked)
        opt.set_lower_bounds(np.full(ax.mc, -ax.u_max))
        opt.set_upper_bounds(np.full(ax.mc, ax.u_max))
        opt.set_ftol_rel(1e-13)
        opt.set_xtol_rel(1e-12)
        opt.set_maxeval(3000)
        try:
            opt.optimize(np.clip(u_start, -ax.u_max, ax.u_max))
        except _NLOPT_ERRORS:
            pass
        u = seen[1] if seen[1] is not None else np.clip(u_start, -ax.u_max, ax.u_max)
        f = landing_objective(cfg, problem, u)
        if f < best_f:
            best_u, best_f = u, f
    return best_u, best_f


# ------------------------------------------------------------------------------------ controllers


_AXES_CACHE: dict[MpcConfig, tuple[_Axis, _Axis, _Axis, _Axis]] = {}


def _make_axes(cfg: MpcConfig) -> tuple[_Axis, _Axis, _Axis, _Axis]:
    """The four axis problems (x, y, z, ψ) of a configuration, built once and cached."""
    axes = _AXES_CACHE.get(cfg)
    if axes is None:
        lifted = lifted_axis(cfg.step_s, cfg.prediction_steps, cfg.control_steps)
        n = cfg.newton_max_iterations
        xy = _Axis(lifted, (cfg.xy_position_weight, cfg.xy_velocity_weight, cfg.xy_acceleration_weight),
                   cfg.xy_input_rate_weight, cfg.velocity_max_m_s, cfg.acceleration_max_m_s2,
                   cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.jerk_max_m_s3, n)
        z = _Axis(lifted, (cfg.z_position_weight, cfg.z_velocity_weight, cfg.z_acceleration_weight),
                  cfg.z_input_rate_weight, cfg.vertical_velocity_max_m_s, cfg.vertical_acceleration_max_m_s2,
                  cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.jerk_max_m_s3, n)
        psi = _Axis(lifted, (cfg.heading_position_weight, cfg.heading_velocity_weight, cfg.heading_acceleration_weight),
                    cfg.heading_input_rate_weight, cfg.heading_rate_max_rad_s, cfg.heading_acceleration_max_rad_s2,
                    cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.heading_jerk_max_rad_s3, n)
        axes = (xy, xy, z, psi)
        if len(_AXES_CACHE) > 8:
            _AXES_CACHE.clear()
        _AXES_CACHE[cfg] = axes
    return axes


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class MpcNe:
    """MPC-NE (paper §III-B..D).  See the module docstring for the objective, solver and output."""

    name = "mpc_ne"

    def __init__(self, cfg: MpcConfig):
        problems = cfg.validate()
        if problems:
            raise ValueError("invalid MpcConfig: " + "; ".join(f"{k}: {m}" for k, m in problems))
        self.cfg = cfg
        self.axes = _make_axes(cfg)
        self.lifted = lifted_axis(cfg.step_s, cfg.prediction_steps, cfg.control_steps)
        self.landing_solver = _LandingSolver(self.axes[2], cfg)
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
        ok, reason, data = self._check_inputs(state, reference, deck, landing, t_s)
        if not ok:
            return self._fallback(data[0], reason)
        x0, pos, heading_ref, deck_z = data
        w = self._tilt_weight(deck) if landing else None
        mode = self._landing_mode(x0, pos, w, landing)
        return self._solve_mode(x0, pos, heading_ref, deck_z, w, mode, t_s)

    # ---------------------------------------------------------------- internals

    def _check_inputs(self, state, reference, deck, landing, t_s):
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
        """α_L (b4² + b5²) at t + mΔ, m = 1..Mp, or None when the forecast is unusable (missing, not ready,
        non-finite).  A forecast on the MPC's own grid is sliced; any other grid is interpolated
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
        return w

    def _landing_mode(self, x0, pos, w, landing) -> str:
        """"off" (no landing), "hold" (landing requested, J2 not allowed yet) or "j2"; ``w`` the tilt weight."""
        if not landing:
            self._gate_open = False
            return "off"
        cfg = self.cfg
        err = math.hypot(x0[0] - pos[0], x0[3] - pos[1])
        speed = math.hypot(x0[1], x0[4])
        k = cfg.landing_gate_hysteresis if self._gate_open else 1.0
        gate = err <= k * cfg.landing_xy_error_max_m and speed <= k * cfg.landing_horizontal_speed_max_m_s
        self._gate_open = gate
        return "j2" if gate and w is not None else "hold"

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

    def _solve_mode(self, x0, pos, heading_ref, deck_z, w, mode, t_s) -> MpcSolution:
        """Solve all four axes for a landing mode ("off", "hold", "j2", "descend" = blind descent of the
        standard baseline) with tilt weight ``w`` (J2 only in "j2")."""
        cfg = self.cfg
        mp, mc = cfg.prediction_steps, cfg.control_steps
        ax_z = self.axes[2]
        warm_z, u0 = self._warm(t_s)
        xl = x0.tolist()
        ul = u0.tolist()
        zs = x0[6:9]
        heading_target = xl[9] + _wrap(heading_ref - xl[9])
        if mode in ("j2", "descend"):
            z_ref = deck_z + cfg.landing_reference_below_deck_m
            if cfg.landing_reference_max_step_m > 0.0:
                z_ref = min(z_ref, xl[6] + cfg.landing_reference_max_step_m)
        elif mode == "hold":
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
        if mode == "j2":
            hold_ref = min(xl[6], deck_z - cfg.wait_height_m - cfg.hold_height_margin_m)
            solver = self.landing_solver
            solver.setup(zs, z_ref, ul[2], deck_z, w)
            if solver.j2_negligible():
                # J2 ≤ Σw for every plan and J1_z ≥ solver.c_min: the quadratic optimum is within the bound.
                uz, it, st = ax_z.solve(zs, z_ref, ul[2])
                fz, j2 = solver.terms_u(uz)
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
            # The solver's objective is J1_z + J2 (J2 tracked with it: eq. 18 is not evaluated again).
            j1 += fz - j2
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
        status = mode if not statuses else mode + " " + " ".join(statuses)
        return MpcSolution(vel, yaw_rate, states, np.ascontiguousarray(u.T), j1, j2, int(iterations), status,
                           None, True, mode == "j2")

    def _clip(self, vel: np.ndarray, yaw_rate: float) -> tuple[np.ndarray, float]:
        cfg = self.cfg
        hmax = cfg.setpoint_horizontal_speed_max_m_s
        hs = math.hypot(vel[0], vel[1])
        if hs > hmax:
            vel[:2] *= hmax / hs
        vel[2] = min(max(vel[2], -cfg.setpoint_vertical_speed_max_m_s), cfg.setpoint_vertical_speed_max_m_s)
        ymax = cfg.setpoint_yaw_rate_max_rad_s
        return vel, min(max(yaw_rate, -ymax), ymax)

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
        ok, reason, data = self.core._check_inputs(state, reference, None, landing, t_s)
        if not ok:
            return self.core._fallback(data[0], reason)
        x0, pos, heading_ref, deck_z = data
        cfg = self.cfg
        if not landing:
            self.delay_s, self._elapsed_s, self._last_t, self._descending = None, 0.0, None, False
            return self.core._solve_mode(x0, pos, heading_ref, deck_z, None, "off", t_s)
        dt = cfg.control_period_s
        if t_s is not None:
            dt = 0.0 if self._last_t is None else max(float(t_s) - self._last_t, 0.0)
            self._last_t = float(t_s)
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
        mode = "descend" if self._descending else "hold"
        return self.core._solve_mode(x0, pos, heading_ref, deck_z, None, mode, t_s)


def make_controller(cfg: MpcConfig) -> MpcNe | StandardMpc:
    """The controller selected by ``cfg.controller``: MPC-NE or the "standard" baseline (same solve())."""
    if cfg.controller == "standard":
        return StandardMpc(cfg)
    return MpcNe(cfg)
