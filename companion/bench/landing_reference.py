"""Reference (oracle) solve of one tick's z-axis landing problem, for the objective gap of
``companion bench mpc`` and the MPC tests: a tight-tolerance multi-start NLopt solve, independent of the
controller's whitened form and basin guard.  Not used by the controller."""

from __future__ import annotations

import math

import nlopt
import numpy as np

from companion.pipeline import landing_cost
from companion.pipeline.mpc.axis import make_axes
from companion.pipeline.mpc.landing_solver import NLOPT_ERRORS, contact_weight, flare_excess, landing_objective
from companion.pipeline.mpc.types import LandingProblem
from companion.schema.mpc import MpcConfig


def solve_landing_reference(cfg: MpcConfig, problem: LandingProblem, random_starts: int = 12, seed: int = 0,
                            ) -> tuple[np.ndarray, float]:
    """Tight-tolerance multi-start reference solve of a :class:`LandingProblem` (for the objective gap).

    Starts: the controller's own solution, "descend now", "wait", J1-only optima towards 11 heights between
    the deck and 2 m above h_d, and ``random_starts`` seeded random perturbations; NLopt LD_LBFGS in U with
    the jerk bounds, ftol_rel 1e-13, up to 3000 evaluations each.  Returns (U, objective).
    """
    ax = make_axes(cfg)[2]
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

    wc = cfg.landing_contact_speed_weight
    wf = cfg.landing_flare_weight
    kf = cfg.landing_flare_rate_1_s

    def obj(u, grad):
        x = ax.F @ x0 + ax.G @ u
        h = problem.deck_z_m - x[: ax.mp]
        f, slope = landing_cost.landing_weight_and_slope(h, cfg.wait_height_m)
        e = x - ax.r * problem.z_ref_m
        hu = np.diff(u, prepend=u0)
        ex = np.maximum(np.abs(x[ax.mp:]) - ax.lim, 0.0)
        v = x[ax.mp: 2 * ax.mp]
        phi = contact_weight(h)
        gf = flare_excess(cfg, h, v)
        value = e @ (ax.W * e) + ax.t * (hu @ hu) + ax.wl @ (ex * ex) + problem.tilt_weight @ f + wc * (phi @ (v * v)) \
            + wf * (gf @ gf)
        if grad.size:
            gx = 2.0 * ax.W * e
            gx[ax.mp:] += 2.0 * ax.wl * ex * np.sign(x[ax.mp:])
            gx[: ax.mp] -= problem.tilt_weight * slope
            gx[ax.mp: 2 * ax.mp] += 2.0 * wc * phi * v
            gx[: ax.mp] += wc * v * v * phi * (1.0 - phi) / landing_cost.LOWER_SCALE_M  # dφ/dz (h = deck − z)
            gx[ax.mp: 2 * ax.mp] += 2.0 * wf * gf
            gx[: ax.mp] += 2.0 * wf * gf * kf * (h > 0.0)  # d(v − κ z̃)/dz = κ (h = deck − z)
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
        except NLOPT_ERRORS:
            pass
        u = seen[1] if seen[1] is not None else np.clip(u_start, -ax.u_max, ax.u_max)
        f = landing_objective(cfg, problem, u)
        if f < best_f:
            best_u, best_f = u, f
    return best_u, best_f
