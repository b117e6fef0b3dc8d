"""`companion predict`: replay a deck-motion CSV causally through the forecaster and score it.

    companion predict --input deck.csv [--horizons 0.25,0.5,1.0] [--output preds.csv] [--json]
                      [--config FILE] [--model fft_kalman|ar|auto|persistence] [--score all|ready]

Replay: one observation at a time, in file order, exactly as online (``update`` then ``forecast`` at the
observation's time); nothing later in the log is visible to the forecaster.

Scoring: for each forecast made at an observation time t and each horizon h, the forecast value at t + h is
compared with what actually happened: the later observations of the log linearly interpolated at t + h
(between the two valid observations around it; no score if they are more than 0.5 s apart or t + h is past
the end).  nRMSE = RMSE / standard deviation of that axis' valid observations over the whole log.  By default
(``--score ready``) only forecasts made while the forecaster reported ready are scored; ``--score all`` scores
every forecast made after the first 1 s.  ``ready_s`` = time from the first observation to the first moment the
axis was ready (null if never).  Cost: wall time per ``update`` — the mean over all updates, the mean over
those that ran no re-identification, and the extra cost of one re-identification (one axis); plus the CPU time
per update (process time, which a busy machine inflates less than wall time).

Input CSV: a header with ``t_s`` and either ``roll_rad``, ``pitch_rad`` or ``roll_deg``, ``pitch_deg``; other
columns ignored; lines starting with ``#`` and blank lines ignored.  A missing column, a non-numeric cell or time
going backwards exits with code 2 and names the line; an empty or NaN cell is a missing observation (counted).

Calibration and landing use (:mod:`companion.pipeline.forecast_quality`), over the same scored forecasts:
``coverage_1sigma`` / ``coverage_2sigma`` per horizon = share of outcomes within the 1σ / 2σ band the forecast
published (its calibrated ``*_sigma_rad``; 0.68 / 0.95 when calibrated); ``window`` = of the forecasts that
predicted a landing window (``window_now``: tilt bound below ``window_tilt_threshold_rad`` at
``touchdown_horizon_s`` ahead), the share where the outcome's tilt was below the threshold (precision), and of
the outcomes below it, the share that had been predicted (recall).  Over every forecast after the first 1 s:
``ready_share`` per axis = share of the time the axis was ready; ``landing_mode_share`` = share of the time in
each landing mode.

``--json`` prints exactly ``{"axes": {"roll": {"nrmse": {"0.25": x, ...}, "coverage_1sigma": {...},
"coverage_2sigma": {...}, "ready_s": t, "ready_share": s}, "pitch": {...}}, "window": {"threshold_deg": d,
"horizon_s": h, "precision": p, "recall": r, "predicted": n1, "true": n2, "scored": n3}, "landing_mode_share":
{MODE: share}, "observations": n, "missing": m, "model": "..."}`` (figures null when nothing could be scored).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from companion.config import ConfigError, CompanionConfig, load_config
from companion.messages import DeckObservation
from companion.pipeline.forecaster import MAX_SCORE_GAP_S, make_forecaster
from companion.schema.forecast import ForecastConfig

AXES = ("roll", "pitch")


class InputError(Exception):
    """Bad input file: the message names the file and line."""


@dataclass(frozen=True)
class DeckLog:
    """A deck-motion log: times (s), roll and pitch (rad; NaN = missing)."""

    t_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray

    @property
    def missing(self) -> int:
        return int(np.sum(~(np.isfinite(self.roll_rad) & np.isfinite(self.pitch_rad))))


def _cell(text: str, path: str, line_no: int, column: str) -> float:
    s = text.strip()
    if s == "" or s.lower() == "nan":
        return math.nan
    try:
        v = float(s)
    except ValueError:
        raise InputError(f"{path}:{line_no}: column {column!r}: not a number: {s!r}") from None
    if math.isinf(v):
        raise InputError(f"{path}:{line_no}: column {column!r}: not a finite number: {s!r}")
    return v


def read_deck_csv(path: str) -> DeckLog:
    """Read a deck-motion CSV (see the module docstring); raises :class:`InputError` naming the line."""
    try:
        fh = open(path, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    t_list: list[float] = []
    r_list: list[float] = []
    p_list: list[float] = []
    header: list[str] | None = None
    with fh:
        for line_no, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            cells = line.split(",")
            if header is None:
                header = [c.strip() for c in cells]
                if "t_s" not in header:
                    raise InputError(f"{path}:{line_no}: header has no 't_s' column (columns: {', '.join(header)})")
                if "roll_rad" in header and "pitch_rad" in header:
                    cols, scale = ("roll_rad", "pitch_rad"), 1.0
                elif "roll_deg" in header and "pitch_deg" in header:
                    cols, scale = ("roll_deg", "pitch_deg"), math.pi / 180.0
                else:
                    raise InputError(f"{path}:{line_no}: header needs 'roll_rad' and 'pitch_rad' or 'roll_deg' and "
                                     f"'pitch_deg' (columns: {', '.join(header)})")
                it, ir, ip = header.index("t_s"), header.index(cols[0]), header.index(cols[1])
                need = max(it, ir, ip)
                continue
            if len(cells) <= need:
                raise InputError(f"{path}:{line_no}: {len(cells)} cells, the header has {len(header)}")
            t = _cell(cells[it], path, line_no, "t_s")
            if math.isnan(t):
                raise InputError(f"{path}:{line_no}: column 't_s': empty time")
            if t_list and t < t_list[-1]:
                raise InputError(f"{path}:{line_no}: time goes backwards ({t} after {t_list[-1]})")
            t_list.append(t)
            r_list.append(_cell(cells[ir], path, line_no, cols[0]) * scale)
            p_list.append(_cell(cells[ip], path, line_no, cols[1]) * scale)
    if header is None:
        raise InputError(f"{path}: empty file (no header)")
    if not t_list:
        raise InputError(f"{path}: no data rows after the header")
    return DeckLog(np.array(t_list), np.array(r_list), np.array(p_list))


@dataclass
class ReplayResult:
    """Outcome of a causal replay (see :func:`replay`)."""

    model: str
    horizons_s: tuple[float, ...]
    nrmse: dict[str, dict[float, float | None]]
    ready_s: dict[str, float | None]
    update_us_mean: float
    update_us_median: float
    update_us_p99: float
    update_us_max: float
    update_us_plain: float  # mean over the updates that ran no identification
    update_cpu_us_mean: float  # CPU time (process_time) per update: less sensitive to a busy machine
    identifications: int
    forecast_us_mean: float
    identify_us_mean: float | None
    observations: int
    missing: int
    predictions: np.ndarray  # (n, 2, n_horizons)
    ready_flags: np.ndarray  # (n,) bool
    # calibration, landing window and readiness share (see the module docstring); None where nothing scored
    coverage_1sigma: dict[str, dict[float, float | None]] | None = None
    coverage_2sigma: dict[str, dict[float, float | None]] | None = None
    ready_share: dict[str, float | None] | None = None
    window: dict | None = None
    landing_mode_share: dict[str, float] | None = None
    sigmas: np.ndarray | None = None  # (n, 2, n_horizons) published 1σ
    axis_ready_flags: np.ndarray | None = None  # (n, 2) bool


def _interp_valid(t: np.ndarray, y: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Valid observations linearly interpolated at ``targets`` (NaN where not covered within MAX_SCORE_GAP_S)."""
    ok = np.isfinite(y)
    tv, yv = t[ok], y[ok]
    out = np.full(targets.shape, np.nan)
    if len(tv) < 2:
        return out
    j = np.searchsorted(tv, targets, side="right")
    inside = (j > 0) & (j < len(tv))
    j = np.clip(j, 1, len(tv) - 1)
    t0, t1 = tv[j - 1], tv[j]
    good = inside & (t1 - t0 <= MAX_SCORE_GAP_S)
    # exact hit on the last valid sample
    last = targets == tv[-1]
    frac = np.where(t1 > t0, (targets - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0)
    out[good] = (yv[j - 1] + (yv[j] - yv[j - 1]) * frac)[good]
    out[last] = yv[-1]
    return out


def replay(log: DeckLog, cfg: ForecastConfig, horizons_s: tuple[float, ...], model: str | None = None,
           score: str = "ready", truth: tuple[np.ndarray, np.ndarray] | None = None,
           score_from_s: float | None = None) -> ReplayResult:
    """Replay ``log`` causally through ``make_forecaster(cfg, model)`` and score it.

    ``truth`` (roll, pitch at the log's times) replaces the observations as "what happened" (benchmarks on
    synthetic seas); ``score_from_s`` (seconds after the first observation) scores every forecast from then on,
    for every model alike; otherwise ``score`` = "ready" or "all" (see the module docstring).
    """
    f = make_forecaster(cfg, model)
    n = len(log.t_s)
    step = cfg.step_s
    idx = [int(round(h / step)) for h in horizons_s]
    preds = np.full((n, 2, len(horizons_s)), np.nan)
    sigs = np.full((n, 2, len(horizons_s)), np.nan)
    ready = np.zeros(n, dtype=bool)
    axis_ready = np.zeros((n, 2), dtype=bool)
    window_now = np.zeros(n, dtype=bool)
    modes: list[str] = [""] * n
    axis_ready_t: list[float | None] = [None, None]
    upd = np.empty(n)
    cpu = np.empty(n)
    fct = np.empty(n)
    reid = np.zeros(n, dtype=bool)
    id_model = getattr(f, "models", [f])[0]
    n_id = getattr(id_model, "n_identifications", 0)
    t0_log = float(log.t_s[0])
    clock = time.perf_counter
    cpu_clock = time.process_time
    for k in range(n):
        obs = DeckObservation(float(log.t_s[k]), float(log.roll_rad[k]), float(log.pitch_rad[k]))
        a = clock()
        ca = cpu_clock()
        f.update(obs)
        cpu[k] = cpu_clock() - ca
        b = clock()
        fc = f.forecast(obs.t_s)
        c = clock()
        upd[k] = b - a
        fct[k] = c - b
        if getattr(id_model, "n_identifications", 0) != n_id:
            n_id = id_model.n_identifications
            reid[k] = True
        preds[k, 0] = fc.roll_rad[idx]
        preds[k, 1] = fc.pitch_rad[idx]
        sr = fc.roll_sigma_rad if fc.roll_sigma_rad is not None else np.sqrt(fc.roll_var_rad2)
        sp = fc.pitch_sigma_rad if fc.pitch_sigma_rad is not None else np.sqrt(fc.pitch_var_rad2)
        sigs[k, 0] = sr[idx]
        sigs[k, 1] = sp[idx]
        window_now[k] = fc.window_now
        modes[k] = fc.landing_mode
        ready[k] = f.ready
        for i in range(2):
            axis_ready[k, i] = _axis_ready(f, i)
            if axis_ready_t[i] is None and axis_ready[k, i]:
                axis_ready_t[i] = float(log.t_s[k]) - t0_log
    series = truth if truth is not None else (log.roll_rad, log.pitch_rad)
    nrmse: dict[str, dict[float, float | None]] = {}
    if score_from_s is not None:
        use = log.t_s - t0_log >= score_from_s
    elif score == "all":
        use = log.t_s - t0_log >= 1.0
    else:
        use = ready
    cov1: dict[str, dict[float, float | None]] = {}
    cov2: dict[str, dict[float, float | None]] = {}

    def outcome(y: np.ndarray, h: float) -> np.ndarray:
        if truth is not None:
            return np.interp(log.t_s + h, log.t_s, y, right=np.nan)
        return _interp_valid(log.t_s, y, log.t_s + h)

    for i, name in enumerate(AXES):
        y = series[i]
        std = float(np.nanstd(y[np.isfinite(y)])) if np.isfinite(y).any() else math.nan
        nrmse[name], cov1[name], cov2[name] = {}, {}, {}
        for j, h in enumerate(horizons_s):
            e = preds[:, i, j] - outcome(y, h)
            m = use & np.isfinite(e)
            nrmse[name][h] = float(np.sqrt(np.mean(e[m] ** 2)) / std) if m.any() and std > 0 else None
            ok = m & np.isfinite(sigs[:, i, j])
            cov1[name][h] = float(np.mean(np.abs(e[ok]) <= sigs[ok, i, j])) if ok.any() else None
            cov2[name][h] = float(np.mean(np.abs(e[ok]) <= 2.0 * sigs[ok, i, j])) if ok.any() else None
    # landing window at the touchdown horizon: predicted (the forecast's window_now) against the outcome
    h_td = cfg.touchdown_horizon_s
    tilt_true = np.arccos(np.clip(np.cos(outcome(series[0], h_td)) * np.cos(outcome(series[1], h_td)), -1, 1))
    wm = use & np.isfinite(tilt_true)
    true_w = tilt_true < cfg.window_tilt_threshold_rad
    n_pred = int(np.sum(window_now & wm))
    n_true = int(np.sum(true_w & wm))
    n_both = int(np.sum(window_now & true_w & wm))
    window = {"threshold_deg": math.degrees(cfg.window_tilt_threshold_rad), "horizon_s": h_td,
              "precision": n_both / n_pred if n_pred else None, "recall": n_both / n_true if n_true else None,
              "predicted": n_pred, "true": n_true, "scored": int(wm.sum())}
    after = log.t_s - t0_log >= 1.0  # readiness and mode shares: every forecast after the first second
    ready_share = {a: float(np.mean(axis_ready[after, i])) if after.any() else None for i, a in enumerate(AXES)}
    mode_list = [modes[k] for k in np.flatnonzero(after)]
    mode_share = {md: mode_list.count(md) / len(mode_list) for md in sorted(set(mode_list))} if mode_list else {}
    plain = upd[~reid]
    # cost of one re-identification: mean of the updates that ran one, less a plain update
    id_us = float((upd[reid].mean() - plain.mean()) * 1e6) if reid.any() else None
    name = f.model_name
    return ReplayResult(
        model=name, horizons_s=tuple(horizons_s), nrmse=nrmse,
        ready_s={a: axis_ready_t[i] for i, a in enumerate(AXES)},
        update_us_mean=float(upd.mean() * 1e6), update_us_median=float(np.median(upd) * 1e6),
        update_us_p99=float(np.percentile(upd, 99) * 1e6), update_us_max=float(upd.max() * 1e6),
        update_us_plain=float(plain.mean() * 1e6) if len(plain) else float("nan"),
        update_cpu_us_mean=float(cpu.mean() * 1e6),
        identifications=int(reid.sum()),
        forecast_us_mean=float(fct.mean() * 1e6), identify_us_mean=id_us,
        observations=n, missing=log.missing, predictions=preds, ready_flags=ready,
        coverage_1sigma=cov1, coverage_2sigma=cov2, ready_share=ready_share, window=window,
        landing_mode_share=mode_share, sigmas=sigs, axis_ready_flags=axis_ready,
    )


def _axis_ready(f, i: int) -> bool:
    fn = getattr(f, "axis_ready", None)
    return bool(fn(i)) if callable(fn) else bool(f.ready)


def parse_horizons(text: str, horizon_s: float) -> tuple[float, ...]:
    try:
        hs = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(f"--horizons: not a comma-separated list of numbers: {text!r}") from None
    if not hs:
        raise InputError("--horizons: empty")
    for h in hs:
        if not 0 < h <= horizon_s + 1e-9:
            raise InputError(f"--horizons: {h} must be in (0, forecast.horizon_s = {horizon_s}]")
    return hs


def horizon_key(h: float) -> str:
    """JSON key of a horizon: the shortest decimal that round-trips, with at least one decimal (0.5, 1.0)."""
    return repr(float(h))


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", required=True, help="deck-motion CSV (t_s, roll_rad/pitch_rad or *_deg)")
    parser.add_argument("--horizons", default="0.25,0.5,1.0", help="forecast horizons in s (default 0.25,0.5,1.0)")
    parser.add_argument("--output", help="write per-observation forecasts to this CSV")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--config", help="config file (default: built-in defaults)")
    parser.add_argument("--model", choices=("fft_kalman", "ar", "auto", "persistence"),
                        help="override forecast.model of the config")
    parser.add_argument("--score", choices=("ready", "all"), default="ready",
                        help="score forecasts made while ready (default) or all after the first second")


def main(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config).forecast if args.config else CompanionConfig().forecast
    except ConfigError as exc:
        print(exc.report("companion predict: config"), file=sys.stderr)
        return 2
    if args.model and args.model != "persistence":
        cfg = replace(cfg, model=args.model)
    try:
        horizons = parse_horizons(args.horizons, cfg.horizon_s)
        log = read_deck_csv(args.input)
    except InputError as exc:
        print(f"companion predict: {exc}", file=sys.stderr)
        return 2
    res = replay(log, cfg, horizons, model=args.model, score=args.score)
    if args.output:
        try:
            _write_predictions(args.output, log, res)
        except OSError as exc:
            print(f"companion predict: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    if args.json:
        out = {
            "axes": {a: {"nrmse": {horizon_key(h): res.nrmse[a][h] for h in horizons},
                         "coverage_1sigma": {horizon_key(h): res.coverage_1sigma[a][h] for h in horizons},
                         "coverage_2sigma": {horizon_key(h): res.coverage_2sigma[a][h] for h in horizons},
                         "ready_s": res.ready_s[a], "ready_share": res.ready_share[a]}
                     for a in AXES},
            "window": res.window,
            "landing_mode_share": res.landing_mode_share,
            "observations": res.observations,
            "missing": res.missing,
            "model": res.model,
        }
        print(json.dumps(out))
    else:
        print(f"model {res.model}: {res.observations} observations, {res.missing} missing, "
              f"scored: {'forecasts made while ready' if args.score == 'ready' else 'all forecasts after 1 s'}")
        for a in AXES:
            rs = res.ready_s[a]
            figs = "  ".join(f"{h:g} s: {_fmt(res.nrmse[a][h])}" for h in horizons)
            cov = "  ".join(f"{h:g} s: {_fmt(res.coverage_1sigma[a][h])}/{_fmt(res.coverage_2sigma[a][h]).strip()}"
                            for h in horizons)
            share = res.ready_share[a]
            print(f"  {a:5s} nRMSE  {figs}   ready after {'never' if rs is None else f'{rs:.1f} s'}, ready "
                  f"{'n/a' if share is None else f'{share:.0%}'} of the time")
            print(f"  {a:5s} inside 1σ/2σ  {cov}")
        w = res.window
        print(f"  landing window (tilt < {w['threshold_deg']:g}° at +{w['horizon_s']:g} s): precision "
              f"{_fmt(w['precision']).strip()}, recall {_fmt(w['recall']).strip()} ({w['predicted']} predicted, "
              f"{w['true']} true of {w['scored']} scored)")
        modes_txt = ", ".join(f"{m or 'none'} {v:.0%}" for m, v in res.landing_mode_share.items())
        print(f"  landing mode: {modes_txt or 'n/a'}")
        id_txt = (f"; {res.identifications} re-identifications ≈ {res.identify_us_mean / 1e3:.1f} ms each"
                  if res.identify_us_mean is not None else "")
        print(f"  cost: update {res.update_us_mean:.0f} µs mean incl. re-identification ({res.update_us_plain:.0f} µs "
              f"without; median {res.update_us_median:.0f} µs, p99 {res.update_us_p99 / 1e3:.2f} ms, max "
              f"{res.update_us_max / 1e3:.1f} ms; CPU {res.update_cpu_us_mean:.0f} µs){id_txt}; "
              f"forecast {res.forecast_us_mean:.0f} µs mean")
    return 0


def _fmt(x: float | None) -> str:
    return "  n/a" if x is None else f"{x:.3f}"


def _write_predictions(path: str, log: DeckLog, res: ReplayResult) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        cols = ["t_s", "ready"] + [f"{a}_rad_at_{h:g}s" for a in AXES for h in res.horizons_s]
        fh.write(",".join(cols) + "\n")
        for k in range(len(log.t_s)):
            vals = [f"{log.t_s[k]:.6f}", "1" if res.ready_flags[k] else "0"]
            vals += [f"{res.predictions[k, i, j]:.6f}" for i in range(2) for j in range(len(res.horizons_s))]
            fh.write(",".join(vals) + "\n")
