"""The quadratic axis problem of MPC-NE (paper eq. 16 with J2 off) and its exact solver.

Per axis i ∈ {x, y, z, ψ} (decoupled; frames and units as in :mod:`companion.pipeline.mpc`):

    J1_i = Σ_{m=1..Mp} x̃_mᵀ S_i x̃_m + T_i h_m²  +  w_v Σ (|v_m| − v_max)₊² + w_a Σ (|a_m| − a_max)₊²
    x̃_m = [p_m − p*, v_m, a_m],  h_m = u_m − u_{m−1},  |u_m| ≤ u_max,  X = F x0 + G U (lifted eq. 13–15).

A convex piecewise-quadratic QP in the Mc inputs.  Its unconstrained optimum is linear in (x0, p*, u0):
U* = Kx x0 + Kr p* + Ku u0 with gains from a Cholesky factorisation of H = GᵀWG + T DᵀD built once per
configuration; U* and its prediction X* = F x0 + G U* come from one precomputed (Mc + 3Mp) × 5 map, and
its J1 is a precomputed quadratic form dᵀQd in d = [p − p*, v, a, u0].  Whether U* leaves the jerk bounds
or its predicted v/a cross a soft limit is first decided by a cheap sound bound, else exactly; if it
does, a projected Newton method (Bertsekas 1982) on the exact piecewise-quadratic objective takes over
from a cheap limit-respecting start, ending at the exact KKT point.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from companion.pipeline.uav_model import LiftedAxis, lifted_axis
from companion.schema.mpc import MpcConfig


class QuadraticAxis:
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
        lam = min(1.0, max(0.0, float((room * self.C_p_inv_abs).min()) / abs(dp)))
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
        if (np.abs(u) <= self.u_max).all() and (np.abs(xva) <= self.lim).all():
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
        scale = 1.0 + float(np.abs(b).max())
        for it in range(1, self.max_iterations + 1):
            g = 2.0 * (hu + b)
            if act.any():
                g += self.Gva[act].T @ (2.0 * self.wl[act] * exa[act] * np.sign(xva[act]))
            bind = ((u <= -um) & (g > 0.0)) | ((u >= um) & (g < 0.0))
            free = ~bind
            if not free.any() or float(np.abs(g[free]).max()) <= 1e-10 * scale:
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



_AXES_CACHE: dict[MpcConfig, tuple[QuadraticAxis, QuadraticAxis, QuadraticAxis, QuadraticAxis]] = {}


def make_axes(cfg: MpcConfig) -> tuple[QuadraticAxis, QuadraticAxis, QuadraticAxis, QuadraticAxis]:
    """The four axis problems (x, y, z, ψ) of a configuration, built once and cached."""
    axes = _AXES_CACHE.get(cfg)
    if axes is None:
        lifted = lifted_axis(cfg.step_s, cfg.prediction_steps, cfg.control_steps)
        n = cfg.newton_max_iterations
        xy = QuadraticAxis(lifted, (cfg.xy_position_weight, cfg.xy_velocity_weight, cfg.xy_acceleration_weight),
                   cfg.xy_input_rate_weight, cfg.velocity_max_m_s, cfg.acceleration_max_m_s2,
                   cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.jerk_max_m_s3, n)
        z = QuadraticAxis(lifted, (cfg.z_position_weight, cfg.z_velocity_weight, cfg.z_acceleration_weight),
                  cfg.z_input_rate_weight, cfg.vertical_velocity_max_m_s, cfg.vertical_acceleration_max_m_s2,
                  cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.jerk_max_m_s3, n)
        psi = QuadraticAxis(lifted, (cfg.heading_position_weight, cfg.heading_velocity_weight, cfg.heading_acceleration_weight),
                    cfg.heading_input_rate_weight, cfg.heading_rate_max_rad_s, cfg.heading_acceleration_max_rad_s2,
                    cfg.soft_velocity_weight, cfg.soft_acceleration_weight, cfg.heading_jerk_max_rad_s3, n)
        axes = (xy, xy, z, psi)
        if len(_AXES_CACHE) > 8:
            _AXES_CACHE.clear()
        _AXES_CACHE[cfg] = axes
    return axes
