"""`companion bench landing-numeric`: the paper's numerical landing experiment (§IV, Fig. 5), MPC-NE vs the
"standard MPC" baseline.

    companion bench landing-numeric [--runs 200] [--seed 0] [--json] [--plot PATH] [--heave]
        [--vehicle px4-like|first-order|ideal] [--gain-scale K] [--time-scale S] [--extra-dead-time-s T]
        [--noise-m-s N] [--wind-m-s W] [--gust-m-s G] [--no-compensation] [--lookahead-steps N] [--tau-s 0.2]
        [--time-cap-s 150] [--jobs N] [--sweep FIELD=V1,V2,..]

Set-up (one run per seed s = seed + i):

* Deck: :func:`sitl.sea.paper_harsh` with seed s (4 roll + 5 pitch modes, tilt up to 0.5 rad), pad centre
  at the NED origin, deck plane z = 0 (plus the sea's heave with ``--heave``).
* Vehicle: a point (the landing gear) 3 m above the deck, at rest above the pad, heading 0.  By default
  (``--vehicle px4-like``, :class:`VehicleModel`) it answers the controller's NED velocity and yaw-rate
  setpoint as PX4 does: first order with dead time per axis, the controller's own response model
  (``mpc.*_response_*``) scaled by ``--gain-scale``/``--time-scale``/``--extra-dead-time-s``, plus the velocity
  loop's slow integral creep, an optional steady disturbance and gusts (``--wind-m-s``, ``--gust-m-s``) and
  velocity-measurement noise (``--noise-m-s``, 0.02 m/s).  ``--vehicle first-order`` is the paper's set-up:
  v̇ = (v_sp − v)/τ, τ = ``--tau-s`` (0.2 s), no dead time; ``--vehicle ideal`` flies the controller's own
  predicted trajectory exactly (with the response compensation off).  Exact discretisation at 0.01 s.
  ``--no-compensation`` turns ``mpc.response_compensation`` off (the paper's look-ahead setpoint).
* Controller at 20 Hz, landing requested from t = 0, with TRUE knowledge of the future deck motion: the
  deck tilt (and with ``--heave`` the heave) over the horizon is sampled from the sea itself (no
  forecaster), the deck height is the true current one.  The standard baseline (which ignores the tilt; it is given no forecast) gets a seeded
  delay uniform in [0, 100] s.
* Touchdown = first contact of the point with the deck plane (crossing time interpolated inside the 0.01 s
  step); its tilt arccos(cos b4 cos b5) is recorded.  A run that has not touched down after
  ``--time-cap-s`` (150 s) is a timeout: it counts in the denominator of every share and is reported.

Printed: share of touchdowns under 5/10/15/20° (over all runs), time to touchdown (median, p90, over the
runs that touched down), timeouts, sink speed relative to the deck (its heave rate included) and offset
from the pad centre at touchdown (median, p95, max).  ``--sweep FIELD=V1,V2,..`` runs MPC-NE once per value
of an ``mpc`` config field and prints the trade-off table (share under 10°, sink, offset, time).
``--plot PATH`` writes a histogram of the touchdown tilts of both controllers like the paper's Fig. 5
(matplotlib, Agg).

JSON: ``{"mpc_ne": {"under_deg": {"5": .., "10": .., "15": .., "20": ..}, "time_to_touchdown_s": {"median":
.., "p90": ..}, "sink_m_s": {"median": .., "p95": .., "max": ..}, "offset_m": {...}, "timeouts": .., "runs": ..},
"standard": {...}, "setup": {...}}`` (shares as fractions); with ``--sweep``: ``{"sweep": FIELD, "rows": [...]}``.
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

from companion.pipeline.mpc import DeckTilt, MpcReference, ResponseCompensatedMpc, make_controller
from companion.pipeline.vehicle_response import axis_responses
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


@dataclass(frozen=True)
class VehicleModel:
    """How the simulated vehicle answers the controller's setpoint u (NED velocity, yaw rate), per axis.

    ``kind``:

    * ``"px4-like"``: PX4's offboard velocity response as the controller's response model (R1) of
      :mod:`companion.pipeline.vehicle_response` scaled by the knobs — gain K·``gain_scale``, time constant
      τ·``time_scale``, dead time θ + ``extra_dead_time_s`` — plus the velocity loop's slow integral creep
      (ċ = (u(t − θ) − v)/``integral_time_s``, so the steady gain is 1 as in PX4's PID), a velocity-space
      disturbance ``wind_ned_m_s`` (x, y, z; absorbed by that integral in the long run) with seeded gusts of
      standard deviation ``gust_m_s`` (first-order, 2 s), and seeded white velocity-measurement noise
      ``noise_m_s``.  τ v̇ + v = K u(t − θ) + c + w.
    * ``"first-order"``: v̇ = (u − v)/``tau_s``, no dead time, no creep (the paper's numeric set-up).
    * ``"ideal"``: flies the controller's own predicted trajectory exactly.
    """

    kind: str = "px4-like"
    gain_scale: float = 1.0
    time_scale: float = 1.0
    extra_dead_time_s: float = 0.0
    integral_time_s: float = 3.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    noise_m_s: float = 0.0
    tau_s: float = 0.2


class _Vehicle:
    """The vehicle of one run: its true 12-state and the setpoints on their way to it."""

    def __init__(self, cfg: MpcConfig, model: VehicleModel, state: np.ndarray, seed: int):
        self.model = model
        self.state = state.copy()
        self.rng = np.random.default_rng(10_000 + seed)
        if model.kind == "px4-like":
            resp = axis_responses(cfg)
            self.gain = [r.gain * model.gain_scale for r in resp]
            self.tau = [r.time_constant_s * model.time_scale for r in resp]
            self.dead = [r.dead_time_s + model.extra_dead_time_s for r in resp]
            self.t_int = model.integral_time_s
        else:
            self.gain = [1.0] * 4
            self.tau = [model.tau_s] * 4
            self.dead = [0.0] * 4
            self.t_int = 0.0
        self.creep = np.zeros(4)
        self.gust = np.zeros(3)
        self.queue: list[tuple[float, np.ndarray]] = []  # (send time, setpoint (4,))

    def send(self, t_s: float, u: np.ndarray) -> None:
        self.queue.append((t_s, u.copy()))
        keep = max(self.dead) + 1.0
        while len(self.queue) > 2 and self.queue[1][0] < t_s - keep:
            self.queue.pop(0)

    def _applied(self, i: int, t_s: float) -> float:
        u = 0.0
        for ts, sp in self.queue:
            if ts + self.dead[i] <= t_s + 1e-9:
                u = float(sp[i])
            else:
                break
        return u

    def step(self, t_s: float, h_s: float) -> None:
        """Advance the true state from t_s by h_s (inputs constant over the step)."""
        m = self.model
        if m.gust_m_s > 0.0:
            a = math.exp(-h_s / 2.0)
            self.gust = a * self.gust + m.gust_m_s * math.sqrt(1.0 - a * a) * self.rng.standard_normal(3)
        s = self.state
        for i in range(4):
            u = self._applied(i, t_s)
            w = self.gain[i] * u + self.creep[i]
            if i < 3:
                w += m.wind_ned_m_s[i] + self.gust[i]
            p, v = s[_POS[i]], s[_VEL[i]]
            tau = self.tau[i]
            e = math.exp(-h_s / tau)
            s[_POS[i]] = p + w * h_s + (v - w) * tau * (1.0 - e)
            s[_VEL[i]] = w + (v - w) * e
            s[_ACC[i]] = (w - s[_VEL[i]]) / tau
            if self.t_int > 0.0:
                self.creep[i] += h_s * (u - v) / self.t_int

    def measured(self) -> np.ndarray:
        x = self.state.copy()
        if self.model.noise_m_s > 0.0:
            x[list(_VEL)] += self.model.noise_m_s * self.rng.standard_normal(4)
        return x


_POS, _VEL, _ACC = (0, 3, 6, 9), (1, 4, 7, 10), (2, 5, 8, 11)


def _controller(cfg: MpcConfig, controller_factory):
    """``make_controller(cfg)``, or ``controller_factory(cfg)`` (an MPC-NE / baseline) with the same response
    compensation around it."""
    if controller_factory is None:
        return make_controller(cfg)
    return ResponseCompensatedMpc(cfg, controller_factory(cfg))


def simulate_landing(cfg: MpcConfig, seed: int, heave: bool = False, vehicle: VehicleModel | None = None,
                     time_cap_s: float = 150.0, on_tick=None, controller_factory=None) -> RunResult:
    """One closed-loop landing on the harsh deck of ``seed`` (see the module docstring).

    ``on_tick(controller, state, reference, deck, t_s, solution)`` is called after each solve (benchmarks
    use it to time and to re-solve ticks); the controller is ``make_controller(cfg)`` with the standard
    baseline's delay seeded by ``seed`` (or ``controller_factory(cfg)`` wrapped in the response compensation).
    """
    vehicle = vehicle or VehicleModel()
    cfg = dataclasses.replace(cfg, standard_seed=int(seed))
    ctrl = _controller(cfg, controller_factory)
    sea = paper_harsh(seed)
    horizon = cfg.step_s * np.arange(cfg.prediction_steps + 1)
    state = np.zeros(12)
    _, _, _, zc0 = _deck_plane_z(sea, 0.0, 0.0, 0.0, heave)
    state[6] = zc0 - START_HEIGHT_M
    veh = _Vehicle(cfg, vehicle, state, seed)
    t = 0.0
    ticks = 0
    n_sub = int(round(TICK_S / SUBSTEP_S))
    prev_gap = None
    sub_t = SUBSTEP_S * np.arange(1, n_sub + 1)
    need_deck = cfg.controller == "mpc_ne"
    same_grid = abs(cfg.step_s - SUBSTEP_S) < 1e-12 and cfg.prediction_steps >= n_sub
    while t < time_cap_s:
        # One vectorised sea sample per tick: the horizon (for J2) and the substep instants (for contact).
        m = sea.sample(t + (horizon if need_deck else np.concatenate([[0.0], sub_t])))
        # The substep instants t + kΔ, k = 1..5, are points 1..5 of either grid when the MPC step is 0.01 s.
        ms = m if (not need_deck or same_grid) else sea.sample(t + np.concatenate([[0.0], sub_t]))
        deck = DeckTilt(cfg.step_s, m.roll_rad, m.pitch_rad, True, m.heave_m if heave else None) if need_deck else None
        deck_z = float(m.heave_m[0]) if heave else 0.0
        ref = MpcReference(np.array([0.0, 0.0, deck_z - START_HEIGHT_M]), 0.0, deck_z)
        measured = veh.measured()
        sol = ctrl.solve(measured, ref, deck, True, t_s=t, state_t_s=t)
        ticks += 1
        if on_tick is not None:
            on_tick(ctrl, measured, ref, deck, t, sol)
        v_sp = np.array([sol.velocity_ned_m_s[0], sol.velocity_ned_m_s[1], sol.velocity_ned_m_s[2], sol.yaw_rate_rad_s])
        veh.send(t, v_sp)
        for k in range(n_sub):
            state = veh.state.copy()
            if vehicle.kind == "ideal":
                veh.state = sol.predicted_states[k + 1].copy()
            else:
                veh.step(t, SUBSTEP_S)
            new = veh.state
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
            t = t_new
        t = round(t, 9)
    return RunResult(seed, None, None, None, None, ticks)


def simulate_hover(cfg: MpcConfig, seed: int, vehicle: VehicleModel | None = None, duration_s: float = 40.0,
                   height_m: float = 3.0, start_offset_m: tuple[float, float, float] = (0.5, -0.3, 0.2),
                   settle_s: float = 10.0) -> dict:
    """Hold a fixed point ``height_m`` above the (calm, level) deck, starting ``start_offset_m`` away (NED)
    at rest; no landing.  Returns the position error RMS (3-D and horizontal, m) over [settle_s, end], the
    RMS of the horizontal error over the two halves of that window (a growing oscillation shows as
    ``rms_late_m`` > ``rms_early_m``) and the peak horizontal error after settling."""
    vehicle = vehicle or VehicleModel()
    ctrl = make_controller(cfg)
    ref_p = np.array([0.0, 0.0, -height_m])
    ref = MpcReference(ref_p, 0.0, 0.0)
    state = np.zeros(12)
    state[[0, 3, 6]] = ref_p + np.asarray(start_offset_m)
    veh = _Vehicle(cfg, vehicle, state, seed)
    n_sub = int(round(TICK_S / SUBSTEP_S))
    t = 0.0
    errors = []
    while t < duration_s:
        measured = veh.measured()
        sol = ctrl.solve(measured, ref, None, False, t_s=t, state_t_s=t)
        veh.send(t, np.array([*sol.velocity_ned_m_s, sol.yaw_rate_rad_s]))
        for _ in range(n_sub):
            veh.step(t, SUBSTEP_S)
            t = round(t + SUBSTEP_S, 9)
        if t >= settle_s:
            errors.append(veh.state[[0, 3, 6]] - ref_p)
    e = np.array(errors)
    h = np.hypot(e[:, 0], e[:, 1])
    half = len(h) // 2
    return {"rms_m": float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), "rms_xy_m": float(np.sqrt(np.mean(h * h))),
            "rms_early_m": float(np.sqrt(np.mean(h[:half] ** 2))), "rms_late_m": float(np.sqrt(np.mean(h[half:] ** 2))),
            "peak_xy_m": float(np.max(h)), "disturbance": [float(x) for x in getattr(ctrl, "disturbance", np.zeros(4))]}


def _stats(values: list[float]) -> dict:
    a = np.array(values, dtype=float)
    if not a.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def summarise(results: list[RunResult]) -> dict:
    """Shares under 5/10/15/20° over all runs (timeouts count as misses), touchdown-time median/p90, sink speed
    relative to the deck and offset from the pad centre at touchdown (median, p95, max)."""
    n = len(results)
    tilts_deg = np.array([math.degrees(r.tilt_rad) for r in results if r.tilt_rad is not None])
    times = np.array([r.touchdown_s for r in results if r.touchdown_s is not None])
    under = {str(d): (float(np.sum(tilts_deg < d)) / n if n else None) for d in THRESHOLDS_DEG}
    return {
        "under_deg": under,
        "time_to_touchdown_s": {
            "median": float(np.median(times)) if times.size else None,
            "p90": float(np.percentile(times, 90)) if times.size else None,
        },
        "tilt_deg": {"median": float(np.median(tilts_deg)) if tilts_deg.size else None,
                     "p80": float(np.percentile(tilts_deg, 80)) if tilts_deg.size else None},
        "sink_m_s": _stats([r.sink_m_s for r in results if r.sink_m_s is not None]),
        "offset_m": _stats([r.offset_m for r in results if r.offset_m is not None]),
        "timeouts": int(n - times.size),
        "runs": n,
    }


def _run_one(job: tuple) -> RunResult:
    cfg, seed, heave, vehicle, cap = job
    return simulate_landing(cfg, seed, heave, vehicle, cap)


def run_batch(cfg: MpcConfig, seeds: list[int], heave: bool, vehicle: VehicleModel, cap_s: float,
              jobs: int) -> list[RunResult]:
    work = [(cfg, s, heave, vehicle, cap_s) for s in seeds]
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
    parser.add_argument("--vehicle", choices=("px4-like", "first-order", "ideal"), default="px4-like",
                        help="vehicle velocity response (default px4-like: the mpc.*_response_* model + creep)")
    parser.add_argument("--tau-s", type=float, default=0.2, help="first-order velocity time constant (default 0.2 s)")
    parser.add_argument("--gain-scale", type=float, default=1.0, help="px4-like: response gain x this")
    parser.add_argument("--time-scale", type=float, default=1.0, help="px4-like: response time constants x this")
    parser.add_argument("--extra-dead-time-s", type=float, default=0.0, help="px4-like: dead time + this (s)")
    parser.add_argument("--noise-m-s", type=float, default=0.02, help="px4-like: velocity measurement noise (m/s)")
    parser.add_argument("--wind-m-s", type=float, default=0.0,
                        help="px4-like: steady velocity-space disturbance from the north-east (m/s)")
    parser.add_argument("--gust-m-s", type=float, default=0.0, help="px4-like: gust standard deviation (m/s)")
    parser.add_argument("--no-compensation", action="store_true",
                        help="mpc.response_compensation off (plan from the measured state, look-ahead setpoint)")
    parser.add_argument("--lookahead-steps", type=int, default=None,
                        help="override mpc.setpoint_lookahead_steps (used only with --no-compensation)")
    parser.add_argument("--time-cap-s", type=float, default=150.0, help="simulated time cap per run (default 150 s)")
    parser.add_argument("--controllers", default="mpc_ne,standard", help="comma-separated: mpc_ne, standard")
    parser.add_argument("--sweep", metavar="FIELD=V1,V2,..", default=None,
                        help="run mpc_ne once per value of an mpc config field and print the trade-off table")
    parser.add_argument("--jobs", type=int, default=max(1, min(2, multiprocessing.cpu_count())),
                        help="worker processes (default: up to 2)")


def _sweep(args: argparse.Namespace, base: MpcConfig, vehicle: VehicleModel, seeds: list[int]) -> int:
    """One mpc_ne batch per value of ``--sweep FIELD=V1,V2,..``: share under 10°, sink and offset, time."""
    try:
        key, values = args.sweep.split("=", 1)
        kind = type(getattr(base, key))
        cfgs = [dataclasses.replace(base, controller="mpc_ne", **{key: kind(v)}) for v in values.split(",")]
    except (ValueError, AttributeError, TypeError) as exc:
        print(f"companion bench landing-numeric: bad --sweep {args.sweep!r}: {exc}", file=sys.stderr)
        return 2
    bad = [p for c in cfgs for p in c.validate()]
    if bad:
        print("companion bench landing-numeric: " + "; ".join(f"mpc.{k}: {m}" for k, m in bad), file=sys.stderr)
        return 2
    rows = []
    for cfg in cfgs:
        r = summarise(run_batch(cfg, seeds, args.heave, vehicle, args.time_cap_s, args.jobs))
        rows.append({"value": getattr(cfg, key), **r})
    if args.json:
        print(json.dumps({"sweep": key, "rows": rows, "runs": len(seeds), "heave": args.heave}))
        return 0
    print(f"trade-off over mpc.{key} ({len(seeds)} runs each, seeds {seeds[0]}..{seeds[-1]}"
          f"{', heave' if args.heave else ''}, vehicle {vehicle.kind}):")
    print(f"  {key:>32s}  <10deg  sink med  p95   offset med  p95    t_td med  timeouts")
    for r in rows:
        sk, of, tt = r["sink_m_s"], r["offset_m"], r["time_to_touchdown_s"]
        f = lambda v, nd=2: "  n/a" if v is None else f"{v:.{nd}f}"  # noqa: E731
        print(f"  {r['value']!s:>32s}  {r['under_deg']['10']:.3f}   {f(sk['median'])}   {f(sk['p95'])}"
              f"   {f(of['median'], 3)}   {f(of['p95'], 3)}   {f(tt['median'], 1)}    {r['timeouts']}")
    return 0


def vehicle_from_args(args: argparse.Namespace) -> VehicleModel:
    if args.vehicle == "px4-like":
        w = args.wind_m_s / math.sqrt(2.0)
        return VehicleModel("px4-like", args.gain_scale, args.time_scale, args.extra_dead_time_s,
                            wind_ned_m_s=(-w, -w, 0.0), gust_m_s=args.gust_m_s, noise_m_s=args.noise_m_s)
    return VehicleModel(args.vehicle, tau_s=args.tau_s)


def main(args: argparse.Namespace) -> int:
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names or any(c not in ("mpc_ne", "standard") for c in names):
        print(f"companion bench landing-numeric: --controllers must list mpc_ne and/or standard, got {args.controllers!r}",
              file=sys.stderr)
        return 2
    if args.runs < 1 or args.tau_s <= 0 or args.time_cap_s <= 0 or args.jobs < 1 or args.gain_scale <= 0 \
            or args.time_scale <= 0 or args.extra_dead_time_s < 0 or args.noise_m_s < 0 \
            or args.gust_m_s < 0:
        print("companion bench landing-numeric: --runs, --tau-s, --time-cap-s, --jobs, --gain-scale and --time-scale "
              "must be positive, --extra-dead-time-s, --noise-m-s and --gust-m-s non-negative", file=sys.stderr)
        return 2
    base = MpcConfig()
    if args.no_compensation or args.vehicle == "ideal":
        base = dataclasses.replace(base, response_compensation=False)
    if args.lookahead_steps is not None:
        base = dataclasses.replace(base, setpoint_lookahead_steps=args.lookahead_steps)
    problems = base.validate()
    if problems:
        print("companion bench landing-numeric: " + "; ".join(f"mpc.{k}: {m}" for k, m in problems), file=sys.stderr)
        return 2
    vehicle = vehicle_from_args(args)
    seeds = list(range(args.seed, args.seed + args.runs))
    if args.sweep:
        return _sweep(args, base, vehicle, seeds)
    out: dict = {}
    tilts: dict[str, list[float]] = {}
    for name in names:
        cfg = dataclasses.replace(base, controller=name)
        results = run_batch(cfg, seeds, args.heave, vehicle, args.time_cap_s, args.jobs)
        out[name] = summarise(results)
        tilts[name] = [math.degrees(r.tilt_rad) for r in results if r.tilt_rad is not None]
    out["setup"] = {"runs": args.runs, "seed": args.seed, "heave": args.heave, "vehicle": dataclasses.asdict(vehicle),
                    "response_compensation": base.response_compensation,
                    "lookahead_steps": base.setpoint_lookahead_steps,
                    "time_cap_s": args.time_cap_s, "start_height_m": START_HEIGHT_M}
    if args.plot:
        _plot(args.plot, tilts)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["setup"]
    setpoint = "response-compensated" if base.response_compensation else f"{s['lookahead_steps']} step(s) ahead"
    print(f"numerical landing experiment: {s['runs']} runs, seeds {args.seed}..{args.seed + args.runs - 1}, harsh deck"
          f"{' + heave' if args.heave else ''}, vehicle {vehicle}, setpoint {setpoint}, cap {s['time_cap_s']:.0f} s")
    fmt = lambda v, nd=1: "n/a" if v is None else f"{v:.{nd}f}"  # noqa: E731
    for name in names:
        r = out[name]
        u = r["under_deg"]
        tt = r["time_to_touchdown_s"]
        print(f"  {name:9s} under 5/10/15/20 deg: {u['5']:.3f} {u['10']:.3f} {u['15']:.3f} {u['20']:.3f}   "
              f"time to touchdown median {fmt(tt['median'])} s, p90 {fmt(tt['p90'])} s   timeouts {r['timeouts']}   "
              f"tilt median {fmt(r['tilt_deg']['median'])} deg")
        sk, of = r["sink_m_s"], r["offset_m"]
        print(f"  {'':9s} sink vs deck median {fmt(sk['median'], 2)} p95 {fmt(sk['p95'], 2)} max {fmt(sk['max'], 2)} m/s   "
              f"offset median {fmt(of['median'], 3)} p95 {fmt(of['p95'], 3)} max {fmt(of['max'], 3)} m")
    if args.plot:
        print(f"  histogram written to {args.plot}")
    return 0
