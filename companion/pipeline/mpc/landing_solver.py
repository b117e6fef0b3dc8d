"""The z axis of MPC-NE with the landing cost J2 on (paper eq. 16–18): non-convex, solved with NLopt.

J_z = J1_z (:mod:`companion.pipeline.mpc.axis`) + J2 + J3,  J2 = α_L Σ_{m=1..Mp} f(z̃_m)(b4,m² + b5,m²)
(:mod:`companion.pipeline.landing_cost`), and the contact term (not in the paper, whose J2 leaves the touchdown
speed free)

    J3 = w_c Σ_{m=1..Mp} φ(z̃_m) v_m²,   φ(z̃) = 1 − σ((z̃ − 0.1)/0.01)

with w_c = ``landing_contact_speed_weight`` and v_m the planned vertical speed (relative to the deck: the
controller plans z in the frame moving with the deck, :mod:`companion.pipeline.mpc.response`).  φ is the
complement of eq. 18's lower branch: ≈ 1 where eq. 18 counts the vehicle as on the deck (z̃ < 0.1 m), so J3
prices the speed at and after contact and the plan arrives softly.

The flare bound (also not in the paper) is a soft state constraint on the same planned relative speed, a
"glide slope" that tightens as the deck comes closer:

    v_m ≤ b(z̃_m) = v_td + κ · max(z̃_m, 0),   J_f = w_f Σ_{m=1..Mp} (v_m − b(z̃_m))₊²

with v_td = ``landing_touchdown_speed_m_s`` (the sink speed at contact), κ = ``landing_flare_rate_1_s`` and
w_f = ``landing_flare_weight`` (0 = off).  Following the bound from above, z̃ decays as dz̃/dt = −(v_td + κ z̃):
the plan starts braking at z̃ = (v − v_td)/κ and arrives at v_td whatever instant J2 chose for the contact, so
J2 keeps the timing and the bound only adds the short flare (≈ ln(v/v_td)/κ s) to the dive.  Far above the
deck b exceeds the velocity limit and the bound is inactive.  J_f is added to J3 in the figures (``j3``:
the contact terms).

NLopt (``solver_algorithm``, default LD_LBFGS) with the analytic gradient works in whitened inputs
y = Lᵀ U (H = L Lᵀ), in which J1's quadratic part is ‖y + b̃‖² + const: perfectly conditioned, so few
evaluations are needed, each one stacked matrix-vector product for the value and one for the gradient (see
:meth:`LandingSolver._make_objective`).  Basin guard: NLopt runs from the previous solution shifted by the
elapsed ticks (``solver_max_evals``), then from the start(s) of the other basin(s), each with
``solver_probe_evals``: "descend" (a dive at the velocity limit) or "land" (the J1-only optimum towards
2 × ``landing_reference_below_deck_m`` inside the deck, a smooth touchdown; the one whose start screens
lower is run) unless the warm plan already reaches the deck within the horizon, "wait" (climb/hold to
h_d + ``hold_height_margin_m``) if it dips below h_d − 0.3 m; a probe start whose objective exceeds
(1 + ``solver_probe_screen``) times the best solution so far is dropped after that one evaluation; a probe
that is already better is continued with the rest of the budget; the best plan wins.  All runs of a tick
share ``solver_tick_max_evals`` evaluations (a deterministic cap on the work per tick).  The jerk bounds
are not passed to the whitened problem; if its solution leaves them the problem is re-solved in U with
NLopt bounds from the clipped point.  No randomness, no clock.
"""

from __future__ import annotations

import math

import nlopt
import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import expit

from companion.pipeline import landing_cost
from companion.pipeline.mpc.axis import QuadraticAxis, make_axes
from companion.pipeline.mpc.types import LandingProblem
from companion.schema.mpc import MpcConfig

#: NLopt signals roundoff limits, forced stops and generic failures (nlopt.runtime_error) as exceptions; the
#: objective closures track the best point seen, so a failure still leaves a usable iterate.
NLOPT_ERRORS = (nlopt.RoundoffLimited, nlopt.ForcedStop, nlopt.runtime_error, ValueError, RuntimeError)

_ALGORITHMS = {
    "LD_LBFGS": nlopt.LD_LBFGS,
    "LD_SLSQP": nlopt.LD_SLSQP,
    "LD_MMA": nlopt.LD_MMA,
    "LD_CCSAQ": nlopt.LD_CCSAQ,
}


class LandingSolver:
    """The z axis with J2 (non-convex), solved with NLopt in whitened inputs y = Lᵀ U (see module docs)."""

    def __init__(self, axis: QuadraticAxis, cfg: MpcConfig):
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
        # The contact term J3 (module docstring): its weight in limit units (v = VA·v_max) and the transposed
        # maps of its two row groups for the gradient: [velocity rows | position (s) rows].
        self._wc = float(cfg.landing_contact_speed_weight) * float(axis.lim[0]) ** 2
        self._GcT = np.ascontiguousarray(np.hstack([g3w[mp: 2 * mp].T, g3w[:mp].T]))
        # The flare bound (module docstring) in the units of the rows: v/v_max on the velocity rows, s on the
        # position rows with z̃ = (s − c_up)/a_up; penalty weight in limit units.
        vlim = float(axis.lim[0])
        self._wf = float(cfg.landing_flare_weight) * vlim ** 2
        self._flare_v = float(cfg.landing_touchdown_speed_m_s) / vlim
        self._flare_k = float(cfg.landing_flare_rate_1_s) / vlim
        # Per-solve data (set in setup()); _state = [c, evaluations, best f, best max s, best y, J2 of best y,
        # J3 of the last evaluation, evaluation count at which the current NLopt run must stop].
        self._c = 0.0
        self._deck = 0.0
        self._w = np.zeros(mp)
        self._state = [0.0, 0, math.inf, -math.inf, np.zeros(mc), 0.0, 0.0, math.inf]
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
        k.  J3 (when its weight is positive) is computed from the same rows before they are overwritten: φ from
        the lower-branch argument of every step, v from the velocity rows; its gradient is one more product with
        the transposed [velocity | position] rows.  Also tracks the number of evaluations and the best point
        (with its largest s)."""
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
        wc = self._wc
        contact = wc > 0.0
        GcT = self._GcT
        NLOK, NLOS = np.full(mp, -self._lo_k), np.full(mp, -self._lo_s)
        PH, V2, RC = np.zeros(mp), np.zeros(mp), np.zeros(2 * mp)
        RCv, RCs = RC[:mp], RC[mp:]
        VV = VA[:mp]
        gc = np.zeros(mc)
        WC1, WC2 = np.full(mp, wc), np.full(mp, 2.0 * wc)
        # Flare bound: b/v_max = v_td' + κ' max(z̃, 0), z̃ = (s − c_up)/a_up, i.e. κ' z̃ = KS·s + KC; the excess
        # g = VV − b (limit units) and its gradient rows [dJ_f/dVV | dJ_f/ds].
        wf = self._wf
        flare = wf > 0.0
        KS = np.full(mp, self._flare_k / self._up_a)
        KC = np.full(mp, -self._flare_k * self._up_c / self._up_a)
        VTD = np.full(mp, self._flare_v)
        ZERO = np.zeros(mp)
        BF, GF, HP, RF = np.zeros(mp), np.zeros(mp), np.zeros(mp, dtype=bool), np.zeros(2 * mp)
        RFv, RFs = RF[:mp], RF[mp:]
        WF2, NWF2K = np.full(mp, 2.0 * wf), np.full(mp, -2.0 * wf * self._flare_k / self._up_a)

        forced_stop = nlopt.ForcedStop

        def objective(y, grad):
            if state[1] >= state[7]:
                # NLopt's maxeval is not a hard cap (L-BFGS may evaluate beyond it inside a line search):
                # the run's budget is enforced here, the best point so far is kept.
                raise forced_stop("evaluation budget of the run reached")
            state[1] += 1
            A.dot(y, out=X)
            add(X, X0, out=X)
            j3 = 0.0
            if contact:
                multiply(S, NLOK, out=PH)
                add(PH, NLOS, out=PH)
                expit(PH, out=PH)  # φ(z̃_m)
                multiply(VV, VV, out=V2)
                j3 = wc * PH.dot(V2)
                if grad.size:
                    multiply(PH, VV, out=RCv)
                    multiply(RCv, WC2, out=RCv)  # dJ3/dv = 2 w_c φ v (limit units)
                    multiply(PH, PH, out=RCs)
                    subtract(PH, RCs, out=RCs)  # φ(1 − φ)
                    multiply(RCs, V2, out=RCs)
                    multiply(RCs, NLOK, out=RCs)
                    multiply(RCs, WC1, out=RCs)  # dJ3/ds = w_c v² dφ/ds, dφ/ds = φ(1 − φ)·(−k)
            flare_on = False
            if flare:
                multiply(S, KS, out=BF)
                add(BF, KC, out=BF)  # κ' z̃
                greater(BF, ZERO, out=HP)  # above the deck: the bound slopes with the height
                maximum(BF, ZERO, out=BF)
                add(BF, VTD, out=BF)  # b / v_max
                subtract(VV, BF, out=GF)
                maximum(GF, ZERO, out=GF)  # (v − b)₊ in limit units
                if GF.item(GF.argmax()) > 0.0:
                    flare_on = True
                    j3 += wf * GF.dot(GF)
                    if grad.size:
                        multiply(GF, WF2, out=RFv)  # dJ_f/dVV = 2 w_f g₊
                        multiply(GF, NWF2K, out=RFs)  # dJ_f/ds = −2 w_f g₊ κ'/a_up where z̃ > 0
                        multiply(RFs, HP, out=RFs)
            state[6] = j3
            s_max = S.item(S.argmax())
            lower = s_max > s_switch
            if lower:
                greater(S, SW, out=low)
                multiply(S, LOK, out=T_s)
                add(T_s, LOS, out=T_s)
                copyto(S, T_s, where=low)
            expit(S, out=F)
            j2 = W.dot(F)
            value = yb.dot(yb) + state[0] + j2 + j3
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
                if contact:
                    GcT.dot(RC, out=gc)
                    add(grad, gc, out=grad)
                if flare_on:
                    GcT.dot(RF, out=gc)
                    add(grad, gc, out=grad)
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

    def j2_negligible(self, j3_at_quadratic: float = 0.0) -> bool:
        """True when J2 and J3 cannot matter (after :meth:`setup`): J2 ≤ Σ α_L(b4² + b5²) for every plan
        (f ≤ 1), J3 ≥ 0, and every plan's J1_z is at least c (the unconstrained quadratic minimum); so if Σw plus
        J3 at the J1-only optimum (``j3_at_quadratic``) is at most ``j2_negligible_rel`` times c, that optimum
        is within that relative gap."""
        return float(self._W.dot(self._ones)) + j3_at_quadratic <= self.cfg.j2_negligible_rel * self._c

    def objective_u(self, u: np.ndarray) -> float:
        """Objective J1_z + J2 at inputs U (after :meth:`setup`)."""
        return self.terms_u(u)[0]

    def terms_u(self, u: np.ndarray) -> tuple[float, float, float]:
        """(J1_z + J2 + J3, J2, J3) at inputs U (after :meth:`setup`); leaves the solve's tracking untouched."""
        y = self.axis.L.T @ u
        saved = list(self._state)
        self._state[2] = math.inf
        value = self._objective(y, self._no_grad)
        j2, j3 = float(self._state[5]), float(self._state[6])
        self._state[:] = saved
        return value, j2, j3

    def _run(self, y0: np.ndarray, max_evals: int) -> tuple[np.ndarray, float, int, float, float]:
        """One NLopt local solve from y0; returns (best y, best f, NLopt result code, largest s of best y,
        J2 of best y)."""
        state = self._state
        state[2] = math.inf
        state[3] = math.nan
        state[4] = y0.copy()
        state[5] = math.nan
        self.opt.set_maxeval(int(max_evals))
        state[7] = state[1] + int(max_evals)
        code = 0
        try:
            self.opt.optimize(y0)
            code = self.opt.last_optimize_result()
        except nlopt.RoundoffLimited:
            code = nlopt.ROUNDOFF_LIMITED
        except nlopt.ForcedStop:
            code = nlopt.MAXEVAL_REACHED
        except NLOPT_ERRORS:
            code = nlopt.FAILURE
        finally:
            state[7] = math.inf
        s_max = state[3]
        if not math.isfinite(state[2]):
            s_max = self._s_max(state[4])
        return state[4], state[2], code, s_max, float(state[5])

    def _s_max(self, y: np.ndarray) -> float:
        return float((self._X0[self.mc: self.mc + self.mp] + self.G3w[: self.mp] @ y).max())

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
        except NLOPT_ERRORS:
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
    """J1_z (quadratic + soft limits) + J2 + J3 of a :class:`LandingProblem` at inputs ``u`` (Mc,), computed
    directly from the lifted model and :mod:`landing_cost` (independent of the solver's whitened form)."""
    ax = make_axes(cfg)[2]
    _, jq, js = ax.cost(problem.x0, problem.z_ref_m, problem.u0, np.asarray(u, float))
    x = ax.F @ problem.x0 + ax.G @ np.asarray(u, float)
    h = problem.deck_z_m - x[: ax.mp]
    f = landing_cost.landing_weight(h, cfg.wait_height_m)
    v = x[ax.mp: 2 * ax.mp]
    j3 = cfg.landing_contact_speed_weight * float(contact_weight(h) @ (v * v))
    j3 += cfg.landing_flare_weight * float(np.sum(flare_excess(cfg, h, v) ** 2))
    return jq + js + float(problem.tilt_weight @ f) + j3


def flare_excess(cfg: MpcConfig, height_m: np.ndarray, speed_m_s: np.ndarray) -> np.ndarray:
    """(v − b(z̃))₊ of the flare bound (module docstring), m/s, for heights above the deck ``height_m`` (m) and
    planned vertical speeds relative to the deck ``speed_m_s`` (m/s, positive towards the deck)."""
    h = np.asarray(height_m, float)
    bound = cfg.landing_touchdown_speed_m_s + cfg.landing_flare_rate_1_s * np.maximum(h, 0.0)
    return np.maximum(np.asarray(speed_m_s, float) - bound, 0.0)


def contact_weight(height_m: np.ndarray) -> np.ndarray:
    """φ(z̃) = 1 − σ((z̃ − 0.1)/0.01) of the contact term J3 (module docstring), for heights above the deck (m)."""
    return expit(-(np.asarray(height_m, float) - landing_cost.LOWER_CENTRE_M) / landing_cost.LOWER_SCALE_M)
