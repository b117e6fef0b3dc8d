"""`companion bench forecast`: accuracy and cost of the deck-motion forecasters.

    companion bench forecast [--json] [--duration-s 180] [--seed 0] [--real [CSV] ...] [--models ...]

Scenarios (seeded): ``paper-harsh`` (the paper's harsh multi-sine, :func:`sitl.sea.paper_harsh`) and
``irregular`` (JONSWAP broadband sea, :func:`sitl.sea.irregular`), both seen through
:func:`sitl.sea.camera_observations` (30 Hz, jitter, 5 % drops, 0.3° noise, rare 4° outliers); plus, with
``--real PATH``, a recorded deck-motion CSV (the ``companion predict`` format) named after its file; ``--real``
without a path is the bundled Humboldt buoy record, ``../shared/data/deck-motion/real_buoy_humboldt_z05_10hz.csv``
relative to the current directory (a clear error if it is not there).

Each model (FFT-Kalman, AR(p), persistence, auto) replays the observations causally
(:func:`companion.commands.predict.replay`).  nRMSE at 0.25 / 0.5 / 1.0 s is scored over every forecast made
from ``--score-from-s`` (default 30 s) after the first observation, for all models alike, against the true deck
motion (noise-free) on the synthetic seas; a real record is scored on its own protocol (below).  ``ready_s`` =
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

Real records are scored on the protocol of issue 14, for every model alike: one forecast origin per second
(the last observation at or before each whole second from ``--real-score-from-s``, default 62 s, after the
first observation), the truth at t + h = the later valid observations linearly interpolated, nRMSE = RMSE /
standard deviation of those truths.  Beside the project's models the table carries ``sliding_ar``
(:func:`sliding_ar_baseline`), a textbook reference computed here: at every origin, least squares AR(20) fitted
on a uniform 10 Hz grid of the last 60 s ending exactly at the origin (window mean removed), iterated forward;
its JSON entry has ``nrmse`` and ``nrmse_axes`` only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from companion.commands.predict import DeckLog, InputError, _interp_valid, horizon_key, read_deck_csv, replay
from companion.schema.forecast import ForecastConfig
from sitl.sea import camera_observations, irregular, paper_harsh

HORIZONS_S = (0.25, 0.5, 1.0)
MODELS = ("fft_kalman", "ar", "persistence", "auto")
DEFAULT_REAL = os.path.join("..", "shared", "data", "deck-motion", "real_buoy_humboldt_z05_10hz.csv")
BASELINE = "sliding_ar"
BASELINE_WINDOW_S = 60.0
BASELINE_LAGS = 20
BASELINE_RATE_HZ = 10.0


def origin_indices(t_s: np.ndarray, start_s: float, every_s: float, horizon_s: float) -> np.ndarray:
    """Indices of the forecast origins: the last observation at or before each ``t_first + start_s + k·every_s``
    whose ``horizon_s`` later is still inside the log."""
    t0 = float(t_s[0])
    marks = np.arange(t0 + start_s, float(t_s[-1]) - horizon_s + 1e-9, every_s)
    idx = np.searchsorted(t_s, marks + 1e-9, side="right") - 1
    return np.unique(idx[idx >= 0])


def sliding_ar_baseline(t_s: np.ndarray, y: np.ndarray, origins: np.ndarray, horizons_s: tuple[float, ...],
                        window_s: float = BASELINE_WINDOW_S, lags: int = BASELINE_LAGS,
                        rate_hz: float = BASELINE_RATE_HZ) -> np.ndarray:
    """The reference sliding-window least-squares AR forecast (issue 14) of one axis from each origin index.

    At origin t_o (an observation time): the valid observations up to t_o, linearly interpolated on the uniform
    grid t_o − k/rate_hz, k = 0..N−1 (N = window_s·rate_hz; the grid ends exactly at the newest observation);
    z = grid − its mean; z_k = Σ_{j=1..lags} a_j z_{k−j} fitted by ordinary least squares; the recursion run
    forward from the newest ``lags`` grid values; the forecast at t_o + h linearly interpolated between grid
    steps, plus the mean.  Returns forecasts (len(origins), len(horizons_s)), rad; NaN where the window is
    not yet full.
    """
    dt = 1.0 / rate_hz
    n = int(round(window_s * rate_hz))
    ok = np.isfinite(y)
    tv, yv = t_s[ok], y[ok]
    hs = np.asarray(horizons_s, dtype=float)
    steps = int(np.ceil(hs.max() * rate_hz)) + 1
    out = np.full((len(origins), len(hs)), np.nan)
    back = dt * np.arange(n)[::-1]
    for r, k in enumerate(origins):
        t_o = float(t_s[k])
        m = int(np.searchsorted(tv, t_o, side="right"))
        if m < 2 or t_o - tv[0] < window_s:
            continue
        z = np.interp(t_o - back, tv[:m], yv[:m])
        mean = float(z.mean())
        z = z - mean
        x = np.lib.stride_tricks.sliding_window_view(z[:-1], lags)[:, ::-1]
        coef = np.linalg.lstsq(x, z[lags:], rcond=None)[0]
        buf = np.empty(lags + steps)
        buf[:lags] = z[-lags:]
        a = coef[::-1]
        for j in range(steps):
            buf[lags + j] = a @ buf[j:j + lags]
        path = buf[lags - 1:] + mean  # path[0] = the origin
        out[r] = np.interp(hs * rate_hz, np.arange(steps + 1), path)
    return out


def origin_nrmse(t_s: np.ndarray, y: np.ndarray, origins: np.ndarray, preds: np.ndarray,
                 horizons_s: tuple[float, ...]) -> dict[float, float | None]:
    """nRMSE per horizon of forecasts ``preds[r, j]`` made at ``t_s[origins[r]]`` for ``+ horizons_s[j]``: the
    truth = later valid observations interpolated (:func:`companion.commands.predict._interp_valid`),
    normalised by the standard deviation of the scored truths."""
    out: dict[float, float | None] = {}
    for j, h in enumerate(horizons_s):
        truth = _interp_valid(t_s, y, t_s[origins] + h)
        e = preds[:, j] - truth
        m = np.isfinite(e)
        std = float(np.std(truth[m])) if m.sum() >= 2 else 0.0
        out[h] = float(np.sqrt(np.mean(e[m] ** 2)) / std) if std > 0 else None
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--duration-s", type=float, default=180.0, help="length of each synthetic log (default 180)")
    parser.add_argument("--seed", type=int, default=0, help="seed of sea and observations (default 0)")
    parser.add_argument("--real", action="append", default=[], metavar="CSV", nargs="?", const=DEFAULT_REAL,
                        help="also run on a recorded deck-motion CSV (repeatable; without a path: the Humboldt buoy "
                             f"record {DEFAULT_REAL})")
    parser.add_argument("--real-score-from-s", type=float, default=62.0,
                        help="real records: first forecast origin, s after the first observation (default 62)")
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
        if not os.path.exists(path):
            hint = " (the bundled record: run from the repository root, beside ../shared)" if path == DEFAULT_REAL else ""
            raise InputError(f"{path}: no such file{hint}")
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
        real = truth is None
        origins = origin_indices(log.t_s, args.real_score_from_s, 1.0, max(HORIZONS_S)) if real else None
        if real:
            if not len(origins):
                print(f"companion bench forecast: {name}: too short for one origin from {args.real_score_from_s:g} s "
                      f"(--real-score-from-s)", file=sys.stderr)
                return 2
            base = {a: origin_nrmse(log.t_s, y, origins, sliding_ar_baseline(log.t_s, y, origins, HORIZONS_S),
                                    HORIZONS_S)
                    for a, y in zip(("roll", "pitch"), (log.roll_rad, log.pitch_rad))}
            result[name][BASELINE] = {"nrmse": {horizon_key(h): _mean_axes(base, h) for h in HORIZONS_S},
                                      "nrmse_axes": {a: {horizon_key(h): base[a][h] for h in HORIZONS_S} for a in base}}
            if not args.json:
                print(f"  (real record: {len(origins)} origins, one per second from {args.real_score_from_s:g} s)")
                _print_entry(BASELINE, result[name][BASELINE])
        for m in models:
            res = replay(log, cfg, HORIZONS_S, model=m, truth=truth, score_from_s=args.score_from_s)
            rs = [res.ready_s[a] for a in ("roll", "pitch")]
            ready_s = None if any(r is None for r in rs) else max(rs)
            sc = res.nrmse
            if real:
                sc = {a: origin_nrmse(log.t_s, y, origins, res.predictions[origins, i], HORIZONS_S)
                      for i, (a, y) in enumerate(zip(("roll", "pitch"), (log.roll_rad, log.pitch_rad)))}
            entry = {
                "nrmse": {horizon_key(h): _mean_axes(sc, h) for h in HORIZONS_S},
                "nrmse_axes": {a: {horizon_key(h): sc[a][h] for h in HORIZONS_S} for a in ("roll", "pitch")},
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
                idt = (f" (median {entry['update_us_median']:.0f} µs, p99 {entry['update_us_p99'] / 1e3:.2f} ms; "
                       f"CPU {entry['update_cpu_us']:.0f} µs")
                idt += ")" if entry["identify_ms"] is None else (f"; {entry['update_us_without_reid']:.0f} µs without "
                                                                f"re-id; re-id {entry['identify_ms']:.1f} ms)")
                rtxt = "never" if ready_s is None else f"{ready_s:.1f} s"
                _print_entry(m, entry, f"  ready {rtxt}  update {entry['update_us']:.0f} µs{idt}  "
                                       f"forecast {entry['forecast_us']:.0f} µs")
    if args.json:
        print(json.dumps({"scenarios": result}))
    return 0


def _print_entry(model: str, entry: dict, tail: str = "") -> None:
    figs = "  ".join(f"{h:g}s {_f(entry['nrmse'][horizon_key(h)])}" for h in HORIZONS_S)
    axes = " ".join(f"{a[0]}:" + "/".join(_f(entry["nrmse_axes"][a][horizon_key(h)]) for h in HORIZONS_S)
                    for a in ("roll", "pitch"))
    print(f"  {model:12s} nRMSE {figs}  [{axes}]{tail}")


def _mean_axes(nrmse: dict[str, dict[float, float | None]], h: float) -> float | None:
    """nRMSE of both axes together: the root mean of the two axes' squared nRMSE."""
    v = [nrmse[a][h] for a in ("roll", "pitch")]
    if any(x is None for x in v):
        return None
    return float(np.sqrt(np.mean(np.square(v))))


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"
