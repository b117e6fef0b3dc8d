"""`companion report RUN_DIR`: touchdown figures and plots of a recorded run (matplotlib, Agg backend).

Reads the run directory written by the daemon (``ticks.csv``, ``events.log``, ``summary.json``, and
``landing.json`` when ``companion sim`` produced it).  Prints the touchdown figures and writes PNGs to
``RUN_DIR/plots/``: ``height.png`` (gear height above the deck, with the phases shaded), ``tilt.png`` (deck tilt
observed vs the forecast made 1 s earlier, and vs the forecast for "now"), ``phases.png`` (phase over time),
``setpoints.png`` (commanded NED velocity and yaw rate vs the measured velocity).  ``--json`` prints the figures
as JSON.  Exit 2 if RUN_DIR is not a run directory.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from companion.mission import PHASE_CODES
from companion.recorder import read_events, read_ticks


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", help="a run directory (contains ticks.csv)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--no-plots", action="store_true", help="only print the figures")


def _arr(cols, key) -> np.ndarray:
    v = cols.get(key, [])
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return np.full(len(v), np.nan)


def _spans(t: np.ndarray, phases: list[str]):
    out = []
    if not len(t):
        return out
    start, cur = t[0], phases[0]
    for ti, p in zip(t[1:], phases[1:]):
        if p != cur:
            out.append((start, ti, cur))
            start, cur = ti, p
    out.append((start, t[-1], cur))
    return out


PHASE_COLOURS = {"SEARCH": "#dddddd", "ALIGN": "#cfe2ff", "WAIT": "#fff3cd", "LAND": "#d1e7dd", "TOUCHDOWN": "#a3cfbb",
                 "ABORT": "#f8d7da", "REACQUIRE": "#f5c2c7", "STAND_DOWN": "#e2e3e5", "HANDED_BACK": "#e2e3e5"}


def make_plots(run_dir: str | Path) -> list[Path]:
    """Write the PNGs of the module docstring; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    cols = read_ticks(run_dir)
    t = _arr(cols, "t_s")
    if not len(t):
        return []
    t0 = t[0]
    tt = t - t0
    phases = [str(p) for p in cols.get("phase", [])]
    out_dir = run_dir / "plots"
    out_dir.mkdir(exist_ok=True)
    paths = []

    def shade(ax):
        for a, b, p in _spans(tt, phases):
            if p in PHASE_COLOURS:
                ax.axvspan(a, b, color=PHASE_COLOURS[p], alpha=0.6, lw=0)
                if b - a > 0.05 * (tt[-1] - tt[0] + 1e-9):
                    ax.text((a + b) / 2, 1.0, p, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7)

    fig, ax = plt.subplots(figsize=(11, 4))
    shade(ax)
    ax.plot(tt, _arr(cols, "height_above_deck_m"), "k-", lw=1, label="gear height above deck")
    ax.set_xlabel("time since start [s]")
    ax.set_ylabel("m")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "height.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(11, 4))
    shade(ax)
    obs = np.degrees(_arr(cols, "deck_tilt_rad"))
    obs[~(_arr(cols, "deck_age_s") <= 0.25)] = np.nan  # gaps while the tag is not seen (the record holds the last pose)
    ax.plot(tt, obs, "k-", lw=1, label="observed deck tilt")
    ax.plot(tt, np.degrees(_arr(cols, "forecast_tilt_now_rad")), "b-", lw=0.8, alpha=0.7, label="forecast for now")
    f1 = np.degrees(_arr(cols, "forecast_tilt_1s_rad"))
    ax.plot(tt + 1.0, f1, "r--", lw=0.8, alpha=0.8, label="forecast made 1 s earlier")
    ax.set_xlabel("time since start [s]")
    ax.set_ylabel("deg")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "tilt.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(11, 3))
    codes = np.array([PHASE_CODES.get(p, -1) for p in phases])
    ax.step(tt, codes, where="post")
    used = sorted(set(codes))
    names = {v: k for k, v in PHASE_CODES.items()}
    ax.set_yticks(used, [names.get(c, "?") for c in used], fontsize=7)
    ax.set_xlabel("time since start [s]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "phases.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(11, 8), sharex=True)
    for ax, sp, meas, label in zip(axes, ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s"),
                                   ("vx_m_s", "vy_m_s", "vz_m_s", "yaw_rate_rad_s"),
                                   ("vN [m/s]", "vE [m/s]", "vD [m/s]", "yaw rate [rad/s]")):
        shade(ax)
        ax.plot(tt, _arr(cols, sp), "r-", lw=0.8, label="setpoint")
        ax.plot(tt, _arr(cols, meas), "k-", lw=0.8, alpha=0.7, label="measured")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time since start [s]")
    fig.tight_layout()
    paths.append(out_dir / "setpoints.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def figures(run_dir: Path) -> dict:
    cols = read_ticks(run_dir)
    t = _arr(cols, "t_s")
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    landing = json.loads((run_dir / "landing.json").read_text()) if (run_dir / "landing.json").exists() else {}
    td = landing.get("touchdown") or summary.get("touchdown")
    obs = _arr(cols, "deck_tilt_rad")
    obs[~(_arr(cols, "deck_age_s") <= 0.25)] = np.nan
    f1 = _arr(cols, "forecast_tilt_1s_rad")
    # Forecast error at 1 s: the forecast made at t_i for t_i + 1 s vs the observation nearest t_i + 1 s.
    err = []
    if len(t) > 2:
        idx = np.searchsorted(t, t + 1.0)
        ok = (idx < len(t)) & np.isfinite(f1)
        idx_ok = idx[ok]
        e = f1[ok] - obs[idx_ok]
        err = e[np.isfinite(e)]
    return {
        "run_dir": str(run_dir), "ticks": int(len(t)), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "final_phase": summary.get("final_phase", "(no summary: the run did not end cleanly)"),
        "phases": summary.get("phase_durations_s", {}), "touchdown": td,
        "landed": landing.get("landed", summary.get("final_phase") == "DONE"),
        "forecast_tilt_error_1s_deg_rms": float(np.degrees(np.sqrt(np.mean(np.square(err))))) if len(err) else None,
        "events": len(read_events(run_dir)) if (run_dir / "events.log").exists() else 0,
        "overruns": summary.get("overruns"),
    }


def main(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    if not (run_dir / "ticks.csv").exists():
        print(f"companion report: {run_dir} is not a run directory (no ticks.csv)", file=sys.stderr)
        return 2
    try:
        fig = figures(run_dir)
    except (ValueError, OSError) as exc:
        print(f"companion report: cannot read {run_dir}: {exc}", file=sys.stderr)
        return 2
    if not args.no_plots:
        fig["plots"] = [str(p) for p in make_plots(run_dir)]
    if args.json:
        print(json.dumps(fig, indent=2, default=lambda x: None if isinstance(x, float) and not math.isfinite(x) else str(x)))
        return 0
    print(f"run {run_dir}: {fig['ticks']} ticks over {fig['duration_s']:.1f} s, final phase {fig['final_phase']}, "
          f"{'landed' if fig['landed'] else 'not landed'}")
    td = fig["touchdown"]
    if td:
        if "tilt_deg" in td:
            since, first = td.get("time_since_ready_s"), td.get("time_since_first_ready_s")
            print(f"  touchdown: tilt {td['tilt_deg']:.2f} deg, sink {td['sink_m_s']:.2f} m/s, offset {td['offset_m']:.3f} m, "
                  f"time since forecast first ready {first if first is None else round(first, 1)} s "
                  f"(since its last ready streak began {since if since is None else round(since, 1)} s)")
        else:
            print(f"  touchdown (daemon's view): {td}")
    if fig["phases"]:
        print("  phases: " + ", ".join(f"{k} {v:.1f} s" for k, v in fig["phases"].items()))
    if fig["forecast_tilt_error_1s_deg_rms"] is not None:
        print(f"  deck-tilt forecast error at 1 s: {fig['forecast_tilt_error_1s_deg_rms']:.2f} deg RMS")
    for p in fig.get("plots", []):
        print(f"  plot: {p}")
    return 0
