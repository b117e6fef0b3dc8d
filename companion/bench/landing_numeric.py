"""`companion bench landing-numeric`: the paper's numerical landing experiment (§IV, Fig. 5), MPC-NE vs the
"standard MPC" baseline.

    companion bench landing-numeric [--runs 200] [--seed 0] [--json] [--plot PATH] [--heave]
        [--vehicle first-order|ideal] [--tau-s 0.2] [--lookahead-steps N] [--time-cap-s 150] [--jobs N]

Set-up (one run per seed s = seed + i):

* Deck: :func:`sitl.sea.paper_harsh` with seed s (4 roll + 5 pitch modes, tilt up to 0.5 rad), pad centre
  at the NED origin, deck plane z = 0 (plus the sea's heave with ``--heave``).
* Vehicle: a point (the landing gear) 3 m above the deck, at rest above the pad, heading 0.  It follows the
  controller's NED velocity setpoint through a first-order response v̇ = (v_sp − v)/τ per axis
  (τ = ``--tau-s``, 0.2 s; exact discretisation at 0.01 s), its acceleration being (v_sp − v)/τ, and the
  yaw rate alike.  ``--vehicle ideal`` instead flies the controller's own predicted trajectory exactly
  (the model state one tick ahead), i.e. no model mismatch.
* Controller at 20 Hz, landing requested from t = 0, with TRUE knowledge of the future deck motion: the
  deck tilt over the horizon is sampled from the sea itself (no forecaster), the deck height is the true
  current one.  The standard baseline (which ignores the tilt; it is given no forecast) gets a seeded
  delay uniform in [0, 100] s.
* Touchdown = first contact of the point with the deck plane (crossing time interpolated inside the 0.01 s
  step); its tilt arccos(cos b4 cos b5) is recorded.  A run that has not touched down after
  ``--time-cap-s`` (150 s) is a timeout: it counts in the denominator of every share and is reported.

Printed: share of touchdowns under 5/10/15/20° (over all runs), time to touchdown (median, p90, over the
runs that touched down), timeouts, sink speed at touchdown.  ``--plot PATH`` writes a histogram of the
touchdown tilts of both controllers like the paper's Fig. 5 (matplotlib, Agg).

JSON: ``{"mpc_ne": {"under_deg": {"5": .., "10": .., "15": .., "20": ..}, "time_to_touchdown_s": {"median":
.., "p90": ..}, "timeouts": .., "runs": ..}, "standard": {...}, "setup": {...}}`` (shares as fractions).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
from dataclasses import dataclass

import numpy as np

from companion.pipeline.mpc import DeckTilt, MpcReference, make_controller
from companion.schema.mpc import MpcConfig
from sitl.sea import paper_harsh

THRESHOLDS_DEG = (5, 10, 15, 20)
START_HEIGHT_M = 3.0
TICK_S = 0.05
SUBSTEP_S = 0.01


@dataclass(frozen=True)
class RunResult:
    """One landing: touchdown time (s from the start; None on timeout), tilt (rad), sink speed relative to
    the deck (m/s, down positive), horizontal offset from the pad centre (m), and per-tick solve records."""

    seed: int
    touchdown_s: float | None
    tilt_rad: float | None
    sink_m_s: float | None
    offset_m: float | None
    ticks: int


def _deck_plane_z(sea, t: float, x: float, y: float, heave: bool) -> tuple[float, float, float, float]:
    """Deck plane height (NED z) under (x, y) at t, with roll, pitch and the pad-centre z (DESIGN.md §2)."""
    m = sea.sample(np.array([t]))
    roll, pitch = float(m.roll_rad[0]), float(m.pitch_rad[0])
    zc = float(m.heave_m[0]) if heave else 0.0
    # Plane through the pad centre with normal R_y(pitch) R_x(roll) e_z.
    z = zc - math.tan(pitch) * x + math.tan(roll) * y / math.cos(pitch)
    return z, roll, pitch, zc


def simulate_landing(cfg: MpcConfig, seed: int, heave: bool = False, vehicle: str = "first-order", tau_s: float = 0.2,
                     time_cap_s: float = 150.0, on_tick=None, controller_factory=None) -> RunResult:
    """One closed-loop landing on the harsh deck of ``seed`` (see the module docstring).

    ``on_tick(controller, state, reference, deck, t_s, solution)`` is called after each solve (benchmarks
    use it to time and to re-solve ticks); the controller is ``make_controller(cfg)`` with the standard
    baseline's delay seeded by ``seed`` (or ``controller_factory(cfg)`` when given).
    """
    cfg = dataclasses.replace(cfg, standard_seed=int(seed))
    ctrl = (controller_factory or make_controller)(cfg)
    sea = paper_harsh(seed)
    horizon = cfg.step_s * np.arange(cfg.prediction_steps + 1)
    state = np.zeros(12)
    _, _, _, zc0 = _deck_plane_z(sea, 0.0, 0.0, 0.0, heave)
    state[6] = zc0 - START_HEIGHT_M
    t = 0.0
    ticks = 0
    n_sub = int(round(TICK_S / SUBSTEP_S))
    decay = math.exp(-SUBSTEP_S / tau_s) if vehicle == "first-order" else 0.0
    vel_idx, pos_idx, acc_idx = (1, 4, 7, 10), (0, 3, 6, 9), (2, 5, 8, 11)
    prev_gap = None
    sub_t = SUBSTEP_S * np.arange(1, n_sub + 1)
    need_deck = cfg.controller == "mpc_ne"
    same_grid = abs(cfg.step_s - SUBSTEP_S) < 1e-12 and cfg.prediction_steps >= n_sub
    while t < time_cap_s:
        # One vectorised sea sample per tick: the horizon (for J2) and the substep instants (for contact).
        m = sea.sample(t + (horizon if need_deck else np.concatenate([[0.0], sub_t])))
        # The substep instants t + kΔ, k = 1..5, are points 1..5 of either grid when the MPC step is 0.01 s.
        ms = m if (not need_deck or same_grid) else sea.sample(t + np.concatenate([[0.0], sub_t]))
        deck = DeckTilt(cfg.step_s, m.roll_rad, m.pitch_rad, True) if need_deck else None
        deck_z = float(m.heave_m[0]) if heave else 0.0
        ref = MpcReference(np.array([0.0, 0.0, deck_z - START_HEIGHT_M]), 0.0, deck_z)
        sol = ctrl.solve(state, ref, deck, True, t_s=t)
        ticks += 1
        if on_tick is not None:
            on_tick(ctrl, state.copy(), ref, deck, t, sol)
        v_sp = np.array([sol.velocity_ned_m_s[0], sol.velocity_ned_m_s[1], sol.velocity_ned_m_s[2], sol.yaw_rate_rad_s])
        for k in range(n_sub):
            if vehicle == "ideal":
                new = sol.predicted_states[k + 1].copy()
            else:
                new = state.copy()
                for i in range(4):
                    v = state[vel_idx[i]]
                    new[vel_idx[i]] = v_sp[i] + (v - v_sp[i]) * decay
                    new[pos_idx[i]] = state[pos_idx[i]] + v_sp[i] * SUBSTEP_S + (v - v_sp[i]) * tau_s * (1.0 - decay)
                    new[acc_idx[i]] = (v_sp[i] - new[vel_idx[i]]) / tau_s
            t_new = t + SUBSTEP_S
            roll, pitch = float(ms.roll_rad[k + 1]), float(ms.pitch_rad[k + 1])
            zc = float(ms.heave_m[k + 1]) if heave else 0.0
            zp = zc - math.tan(pitch) * new[0] + math.tan(roll) * new[3] / math.cos(pitch)
            gap = zp - new[6]  # height of the point above the deck plane (m)
            if prev_gap is None:
                zp0, _, _, _ = _deck_plane_z(sea, t, state[0], state[3], heave)
                prev_gap = zp0 - state[6]
            if gap <= 0.0:
                frac = prev_gap / (prev_gap - gap) if prev_gap > gap else 1.0
                t_td = t + frac * SUBSTEP_S
                md = sea.sample(np.array([t_td, t_td + 1e-3]))
                tilt = float(np.arccos(np.clip(np.cos(md.roll_rad[0]) * np.cos(md.pitch_rad[0]), -1.0, 1.0)))
                deck_rate = float(md.heave_m[1] - md.heave_m[0]) / 1e-3 if heave else 0.0
                sink = float(state[7] + frac * (new[7] - state[7])) - deck_rate
                offset = math.hypot(new[0], new[3])
                return RunResult(seed, t_td, tilt, sink, offset, ticks)
            prev_gap = gap
            state = new
            t = t_new
        t = round(t, 9)
    return RunResult(seed, None, None, None, None, ticks)


def summarise(results: list[RunResult]) -> dict:
    """Shares under 5/10/15/20° over all runs (timeouts count as misses), touchdown-time median/p90."""
    n = len(results)
    tilts_deg = np.array([math.degrees(r.tilt_rad) for r in results if r.tilt_rad is not None])
    times = np.array([r.touchdown_s for r in results if r.touchdown_s is not None])
    sinks = np.array([r.sink_m_s for r in results if r.sink_m_s is not None])
    under = {str(d): (float(np.sum(tilts_deg < d)) / n if n else None) for d in THRESHOLDS_DEG}
    return {
        "under_deg": under,
        "time_to_touchdown_s": {
            "median": float(np.median(times)) if times.size else None,
            "p90": float(np.percentile(times, 90)) if times.size else None,
        },
        "tilt_deg": {"median": float(np.median(tilts_deg)) if tilts_deg.size else None,
                     "p80": float(np.percentile(tilts_deg, 80)) if tilts_deg.size else None},
        "sink_m_s": {"median": float(np.median(sinks)) if sinks.size else None,
                     "max": float(np.max(sinks)) if sinks.size else None},
        "timeouts": int(n - times.size),
        "runs": n,
    }


def _run_one(job: tuple) -> RunResult:
    cfg, seed, heave, vehicle, tau_s, cap = job
    return simulate_landing(cfg, seed, heave, vehicle, tau_s, cap)


def run_batch(cfg: MpcConfig, seeds: list[int], heave: bool, vehicle: str, tau_s: float, cap_s: float,
              jobs: int) -> list[RunResult]:
    work = [(cfg, s, heave, vehicle, tau_s, cap_s) for s in seeds]
    if jobs <= 1:
        return [_run_one(w) for w in work]
    with multiprocessing.get_context("fork").Pool(jobs) as pool:
        return pool.map(_run_one, work, chunksize=1)


def _plot(path: str, tilts: dict[str, list[float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    bins = np.arange(0.0, 32.5, 2.5)
    labels = {"mpc_ne": "MPC-NE", "standard": "standard MPC"}
    ax.hist([tilts[k] for k in tilts], bins=bins, label=[labels.get(k, k) for k in tilts],
            color=["tab:blue", "tab:orange"][: len(tilts)])
    for d in THRESHOLDS_DEG:
        ax.axvline(d, color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("deck tilt at touchdown (deg)")
    ax.set_ylabel("landings")
    ax.set_title("Numerical landing experiment, harsh deck (true deck forecast)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=200, help="landings per controller (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="first sea/delay seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", metavar="PATH", help="write a touchdown-tilt histogram PNG (like the paper's Fig. 5)")
    parser.add_argument("--heave", action="store_true", help="move the deck up and down with the sea's heave")
    parser.add_argument("--vehicle", choices=("first-order", "ideal"), default="first-order",
                        help="vehicle velocity response (default first-order)")
    parser.add_argument("--tau-s", type=float, default=0.2, help="first-order velocity time constant (default 0.2 s)")
    parser.add_argument("--lookahead-steps", type=int, default=None,
                        help="override mpc.setpoint_lookahead_steps (1 = 0.01 s, 5 = 0.05 s)")
    parser.add_argument("--time-cap-s", type=float, default=150.0, help="simulated time cap per run (default 150 s)")
    parser.add_argument("--controllers", default="mpc_ne,standard", help="comma-separated: mpc_ne, standard")
    parser.add_argument("--jobs", type=int, default=max(1, min(2, multiprocessing.cpu_count())),
                        help="worker processes (default: up to 2)")


def main(args: argparse.Namespace) -> int:
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names or any(c not in ("mpc_ne", "standard") for c in names):
        print(f"companion bench landing-numeric: --controllers must list mpc_ne and/or standard, got {args.controllers!r}",
              file=sys.stderr)
        return 2
    if args.runs < 1 or args.tau_s <= 0 or args.time_cap_s <= 0 or args.jobs < 1:
        print("companion bench landing-numeric: --runs, --tau-s, --time-cap-s and --jobs must be positive", file=sys.stderr)
        return 2
    base = MpcConfig()
    if args.lookahead_steps is not None:
        base = dataclasses.replace(base, setpoint_lookahead_steps=args.lookahead_steps)
    problems = base.validate()
    if problems:
        print("companion bench landing-numeric: " + "; ".join(f"mpc.{k}: {m}" for k, m in problems), file=sys.stderr)
        return 2
    seeds = list(range(args.seed, args.seed + args.runs))
    out: dict = {}
    tilts: dict[str, list[float]] = {}
    for name in names:
        cfg = dataclasses.replace(base, controller=name)
        results = run_batch(cfg, seeds, args.heave, args.vehicle, args.tau_s, args.time_cap_s, args.jobs)
        out[name] = summarise(results)
        tilts[name] = [math.degrees(r.tilt_rad) for r in results if r.tilt_rad is not None]
    out["setup"] = {"runs": args.runs, "seed": args.seed, "heave": args.heave, "vehicle": args.vehicle,
                    "tau_s": args.tau_s, "lookahead_steps": base.setpoint_lookahead_steps,
                    "time_cap_s": args.time_cap_s, "start_height_m": START_HEIGHT_M}
    if args.plot:
        _plot(args.plot, tilts)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["setup"]
    print(f"numerical landing experiment: {s['runs']} runs, seeds {args.seed}..{args.seed + args.runs - 1}, harsh deck"
          f"{' + heave' if args.heave else ''}, vehicle {s['vehicle']} (tau {s['tau_s']} s), setpoint "
          f"{s['lookahead_steps']} step(s) ahead, cap {s['time_cap_s']:.0f} s")
    for name in names:
        r = out[name]
        u = r["under_deg"]
        tt = r["time_to_touchdown_s"]
        fmt = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
        print(f"  {name:9s} under 5/10/15/20 deg: {u['5']:.3f} {u['10']:.3f} {u['15']:.3f} {u['20']:.3f}   "
              f"time to touchdown median {fmt(tt['median'])} s, p90 {fmt(tt['p90'])} s   timeouts {r['timeouts']}   "
              f"tilt median {fmt(r['tilt_deg']['median'])} deg   sink median {r['sink_m_s']['median'] or 0:.2f} m/s")
    if args.plot:
        print(f"  histogram written to {args.plot}")
    return 0
