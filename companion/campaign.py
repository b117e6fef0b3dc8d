"""The landing campaign (``companion sim --lockstep --seeds N``): many seeded lockstep landings in the paper's terms.

One run = one seed × one controller (``mpc_ne`` or the paper's ``standard`` MPC baseline) × one mean wind, flown by
:func:`companion.commands.sim.run_lockstep` (the daemon's tick runner against :class:`sitl.world.World` on the
simulation clock).  Runs go to ``jobs`` worker processes (:class:`concurrent.futures.ProcessPoolExecutor`, spawn
context, top-level worker :func:`run_one`); every run depends only on its :class:`RunSpec` (the world, the truth-deck
noise and the standard controller's random wait are seeded from the run's seed; the MPC's effort is an evaluation
budget, not a time budget), so the per-seed figures are the same whatever ``jobs`` is.  Results are put back in spec
order before anything is computed from them.

Figures (:func:`group_stats`; DESIGN.md §7, issue 15): over the ``runs`` of a group, shares (fractions of ``runs``)
``landed``, ``under_deg`` (landed with deck tilt at touchdown < 5/10/15/20°), ``landed_within_50s`` (landed at most
50 s after the forecast first became ready: the paper's "within 50 seconds of reaching its FFT accuracy threshold";
a readiness that lapsed and came back does not restart the clock), ``first_attempt`` (landed on the first attempt);
``failures`` (a count: a touchdown at ≥ 20° deck tilt, a crash or a ditching); median and 95th percentile (numpy's linear interpolation) of
the time from the forecast first ready to touchdown ``ready_s`` (``ready_streak_s`` per run: from the start of the
ready streak the touchdown came in), of the sink speed relative to the deck ``sink_m_s`` and of
the offset from the pad centre ``offset_m`` over the landed runs; the median LAND phase duration ``land_phase_s``;
``tag_lost``, the share of runs that entered REACQUIRE (the tag out of view too long in ALIGN, WAIT, LAND or ABORT);
``more_than_one_contact``, the share of runs whose vehicle touched the deck more than once (a lift-off after a
contact; a failure when any contact was at ≥ 20°: ``worst_tilt_deg``); ``forecast_off_track``, the share of runs in
which the forecast-tracking guard tripped at least once (``off_track_trips`` per run: J2 suspended because the
forecast did not follow the deck) and ``off_track_trips`` (median / p95 over all runs).
``realtime_factor``: simulated seconds per CPU second of a worker (``realtime_factor_wall``: per wall-clock second).
Every share carries its 95 % Wilson score interval (``wilson_95``: ``scipy.stats.binomtest(k, n).proportion_ci(
method="wilson")``), so that 20 runs and 200 runs are read correctly.

The run directory (:func:`write_run_dir`): ``summary.json``, ``summary.md``, ``runs.csv`` (one row per run) and the
plots (matplotlib, Agg): touchdown-tilt histogram MPC-NE vs standard, sink and offset distributions, the CDF of the
time from the forecast first ready to touchdown with the 50 s mark, and with several winds the wind sweep.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

CONTROLLERS = ("mpc_ne", "standard")
CAMERAS = ("render", "pose-noise", "truth-deck")
TILT_LIMITS_DEG = (5, 10, 15, 20)
FAILURE_TILT_DEG = 20.0
WITHIN_S = 50.0
CONFIDENCE = 0.95
PLOTS = ("tilt_histogram.png", "sink_offset.png", "ready_to_touchdown_cdf.png")

RUN_COLUMNS = ("scenario", "seed", "controller", "wind_m_s", "landed", "final_phase", "attempts", "tilt_deg",
               "sink_m_s", "offset_m", "ready_s", "ready_streak_s", "land_phase_s", "reacquire_s", "contacts",
               "worst_tilt_deg", "crashed", "ditched", "failure", "off_track_trips", "sim_time_s", "wall_s", "cpu_s",
               "error")


@dataclass(frozen=True)
class RunSpec:
    """One campaign run: ``scenario`` (bundled name or YAML path), ``seed``, ``controller`` (mpc_ne | standard),
    ``wind_m_s`` (mean wind override, m/s; None = the scenario's), ``duration_s`` (simulated time limit, s),
    ``camera``: ``render`` (rendered camera + the detector), ``pose-noise`` (:mod:`companion.pose_noise` with the
    model ``pose_noise``) or ``truth-deck`` (the true deck + 0.005 rad noise at tick times); ``cfg``: the base
    daemon config."""

    scenario: str
    seed: int
    controller: str
    wind_m_s: float | None
    duration_s: float
    camera: str
    cfg: Any
    pose_noise: Any = None


def scenario_for(scenario: str, wind_m_s: float | None):
    """The scenario (name or path) with its mean wind replaced by ``wind_m_s`` (m/s, horizontal, blowing from the
    scenario's ``wind.from_deg``; gusts and the speed clip ``max_m_s`` kept)."""
    from sitl.scenario import load_scenario

    sc = load_scenario(scenario)
    if wind_m_s is not None:
        sc = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, mean_m_s=float(wind_m_s)))
    return sc


def lockstep_report(spec: RunSpec, record_dir: str | None = None) -> dict:
    """Fly one run as a campaign flies it — the controller (and the standard baseline's seed), the wind override,
    the camera or the pose-noise source — and return its landing report; ``record_dir`` records it like a daemon
    run.  ``companion sim --lockstep --seed S`` with a campaign's options flies exactly the campaign's run S."""
    from companion.commands.sim import run_lockstep

    cfg = spec.cfg
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, controller=spec.controller,
                                                           standard_seed=int(spec.seed)))
    source = None
    if spec.camera == "pose-noise":
        from companion.pose_noise import PoseNoiseSource

        source = PoseNoiseSource(spec.pose_noise, spec.seed)
    return run_lockstep(cfg, scenario_for(spec.scenario, spec.wind_m_s), spec.seed, spec.duration_s,
                        camera=spec.camera == "render", deck_source=source, record_dir=record_dir)


def single_spec(base_cfg, args) -> RunSpec:
    """The :class:`RunSpec` of ``companion sim --lockstep`` without ``--seeds``: ``--seed`` (default the
    scenario's), ``--controller`` (default the config's), one ``--wind-m-s``, ``--camera``/``--truth-deck``.
    Raises ValueError (``--pose-noise-fit``) with the reason."""
    from sitl.scenario import load_scenario

    seed = args.seed if args.seed is not None else load_scenario(args.scenario).seed
    camera = "truth-deck" if args.truth_deck else args.camera
    model = None
    if camera == "pose-noise":
        from companion.pose_noise import model_for

        model = model_for(scenario_for(args.scenario, None), args.pose_noise_fit)
    wind = args.wind_m_s[0] if args.wind_m_s else None
    return RunSpec(args.scenario, int(seed), args.controller or base_cfg.mpc.controller, wind, args.duration_s,
                   camera, base_cfg, model)


def run_one(spec: RunSpec) -> dict:
    """Fly one run (worker entry point: top level, picklable argument) and return its ``runs.csv`` row."""
    from companion.commands.sim import scenario_label

    row: dict[str, Any] = {k: None for k in RUN_COLUMNS}
    row.update(scenario=scenario_label(spec.scenario), seed=spec.seed, controller=spec.controller,
               wind_m_s=spec.wind_m_s)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        report = lockstep_report(spec)
    except Exception as exc:  # one broken run must not lose the campaign; it is counted as not landed
        row.update(landed=False, failure=False, error=f"{type(exc).__name__}: {exc}",
                   wall_s=round(time.perf_counter() - t0, 3), cpu_s=round(time.process_time() - c0, 3))
        return row
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    row["cpu_s"] = round(time.process_time() - c0, 3)       # this worker process's CPU time (all its threads)
    return dict(row, **row_from_report(report))


def row_from_report(report: dict) -> dict:
    """The figures of one run from its landing report (:func:`companion.runner.landing_report` + the world's
    ``crashed`` / ``ditched`` flags)."""
    td = report.get("touchdown") or {}
    tilt = td.get("tilt_deg")
    crashed, ditched = bool(report.get("crashed")), bool(report.get("ditched"))
    return {
        "landed": bool(report.get("landed")), "final_phase": report.get("final_phase"),
        "attempts": report.get("attempts"), "tilt_deg": tilt, "sink_m_s": td.get("sink_m_s"),
        "offset_m": td.get("offset_m"), "ready_s": td.get("time_since_first_ready_s"),
        "ready_streak_s": td.get("time_since_ready_s"),
        "land_phase_s": (report.get("phases") or {}).get("LAND"),
        "reacquire_s": (report.get("phases") or {}).get("REACQUIRE", 0.0),
        "contacts": td.get("contacts"), "worst_tilt_deg": td.get("worst_tilt_deg"), "crashed": crashed,
        "ditched": ditched,
        "failure": bool(crashed or ditched or any(a is not None and a >= FAILURE_TILT_DEG
                                                 for a in (tilt, td.get("worst_tilt_deg")))),
        "off_track_trips": report.get("forecast_off_track_trips"),
        "sim_time_s": report.get("sim_time_s"),
    }


# ---------------------------------------------------------------------------------------------------- statistics


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Wilson score interval of the share k/n (scipy's ``binomtest(...).proportion_ci(method="wilson")``); None
    when n = 0."""
    if n <= 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (round(float(ci.low), 4), round(float(ci.high), 4))


def _med_p95(values: Sequence[float]) -> dict:
    import numpy as np

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"median": None, "p95": None}
    return {"median": round(float(np.median(v)), 3), "p95": round(float(np.percentile(v, 95)), 3)}


def group_stats(rows: Sequence[dict]) -> dict:
    """The figures of one group of runs (see the module docstring), with the counts behind every share."""
    n = len(rows)
    landed = [r for r in rows if r.get("landed") and r.get("tilt_deg") is not None]
    counts = {
        "landed": len(landed),
        "under_deg": {str(d): sum(1 for r in landed if r["tilt_deg"] < d) for d in TILT_LIMITS_DEG},
        "landed_within_50s": sum(1 for r in landed if r.get("ready_s") is not None and r["ready_s"] <= WITHIN_S),
        "first_attempt": sum(1 for r in landed if r.get("attempts") == 1),
        "tag_lost": sum(1 for r in rows if (r.get("reacquire_s") or 0.0) > 0.0),
        "more_than_one_contact": sum(1 for r in rows if (r.get("contacts") or 0) > 1),
        "off_track": sum(1 for r in rows if (r.get("off_track_trips") or 0) > 0),
    }

    def share(k: int) -> float | None:
        return round(k / n, 4) if n else None

    land = _med_p95([r.get("land_phase_s") for r in rows])
    return {
        "runs": n,
        "landed": share(counts["landed"]),
        "under_deg": {d: share(k) for d, k in counts["under_deg"].items()},
        "failures": sum(1 for r in rows if r.get("failure")),
        "landed_within_50s": share(counts["landed_within_50s"]),
        "first_attempt": share(counts["first_attempt"]),
        "ready_s": _med_p95([r.get("ready_s") for r in landed]),
        "sink_m_s": _med_p95([r.get("sink_m_s") for r in landed]),
        "offset_m": _med_p95([r.get("offset_m") for r in landed]),
        "land_phase_s": {"median": land["median"]},
        "tag_lost": share(counts["tag_lost"]),
        "more_than_one_contact": share(counts["more_than_one_contact"]),
        "forecast_off_track": share(counts["off_track"]),
        "off_track_trips": _med_p95([r.get("off_track_trips") for r in rows]),
        "errors": sum(1 for r in rows if r.get("error")),
        "counts": counts,
        "wilson_95": {
            "landed": wilson_interval(counts["landed"], n),
            "under_deg": {d: wilson_interval(k, n) for d, k in counts["under_deg"].items()},
            "landed_within_50s": wilson_interval(counts["landed_within_50s"], n),
            "first_attempt": wilson_interval(counts["first_attempt"], n),
            "failures": wilson_interval(sum(1 for r in rows if r.get("failure")), n),
        },
    }


def realtime_factor(rows: Sequence[dict], clock: str = "cpu_s") -> float | None:
    """Simulated seconds per second of one worker (per core), over all runs: per second of the worker's CPU time
    (``cpu_s``, what one core delivers whatever else the machine runs) or of wall-clock time (``wall_s``, which
    also counts the time other processes had the core)."""
    sim = sum(r["sim_time_s"] for r in rows if r.get("sim_time_s") and r.get(clock))
    spent = sum(r[clock] for r in rows if r.get("sim_time_s") and r.get(clock))
    return round(sim / spent, 2) if spent > 0 else None


def summarise(rows: Sequence[dict], meta: dict | None = None) -> dict:
    """``summary.json``: per controller (all winds pooled) :func:`group_stats`, ``realtime_factor``, and with several
    winds ``wind_sweep`` ``{wind: {controller: stats}}`` (wind as a string, m/s; "scenario" = the scenario's own)."""
    out: dict[str, Any] = {}
    ctrls = [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]
    for c in ctrls:
        out[c] = group_stats([r for r in rows if r["controller"] == c])
    out["realtime_factor"] = realtime_factor(rows)
    out["realtime_factor_wall"] = realtime_factor(rows, "wall_s")
    winds = list(dict.fromkeys(r.get("wind_m_s") for r in rows))
    if len(winds) > 1:
        out["wind_sweep"] = {_wind_key(w): {c: group_stats([r for r in rows if r["controller"] == c
                                                           and r.get("wind_m_s") == w]) for c in ctrls}
                             for w in winds}
    if meta:
        out["campaign"] = meta
    return out


def _wind_key(w) -> str:
    return "scenario" if w is None else f"{float(w):g}"


# ---------------------------------------------------------------------------------------------------- running


def campaign_specs(scenario: str, seeds: Iterable[int], controllers: Sequence[str], winds: Sequence[float | None],
                   duration_s: float, camera: str, cfg, pose_noise=None) -> list[RunSpec]:
    """Every run of a campaign, in the order of the tables: wind, controller, seed."""
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS}, not {camera!r}")
    return [RunSpec(scenario, int(s), c, w, duration_s, camera, cfg, pose_noise) for w in winds for c in controllers
            for s in seeds]


def run_campaign(specs: Sequence[RunSpec], jobs: int, on_result: Callable[[list[dict]], None] | None = None,
                 worker: Callable[[RunSpec], dict] = run_one) -> list[dict]:
    """Run ``specs`` on ``jobs`` worker processes (1: in this process) and return the rows in spec order;
    ``on_result(rows_so_far)`` after each run (completion order)."""
    done: dict[int, dict] = {}
    if jobs <= 1 or len(specs) <= 1:
        for i, s in enumerate(specs):
            done[i] = worker(s)
            if on_result:
                on_result(list(done.values()))
        return [done[i] for i in range(len(specs))]
    import multiprocessing

    # One BLAS thread per worker: the workers are the parallelism (inherited by the spawned children).
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(worker, s): i for i, s in enumerate(specs)}
        for f in as_completed(futures):
            i = futures[f]
            try:
                done[i] = f.result()
            except Exception as exc:  # the worker process itself died
                s = specs[i]
                done[i] = {**{k: None for k in RUN_COLUMNS}, "scenario": s.scenario, "seed": s.seed,
                           "controller": s.controller, "wind_m_s": s.wind_m_s, "landed": False, "failure": False,
                           "error": f"{type(exc).__name__}: {exc}"}
            if on_result:
                on_result(list(done.values()))
    return [done[i] for i in range(len(specs))]


def progress_line(rows: Sequence[dict], total: int) -> str:
    """The running statistics after each finished run: per controller landed, under 10°, sink/offset medians."""
    parts = [f"campaign {len(rows)}/{total}"]
    for c in CONTROLLERS:
        g = [r for r in rows if r.get("controller") == c]
        if not g:
            continue
        s = group_stats(g)
        k = s["counts"]
        parts.append(f"{c}: landed {k['landed']}/{len(g)}, <10° {k['under_deg']['10']}/{len(g)}, "
                     f"failures {s['failures']}, sink med {_fmt(s['sink_m_s']['median'])} m/s, "
                     f"offset med {_fmt(s['offset_m']['median'])} m")
    return " | ".join(parts)


def _fmt(v, spec: str = ".2f") -> str:
    return "–" if v is None else format(v, spec)


# ---------------------------------------------------------------------------------------------------- run directory


def write_run_dir(out_dir: Path, rows: Sequence[dict], summary: dict, plots: bool = True) -> list[Path]:
    """``summary.json``, ``summary.md``, ``runs.csv`` and (``plots``) the PNGs; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [out_dir / "summary.json", out_dir / "summary.md", out_dir / "runs.csv"]
    files[0].write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    files[1].write_text(summary_markdown(summary), encoding="utf-8")
    with open(files[2], "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=RUN_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in RUN_COLUMNS})
    if plots:
        files += make_plots(out_dir, rows, summary)
    return files


def _pct(v) -> str:
    return "–" if v is None else f"{100.0 * v:.1f} %"


def _ci(ci) -> str:
    return "–" if ci is None else f"[{100.0 * ci[0]:.1f}, {100.0 * ci[1]:.1f}] %"


def summary_markdown(summary: dict) -> str:
    """``summary.md``: the figures of ``summary.json`` as tables, shares with their 95 % Wilson intervals."""
    meta = summary.get("campaign", {})
    ctrls = [c for c in CONTROLLERS if c in summary]
    lines = [f"# Landing campaign — {meta.get('scenario', '?')}", ""]
    if meta:
        lines += [f"- seeds {meta.get('seed_from')}..{meta.get('seed_from', 0) + meta.get('seeds', 0) - 1} "
                  f"({meta.get('seeds')} per controller and wind), camera: {meta.get('camera')}, "
                  f"duration limit {meta.get('duration_s')} s, jobs {meta.get('jobs')}"
                  + (f"; pose-noise model: {meta['pose_noise']}" if meta.get("pose_noise") else ""),
                  ("- mean wind: " + (f"the scenario's, {meta.get('scenario_wind_m_s')} m/s"
                                      if meta.get("winds", [None]) == [None] else
                                      f"{', '.join(_wind_key(w) for w in meta['winds'])} m/s (the scenario's: "
                                      f"{meta.get('scenario_wind_m_s')} m/s)")),
                  f"- real-time factor per core: {summary.get('realtime_factor')} (simulated s per CPU s of a "
                  f"worker; per wall-clock s on this machine's load: {summary.get('realtime_factor_wall')}); wall "
                  f"time {meta.get('wall_s')} s", ""]
    lines += ["Shares are fractions of all runs; [a, b] is the 95 % Wilson score interval. A failure is a "
              f"touchdown at ≥ {FAILURE_TILT_DEG:g}° deck tilt, a crash or a ditching.", ""]
    lines += ["| figure | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]

    def row(label, fn):
        lines.append(f"| {label} | " + " | ".join(fn(summary[c]) for c in ctrls) + " |")

    row("runs", lambda s: str(s["runs"]))
    row("landed", lambda s: f"{_pct(s['landed'])} {_ci(s['wilson_95']['landed'])}")
    for d in TILT_LIMITS_DEG:
        row(f"under {d}°", lambda s, d=str(d): f"{_pct(s['under_deg'][d])} {_ci(s['wilson_95']['under_deg'][d])}")
    row("failures", lambda s: f"{s['failures']} {_ci(s['wilson_95']['failures'])}")
    row(f"landed within {WITHIN_S:g} s of the forecast first ready",
        lambda s: f"{_pct(s['landed_within_50s'])} {_ci(s['wilson_95']['landed_within_50s'])}")
    row("first attempt", lambda s: f"{_pct(s['first_attempt'])} {_ci(s['wilson_95']['first_attempt'])}")
    row("first ready → touchdown s (median / p95)", lambda s: f"{_fmt(s['ready_s']['median'], '.1f')} / "
                                                               f"{_fmt(s['ready_s']['p95'], '.1f')}")
    row("sink m/s (median / p95)", lambda s: f"{_fmt(s['sink_m_s']['median'])} / {_fmt(s['sink_m_s']['p95'])}")
    row("offset m (median / p95)", lambda s: f"{_fmt(s['offset_m']['median'])} / {_fmt(s['offset_m']['p95'])}")
    row("LAND phase s (median)", lambda s: _fmt(s["land_phase_s"]["median"], ".1f"))
    row("tag lost (REACQUIRE entered)", lambda s: _pct(s["tag_lost"]))
    row("came down more than once (lift-off after a contact)", lambda s: _pct(s.get("more_than_one_contact")))
    row("forecast off track at least once (trips median / p95)",
        lambda s: f"{_pct(s.get('forecast_off_track'))} ({_fmt((s.get('off_track_trips') or {}).get('median'), '.1f')}"
                  f" / {_fmt((s.get('off_track_trips') or {}).get('p95'), '.1f')})")
    row("runs that raised", lambda s: str(s["errors"]))
    sweep = summary.get("wind_sweep")
    if sweep:
        lines += ["", "## Wind sweep", "", "| mean wind m/s | controller | runs | under 10° | failures | "
                  f"within {WITHIN_S:g} s |", "|---|---|---|---|---|---|"]
        for w, by in sweep.items():
            for c, s in by.items():
                lines.append(f"| {w} | {c} | {s['runs']} | {_pct(s['under_deg']['10'])} "
                             f"{_ci(s['wilson_95']['under_deg']['10'])} | {s['failures']} | "
                             f"{_pct(s['landed_within_50s'])} {_ci(s['wilson_95']['landed_within_50s'])} |")
    if summary.get("faults"):
        from companion.faults import faults_markdown

        lines += [""] + faults_markdown(summary["faults"]).rstrip("\n").split("\n")
    plots = meta.get("plots") or []
    if plots:
        lines += ["", "## Plots", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in plots]
    return "\n".join(lines) + "\n"


_COLOURS = {"mpc_ne": "tab:blue", "standard": "tab:orange"}
_LABELS = {"mpc_ne": "MPC-NE", "standard": "standard MPC"}


def make_plots(out_dir: Path, rows: Sequence[dict], summary: dict) -> list[Path]:
    """The campaign's PNGs (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ctrls = [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]
    by = {c: [r for r in rows if r["controller"] == c] for c in ctrls}
    landed = {c: [r for r in by[c] if r.get("landed") and r.get("tilt_deg") is not None] for c in ctrls}
    files = []

    # Touchdown deck tilt, percent of runs per 2.5° bin (the paper's Fig. 5/6), limits marked.
    tilts = [r["tilt_deg"] for c in ctrls for r in landed[c]]
    top = max(30.0, math.ceil(max(tilts, default=0.0) / 2.5) * 2.5 + 2.5)
    bins = np.arange(0.0, top + 1e-9, 2.5)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c in ctrls:  # full-width bins, overlaid (the bin edges are the tilt ranges)
        h, _ = np.histogram([r["tilt_deg"] for r in landed[c]], bins=bins)
        share = 100.0 * h / max(len(by[c]), 1)
        s = summary[c]
        ax.bar(bins[:-1], share, width=2.5, align="edge", color=_COLOURS[c], alpha=0.55, edgecolor=_COLOURS[c],
               label=f"{_LABELS[c]} (n={s['runs']}; <10° {_pct(s['under_deg']['10'])}, "
                     f"<15° {_pct(s['under_deg']['15'])}, not landed {_pct(1.0 - s['landed'] if s['runs'] else None)})")
    for d in TILT_LIMITS_DEG:
        ax.axvline(d, color="red" if d == FAILURE_TILT_DEG else "grey", ls="--" if d == FAILURE_TILT_DEG else ":",
                   lw=1)
    ax.set_xticks(bins[::2])
    ax.set_xlabel("deck tilt at touchdown (deg; 2.5° bins)")
    ax.set_ylabel("share of runs (%)")
    ax.set_title(f"Touchdown deck tilt — {summary.get('campaign', {}).get('scenario', '')} (red: failure limit)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    files.append(_save(fig, out_dir / "tilt_histogram.png"))

    # Sink speed and pad offset at touchdown: box plots with every run drawn over them.
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, key, label in ((axes[0], "sink_m_s", "sink speed relative to the deck (m/s)"),
                           (axes[1], "offset_m", "offset from the pad centre (m)")):
        data = [[r[key] for r in landed[c] if r.get(key) is not None] for c in ctrls]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(ctrls) + 1), [_LABELS[c] for c in ctrls])
        for i, (c, d) in enumerate(zip(ctrls, data)):
            jitter = np.linspace(-0.12, 0.12, len(d)) if len(d) > 1 else np.zeros(len(d))
            ax.plot(np.full(len(d), i + 1.0) + jitter, d, "o", ms=3, alpha=0.6, color=_COLOURS[c])
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Touchdown sink speed and offset (landed runs)")
    files.append(_save(fig, out_dir / "sink_offset.png"))

    # Time from the forecast first ready to touchdown: empirical CDF over all runs (a run that never landed never
    # reaches it).
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ready = {c: np.sort([r["ready_s"] for r in landed[c] if r.get("ready_s") is not None]) for c in ctrls}
    t_max = 1.05 * max([WITHIN_S] + [float(t[-1]) for t in ready.values() if len(t)])
    for c in ctrls:
        t, n = ready[c], max(len(by[c]), 1)
        # steps at every touchdown, the last share held to the right edge (the runs that never landed stay out)
        ax.step(np.concatenate([[0.0], t, [t_max]]), np.concatenate([np.arange(len(t) + 1) / n, [len(t) / n]]),
                where="post", color=_COLOURS[c],
                label=f"{_LABELS[c]} (within {WITHIN_S:g} s: {_pct(summary[c]['landed_within_50s'])})")
    ax.axvline(WITHIN_S, color="red", ls="--", lw=1, label=f"{WITHIN_S:g} s")
    ax.set_xlim(0.0, t_max)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("time from the forecast first ready to touchdown (s)")
    ax.set_ylabel("share of runs landed")
    ax.set_title("Forecast-ready → touchdown")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    files.append(_save(fig, out_dir / "ready_to_touchdown_cdf.png"))

    sweep = summary.get("wind_sweep")
    if sweep and all(w != "scenario" for w in sweep):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for c in ctrls:
            w = [float(k) for k in sweep]
            y = [sweep[k][c]["under_deg"]["10"] for k in sweep]
            ci = [sweep[k][c]["wilson_95"]["under_deg"]["10"] for k in sweep]
            err = np.array([[yy - lo, hi - yy] for yy, (lo, hi) in zip(y, ci)]).T
            ax.errorbar(w, y, yerr=err, marker="o", capsize=4, color=_COLOURS[c], label=_LABELS[c])
        ax.set_xlabel("mean wind (m/s)")
        ax.set_ylabel("share under 10° (95 % Wilson)")
        ax.set_title("Wind sweep")
        ax.set_ylim(0.0, 1.02)
        ax.legend()
        ax.grid(alpha=0.3)
        files.append(_save(fig, out_dir / "wind_sweep.png"))
    return files


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------------- the command


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_output(record_dir: str, scenario: str) -> Path:
    from companion.commands.sim import scenario_label

    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path(record_dir) / f"{stamp}-campaign-{scenario_label(scenario)}"


def main(base_cfg, args, record_dir: str) -> int:
    """``companion sim --lockstep --seeds N ...``: run the campaign, print the summary (``--json``: summary.json)
    and write the run directory.  Exit 0 when every run was flown (figures are the result), 1 when a run raised
    (or, with ``--faults``, a fault row is not safe)."""
    from companion.commands.sim import scenario_label

    controllers = list(CONTROLLERS) if args.controller == "both" else [args.controller or "mpc_ne"]
    winds = list(dict.fromkeys(args.wind_m_s)) if args.wind_m_s else [None]
    seeds = range(args.seed_from, args.seed_from + args.seeds)
    jobs = args.jobs if args.jobs else machine_cores()
    camera = "truth-deck" if args.truth_deck else args.camera
    model = None
    if camera == "pose-noise":
        from companion.pose_noise import model_for

        try:
            model = model_for(scenario_for(args.scenario, None), args.pose_noise_fit)
        except ValueError as exc:
            print(f"companion sim: --pose-noise-fit: {exc}", file=sys.stderr)
            return 2
        print(f"companion sim: pose-noise model: {model.describe()}", file=sys.stderr)
    specs = campaign_specs(args.scenario, seeds, controllers, winds, args.duration_s, camera, base_cfg, model)
    out_dir = Path(args.output) if args.output else default_output(record_dir, args.scenario)
    end = "\r" if sys.stderr.isatty() else "\n"
    print(f"companion sim: campaign of {len(specs)} runs on {jobs} worker(s) → {out_dir}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    rows = run_campaign(specs, jobs, on_result=lambda rs: print(progress_line(rs, len(specs)), end=end,
                                                                   file=sys.stderr, flush=True))
    if end == "\r":
        print(file=sys.stderr)
    meta = {"scenario": scenario_label(args.scenario), "scenario_arg": args.scenario, "seeds": args.seeds,
            "seed_from": args.seed_from, "controllers": controllers, "winds": winds, "duration_s": args.duration_s,
            "scenario_wind_m_s": scenario_for(args.scenario, None).wind.mean_m_s,
            "camera": camera, "jobs": jobs,
            **({"pose_noise": model.describe()} if model else {}),
            "wall_s": round(time.perf_counter() - t0, 1)}
    summary = summarise(rows, meta)
    if getattr(args, "faults", None) is not None:  # the fault table in the same run directory and summary
        from companion import faults

        summary["faults"] = faults.run_faults(args.faults or None, base_cfg, out_dir / "faults", jobs)
    if not args.no_plots:
        meta["plots"] = list(PLOTS)
        if "wind_sweep" in summary and None not in winds:
            meta["plots"].append("wind_sweep.png")
    files = write_run_dir(out_dir, rows, summary, plots=not args.no_plots)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print((out_dir / "summary.md").read_text(encoding="utf-8"))
        print(f"companion sim: wrote {', '.join(p.name for p in files)} in {out_dir}", file=sys.stderr)
    unsafe = [n for n, r in (summary.get("faults") or {}).items() if not r["safe"]]
    return 1 if any(r.get("error") for r in rows) or unsafe else 0
