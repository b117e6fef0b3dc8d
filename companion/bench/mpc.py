"""`companion bench mpc`: MPC-NE solve time per 20 Hz tick and the objective gap to a reference solve.

    companion bench mpc [--json] [--seeds 3] [--seed 0] [--gap-every 4] [--heave]

The sequence is realistic: closed-loop landings (:func:`companion.bench.landing_numeric.simulate_landing`,
PX4-like vehicle and the response compensation around the timed MPC-NE, harsh deck :func:`sitl.sea.paper_harsh`
with seeds ``seed .. seed+seeds-1``, true deck forecast), landing requested from the start, so J2 is on at
every tick.  Each tick's :meth:`MpcNe.solve`
(all four axes) is timed with ``time.perf_counter`` (solve_ms: median, p99, max; iterations: median, max);
``cpu_ms`` is the same with ``time.thread_time`` (CPU time of the thread: on a shared machine the wall
time includes waiting for a core, the CPU time does not).

Objective gap: at every ``--gap-every``-th tick the tick's z problem (the only non-convex axis; x, y and ψ
are solved exactly) is re-solved by :func:`companion.bench.landing_reference.solve_landing_reference` — a multi-start
NLopt solve with tight tolerances and many more starts — and the gap is
(J_controller − J_reference) / |J_reference|, both evaluated with :func:`landing_objective`, clipped at 0
when the controller found the better point.  ``objective_gap`` is the mean over the re-solved ticks;
its p99 and max are printed too.

JSON: ``{"solve_ms": {"median": .., "p99": .., "max": ..}, "cpu_ms": {...}, "objective_gap": .., "objective_gap_p99": ..,
"objective_gap_max": .., "iterations": {"median": .., "max": ..}, "ticks": .., "gap_ticks": ..}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from companion.bench.landing_numeric import simulate_landing
from companion.bench.landing_reference import solve_landing_reference
from companion.pipeline.mpc import LandingProblem, MpcNe, landing_objective
from companion.schema.mpc import MpcConfig


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", type=int, default=3, help="number of landing runs (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="first sea seed (default 0)")
    parser.add_argument("--gap-every", type=int, default=4, help="re-solve every N-th tick for the gap (default 4)")
    parser.add_argument("--heave", action="store_true", help="deck heave on")
    parser.add_argument("--time-cap-s", type=float, default=40.0, help="simulated time cap per run (default 40 s)")


def main(args: argparse.Namespace) -> int:
    if args.seeds < 1 or args.gap_every < 1 or args.time_cap_s <= 0:
        print("companion bench mpc: --seeds, --gap-every and --time-cap-s must be positive", file=sys.stderr)
        return 2
    cfg = MpcConfig()
    times_ms: list[float] = []
    cpu_ms: list[float] = []
    iterations: list[int] = []
    problems: list[LandingProblem] = []
    ticks = [0]

    # The timed call is the controller's own call inside the closed loop (same warm-start history).
    class Timed(MpcNe):
        def solve(self, *a, **k):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            sol = super().solve(*a, **k)
            dt = (time.perf_counter() - t0) * 1e3
            dc = (time.thread_time() - c0) * 1e3
            if sol.landing_active:
                times_ms.append(dt)
                cpu_ms.append(dc)
                iterations.append(sol.iterations)
                ticks[0] += 1
                if self.last_landing_problem is not None and ticks[0] % args.gap_every == 0:
                    problems.append(self.last_landing_problem)
            return sol

    for seed in range(args.seed, args.seed + args.seeds):
        simulate_landing(cfg, seed, heave=args.heave, time_cap_s=args.time_cap_s, controller_factory=Timed)
    gaps = []
    for p in problems:
        _, f_ref = solve_landing_reference(cfg, p)
        f_ctl = landing_objective(cfg, p, p.inputs)
        gaps.append(max(0.0, (f_ctl - f_ref) / abs(f_ref)) if f_ref != 0 else 0.0)
    t = np.array(times_ms)
    g = np.array(gaps) if gaps else np.zeros(1)
    out = {
        "solve_ms": {"median": float(np.median(t)), "p99": float(np.percentile(t, 99)), "max": float(np.max(t))},
        "cpu_ms": {"median": float(np.median(cpu_ms)), "p99": float(np.percentile(cpu_ms, 99)),
                   "max": float(np.max(cpu_ms))},
        "objective_gap": float(np.mean(g)),
        "objective_gap_p99": float(np.percentile(g, 99)),
        "objective_gap_max": float(np.max(g)),
        "iterations": {"median": float(np.median(iterations)), "max": int(np.max(iterations))},
        "ticks": int(t.size),
        "gap_ticks": len(gaps),
    }
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["solve_ms"]
    print(f"MPC-NE solve per 20 Hz tick (all four axes, J2 on), {out['ticks']} ticks over {args.seeds} landing(s):")
    print(f"  solve_ms median {s['median']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f}   (wall clock, perf_counter)")
    c = out["cpu_ms"]
    print(f"  cpu_ms   median {c['median']:.3f}  p99 {c['p99']:.3f}  max {c['max']:.3f}   (this thread's CPU time; "
          f"differs from wall when the machine is shared)")
    print(f"  iterations (objective evaluations + Newton steps) median {out['iterations']['median']:.0f}  "
          f"max {out['iterations']['max']}")
    print(f"  objective gap vs multi-start reference ({out['gap_ticks']} ticks): mean {out['objective_gap']:.2e}  "
          f"p99 {out['objective_gap_p99']:.2e}  max {out['objective_gap_max']:.2e}")
    return 0
