"""`companion bench forecast`: accuracy and cost of the deck-motion forecasters.

    companion bench forecast [--json] [--duration-s 180] [--seed 0] [--real CSV ...] [--models ...]

Scenarios (seeded): ``paper-harsh`` (the paper's harsh multi-sine, :func:`sitl.sea.paper_harsh`) and
``irregular`` (JONSWAP broadband sea, :func:`sitl.sea.irregular`), both seen through
:func:`sitl.sea.camera_observations` (30 Hz, jitter, 5 % drops, 0.3° noise, rare 4° outliers); plus, with
``--real PATH``, a recorded deck-motion CSV (the ``companion predict`` format) named after its file.

Each model (FFT-Kalman, AR(p), persistence, auto) replays the observations causally
(:func:`companion.commands.predict.replay`).  nRMSE at 0.25 / 0.5 / 1.0 s is scored over every forecast made
from ``--score-from-s`` (default 30 s) after the first observation, for all models alike; on the synthetic seas
against the true deck motion (noise-free), on a real record against its later observations.  ``ready_s`` =
time from the first observation until both axes are ready (null if never).  ``update_us`` = mean wall time per
``update`` including the periodic re-identification (``update_us_median``, ``update_us_p99``: its median and
99th percentile; the identifications are the tail), ``update_us_without_reid`` the mean over the updates that
ran none, ``update_cpu_us`` the CPU (process) time per update, less inflated by a busy machine,
``identify_ms`` the extra cost of one re-identification (one axis), ``forecast_us`` the cost of one full
``forecast`` call (101 steps with variances).

JSON: ``{"scenarios": {NAME: {MODEL: {"nrmse": {"0.25": .., "0.5": .., "1.0": ..}, "ready_s": ..,
"update_us": .., "update_us_median": .., "update_us_p99": .., "update_us_without_reid": .., "update_cpu_us": ..,
"forecast_us": .., "identify_ms": .., "nrmse_axes": {..}}}}}``
(``nrmse`` of a model = root mean square of its roll and pitch nRMSE).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from companion.commands.predict import DeckLog, InputError, horizon_key, read_deck_csv, replay
from companion.schema.forecast import ForecastConfig
from sitl.sea import camera_observations, irregular, paper_harsh

HORIZONS_S = (0.25, 0.5, 1.0)
MODELS = ("fft_kalman", "ar", "persistence", "auto")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--duration-s", type=float, default=180.0, help="length of each synthetic log (default 180)")
    parser.add_argument("--seed", type=int, default=0, help="seed of sea and observations (default 0)")
    parser.add_argument("--real", action="append", default=[], metavar="CSV",
                        help="also run on a recorded deck-motion CSV (repeatable)")
    parser.add_argument("--models", default=",".join(MODELS), help=f"comma-separated subset of {','.join(MODELS)}")
    parser.add_argument("--score-from-s", type=float, default=30.0,
                        help="score forecasts made this long after the first observation (default 30)")
    parser.add_argument("--no-synthetic", action="store_true", help="only the --real records")


def _scenarios(args: argparse.Namespace) -> list[tuple[str, DeckLog, tuple[np.ndarray, np.ndarray] | None]]:
    out = []
    if not args.no_synthetic:
        for name, sea in (("paper-harsh", paper_harsh(args.seed)), ("irregular", irregular(args.seed))):
            obs = camera_observations(sea, args.duration_s, seed=args.seed + 1)
            out.append((name, DeckLog(obs.t_s, obs.roll_rad, obs.pitch_rad), (obs.true_roll_rad, obs.true_pitch_rad)))
    for path in args.real:
        log = read_deck_csv(path)
        out.append((os.path.splitext(os.path.basename(path))[0], log, None))
    return out


def main(args: argparse.Namespace) -> int:
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        print(f"companion bench forecast: unknown model(s) {', '.join(bad) or '(none)'}; known: {', '.join(MODELS)}",
              file=sys.stderr)
        return 2
    if args.duration_s <= args.score_from_s + 2.0:
        print("companion bench forecast: --duration-s must exceed --score-from-s by more than 2 s", file=sys.stderr)
        return 2
    try:
        scenarios = _scenarios(args)
    except InputError as exc:
        print(f"companion bench forecast: {exc}", file=sys.stderr)
        return 2
    cfg = ForecastConfig()
    result: dict[str, dict[str, dict]] = {}
    for name, log, truth in scenarios:
        result[name] = {}
        if not args.json:
            dur = float(log.t_s[-1] - log.t_s[0])
            print(f"{name}: {len(log.t_s)} observations over {dur:.0f} s, {log.missing} missing; "
                  f"nRMSE vs {'truth' if truth is not None else 'later observations'}, forecasts from "
                  f"{args.score_from_s:g} s on")
        for m in models:
            res = replay(log, cfg, HORIZONS_S, model=m, truth=truth, score_from_s=args.score_from_s)
            rs = [res.ready_s[a] for a in ("roll", "pitch")]
            ready_s = None if any(r is None for r in rs) else max(rs)
            entry = {
                "nrmse": {horizon_key(h): _mean_axes(res.nrmse, h) for h in HORIZONS_S},
                "nrmse_axes": {a: {horizon_key(h): res.nrmse[a][h] for h in HORIZONS_S} for a in ("roll", "pitch")},
                "ready_s": ready_s,
                "update_us": res.update_us_mean,
                "update_us_median": res.update_us_median,
                "update_us_p99": res.update_us_p99,
                "update_us_without_reid": res.update_us_plain,
                "update_cpu_us": res.update_cpu_us_mean,
                "forecast_us": res.forecast_us_mean,
                "identify_ms": None if res.identify_us_mean is None else res.identify_us_mean / 1e3,
            }
            result[name][m] = entry
            if not args.json:
                figs = "  ".join(f"{h:g}s {_f(entry['nrmse'][horizon_key(h)])}" for h in HORIZONS_S)
                axes = " ".join(f"{a[0]}:" + "/".join(_f(entry["nrmse_axes"][a][horizon_key(h)]) for h in HORIZONS_S)
                                for a in ("roll", "pitch"))
                idt = (f" (median {entry['update_us_median']:.0f} µs, p99 {entry['update_us_p99'] / 1e3:.2f} ms; "
                       f"CPU {entry['update_cpu_us']:.0f} µs")
                idt += ")" if entry["identify_ms"] is None else (f"; {entry['update_us_without_reid']:.0f} µs without "
                                                                f"re-id; re-id {entry['identify_ms']:.1f} ms)")
                rtxt = "never" if ready_s is None else f"{ready_s:.1f} s"
                print(f"  {m:12s} nRMSE {figs}  [{axes}]  ready {rtxt}  update {entry['update_us']:.0f} µs{idt}  "
                      f"forecast {entry['forecast_us']:.0f} µs")
    if args.json:
        print(json.dumps({"scenarios": result}))
    return 0


def _mean_axes(nrmse: dict[str, dict[float, float | None]], h: float) -> float | None:
    """nRMSE of both axes together: the root mean of the two axes' squared nRMSE."""
    v = [nrmse[a][h] for a in ("roll", "pitch")]
    if any(x is None for x in v):
        return None
    return float(np.sqrt(np.mean(np.square(v))))


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"
