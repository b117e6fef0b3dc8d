"""Measured forecast quality and the landing mode it supports (issue 14).

Online and causal, per forecaster (the one whose forecasts are published): every ``quality_interval_s`` the
published forecast's mean and model variance at ``t + h`` are recorded for each quality horizon h
(``quality_horizons_s`` and ``touchdown_horizon_s``); when the observations around ``t + h`` arrive (both axes
valid, linear interpolation between the two around the target, no score across gaps > 0.5 s) each record is
scored.  Over the last ``quality_window_s``, per axis and horizon:

- **nRMSE** = RMS error / standard deviation of the axis' observations (the forecaster's ``signal_std``);
- **calibration**: s_h² = mean of e² / σ_model² — the factor by which the model's own variance under- or
  overstates the measured squared error.  The published 1σ is σ_cal(τ) = s(τ)·σ_model(τ), s(τ) interpolated
  linearly between the horizons (held before the first and after the last); until ``quality_min_scored_s`` of
  scores exist, s = 1 (the model's own variance);
- **coverage**: the share of outcomes within the 1σ and 2σ band *published at the time the forecast was made*
  (so the figure is out-of-sample: the calibration that produced the band had not seen the outcome).  A
  calibrated Gaussian forecast gives 0.68 / 0.95.

**Trusted horizon**: the largest quality horizon h such that, on both axes, at h and at every shorter quality
horizon, the nRMSE over the last ``trust_window_s`` (a shorter window, so that trust follows a change of sea or
of model within seconds, as readiness does) is ≤ ``trust_nrmse``, with at least half that window's worth of
scores (0 if none).

**Landing window** (touchdown ``touchdown_horizon_s`` ahead, tilt threshold θ = ``window_tilt_threshold_rad``):
the forecast *predicts a window* at t when the upper bound of the tilt at t + h_td,
arccos(cos(|r̂| + kσ_r) · cos(|p̂| + kσ_p)) with k = ``window_sigma_k`` (a box bound: tilt grows with |roll|
and |pitch|), is below θ; a *true window* is an outcome with tilt below θ.  Precision = share of predicted
windows that were true; recall = share of true windows that were predicted.

**Landing mode** (:meth:`ForecastQuality.mode`), from those figures:

1. ``forecast`` — trusted horizon ≥ touchdown horizon: the forecast can be used over the whole descent
   (MPC-NE's J2 at full weight);
2. ``window`` — otherwise, if the window precision is ≥ ``window_min_precision`` over at least
   ``window_min_predicted_s`` worth of predicted windows: land only through a window the forecast predicts
   (``window_now``), the forecast's tilt beyond its trusted horizon not relied on except through that bound;
3. otherwise ``landing_fallback``: ``tilt_agnostic`` (land within the mission's envelope ignoring the tilt
   forecast, J2 off) or ``abort`` (no landing on this sea), each with a reason naming the figures.

How the mission and MPC-NE use it (docs/landing-modes.md; ``landing_mode`` "" = a producer without these
figures, or fewer than ``quality_min_scored_s`` scored: readiness alone, as before).  The core passes the mode
through :class:`LandingModeLatch` (``landing_mode_dwell_s``); a ready forecast keeps the paper's J2 landing in
every mode, and the mode adds:

- ``forecast`` — LAND at once, J2 with the forecast over the steps k·step_s ≤ ``trusted_horizon_s``
  (:class:`companion.pipeline.mpc.DeckTilt` ``trusted_horizon_s``); not ready, after
  ``mission.j2_window_fallback_after_s`` without a landing, as ``window`` (a ready forecast keeps J2 on);
- ``window`` — hover at ``mission.window_hold_height_m`` until ``window_now`` (the bound with ``window_sigma_k``
  calibrated σ below the threshold at every step within ``window_halfwidth_s`` of ``touchdown_horizon_s``, and
  the measured ``window_precision`` ≥ ``window_min_precision``), then commit to the descent with J2's tilt
  weight off (the timing came from the window);
- ``tilt_agnostic`` — a descent with J2's tilt weight off, only within the mission's envelope (measured deck
  tilt);
- ``abort`` — ABORT and hand back with ``landing_mode_reason`` in the event text.

``*_sigma_rad`` is there for a cost on the expected tilt, E[b²] = b̂² + σ², if wanted.

Units: rad, rad², s.  Pure numpy.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from companion.schema.forecast import ForecastConfig

MAX_GAP_S = 0.5
MIN_VAR_RAD2 = 1e-14
MODES = ("forecast", "window", "tilt_agnostic", "abort")


def tilt_upper_rad(roll_rad, pitch_rad, roll_sigma_rad, pitch_sigma_rad, k: float):
    """Upper bound of the tilt arccos(cos b4 · cos b5) when |b4| ≤ |r̂| + kσ_r and |b5| ≤ |p̂| + kσ_p (the tilt
    is increasing in |roll| and |pitch| below π/2).  Arrays or floats (then a float), rad."""
    if np.ndim(roll_rad) == 0 and np.ndim(pitch_rad) == 0:
        r = min(abs(float(roll_rad)) + k * float(roll_sigma_rad), 0.5 * math.pi)
        p = min(abs(float(pitch_rad)) + k * float(pitch_sigma_rad), 0.5 * math.pi)
        return math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p))))
    r = np.minimum(np.abs(roll_rad) + k * np.asarray(roll_sigma_rad), 0.5 * np.pi)
    p = np.minimum(np.abs(pitch_rad) + k * np.asarray(pitch_sigma_rad), 0.5 * np.pi)
    c = np.cos(r) * np.cos(p)
    return np.arccos(np.minimum(np.maximum(c, -1.0), 1.0))  # = np.clip(c, -1, 1), without its dispatch


class ForecastQuality:
    """Online quality figures of one published forecast (see the module docstring)."""

    def __init__(self, cfg: ForecastConfig):
        self.cfg = cfg
        hs = sorted(set(float(h) for h in cfg.quality_horizons_s) | {float(cfg.touchdown_horizon_s)})
        self.horizons_s = np.array(hs)
        self.i_td = hs.index(float(cfg.touchdown_horizon_s))
        nh = len(hs)
        # pending records per horizon: (target t, mean r, p, model var r, p, published σ r, p, window predicted)
        self.pending: list[deque] = [deque() for _ in range(nh)]
        # resolved records per horizon: (target t, stats vector); running sums of the stats vectors
        # stats: [n, e²_r, e²_p, z²_r, z²_p, in1σ_r, in1σ_p, in2σ_r, in2σ_p, pred, true, pred&true]
        self.done: list[deque] = [deque() for _ in range(nh)]
        self.sums = [[0.0] * 12 for _ in range(nh)]
        # the same over the last trust_window_s (the first three: n, e²_r, e²_p)
        self.done_fast: list[deque] = [deque() for _ in range(nh)]
        self.sums_fast = [[0.0] * 3 for _ in range(nh)]
        self.prev_t = math.nan
        self.prev_y = (math.nan, math.nan)
        self.next_push_t = -math.inf
        self.horizons_list = [float(h) for h in hs]
        self._scale = [[1.0] * nh for _ in range(2)]
        self._scale_arr = np.ones((2, nh))
        self._scale_dirty = False
        self._min_n = max(1, int(math.ceil(cfg.quality_min_scored_s / cfg.quality_interval_s)))
        self.min_scored_count = self._min_n  # scored records (one per quality_interval_s) before the figures count
        self._min_n_fast = max(1, int(math.ceil(0.5 * cfg.trust_window_s / cfg.quality_interval_s)))
        self._cache_key: tuple | None = None
        self._cache: dict | None = None
        self.n_resolved = 0
        self._version = 0  # bumped whenever the scored records change

    # -- recording and scoring -------------------------------------------------------------------------------
    # (plain floats and lists: a dozen numbers per record, where numpy's per-call overhead would dominate)
    def observe(self, t_s: float, ys: tuple[float, float]) -> None:
        """A new observation (NaN = missing): resolve every record whose target it reaches; trim the window."""
        y0, y1 = ys
        if not (math.isfinite(y0) and math.isfinite(y1)):
            return
        pt = self.prev_t
        p0, p1 = self.prev_y
        changed = False
        thr = self.cfg.window_tilt_threshold_rad
        for j, pend in enumerate(self.pending):
            while pend and pend[0][0] <= t_s:
                target, m0, m1, v0, v1, s0, s1, pred = pend.popleft()
                if not (target >= pt and t_s - pt <= MAX_GAP_S):
                    continue
                frac = (target - pt) / (t_s - pt) if t_s > pt else 1.0
                r = p0 + (y0 - p0) * frac
                q = p1 + (y1 - p1) * frac
                e0, e1 = m0 - r, m1 - q
                true_w = math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(q)))) < thr
                v = (1.0, e0 * e0, e1 * e1, e0 * e0 / v0, e1 * e1 / v1, float(abs(e0) <= s0),
                     float(abs(e1) <= s1), float(abs(e0) <= 2 * s0), float(abs(e1) <= 2 * s1), float(pred),
                     float(true_w), float(pred and true_w))
                self.done[j].append((target, v))
                self.done_fast[j].append((target, v))
                sm = self.sums[j]
                for k in range(12):
                    sm[k] += v[k]
                sf = self.sums_fast[j]
                for k in range(3):
                    sf[k] += v[k]
                self.n_resolved += 1
                changed = True
        lim = t_s - self.cfg.quality_window_s
        for j, done in enumerate(self.done):
            sm = self.sums[j]
            while done and done[0][0] < lim:
                v = done.popleft()[1]
                for k in range(12):
                    sm[k] -= v[k]
                changed = True
                if not done:
                    sm[:] = [0.0] * 12
        lim = t_s - self.cfg.trust_window_s
        for j, done in enumerate(self.done_fast):
            sf = self.sums_fast[j]
            while done and done[0][0] < lim:
                v = done.popleft()[1]
                for k in range(3):
                    sf[k] -= v[k]
                changed = True
                if not done:
                    sf[:] = [0.0] * 3
        if changed:
            self._version += 1
            self._scale_dirty = True
        self.prev_t, self.prev_y = t_s, (y0, y1)

    def push(self, t_s: float, means: np.ndarray, variances: np.ndarray) -> None:
        """Record the published forecast made at ``t_s``: ``means``/``variances`` (2, len(horizons_s)) at
        ``t_s + horizons_s`` (the model's own variance)."""
        self.next_push_t = t_s + self.cfg.quality_interval_s
        sc = self.scale()
        m = np.asarray(means, dtype=float).tolist()
        var = [[max(x, MIN_VAR_RAD2) for x in row] for row in np.asarray(variances, dtype=float).tolist()]
        sig = [[math.sqrt(x) * s for x, s in zip(var[i], sc[i])] for i in range(2)]
        j = self.i_td
        pred = tilt_upper_rad(m[0][j], m[1][j], sig[0][j], sig[1][j], self.cfg.window_sigma_k) < \
            self.cfg.window_tilt_threshold_rad
        for i, h in enumerate(self.horizons_list):
            self.pending[i].append((t_s + h, m[0][i], m[1][i], var[0][i], var[1][i], sig[0][i], sig[1][i], pred))

    def scale(self) -> list[list[float]]:
        """Calibration factor s_h per axis and horizon (1 until ``quality_min_scored_s`` of scores exist)."""
        if self._scale_dirty:
            for j in range(len(self.horizons_list)):
                sm = self.sums[j]
                ok = sm[0] >= self._min_n
                for i in range(2):
                    self._scale[i][j] = math.sqrt(max(sm[3 + i] / sm[0], 1e-6)) if ok else 1.0
            self._scale_dirty = False
            self._scale_arr = np.array(self._scale)
        return self._scale

    # -- what the forecast publishes ---------------------------------------------------------------------------
    def sigma(self, axis: int, tau_s: np.ndarray, var_rad2: np.ndarray) -> np.ndarray:
        """Calibrated 1σ (rad) at lead times ``tau_s`` given the model's variance there (see the module doc)."""
        self.scale()
        s = np.interp(tau_s, self.horizons_s, self._scale_arr[axis])
        return s * np.sqrt(np.maximum(var_rad2, 0.0))

    def figures(self, signal_std: np.ndarray) -> dict:
        """Per horizon and axis: nRMSE, coverage of the published 1σ/2σ band, calibration scale, scored count;
        window precision/recall; trusted horizon (module docstring).  None where nothing was scored."""
        key = (self._version, np.asarray(signal_std, dtype=float).tobytes())
        if key == self._cache_key and self._cache is not None:
            return self._cache
        axes = {}
        trusted = [0.0, 0.0]
        for i, name in enumerate(("roll", "pitch")):
            ax = {"nrmse": {}, "nrmse_recent": {}, "coverage_1sigma": {}, "coverage_2sigma": {}, "sigma_scale": {},
                  "scored": {}}
            ok = True
            for j, h in enumerate(self.horizons_s):
                sm = self.sums[j]
                n = sm[0]
                std = float(signal_std[i])
                # (running sums: max(·, 0) against the rounding of the subtractions)
                nr = math.sqrt(max(sm[1 + i], 0.0) / n) / std if n > 0 and std > 0 else None
                ax["nrmse"][float(h)] = nr
                ax["coverage_1sigma"][float(h)] = sm[5 + i] / n if n > 0 else None
                ax["coverage_2sigma"][float(h)] = sm[7 + i] / n if n > 0 else None
                ax["sigma_scale"][float(h)] = float(self.scale()[i][j])
                ax["scored"][float(h)] = int(n)
                nf = self.sums_fast[j][0]
                nr_fast = (math.sqrt(max(self.sums_fast[j][1 + i], 0.0) / nf) / std
                           if nf > 0 and std > 0 else None)
                ax["nrmse_recent"][float(h)] = nr_fast
                ok = ok and nf >= self._min_n_fast and nr_fast is not None and nr_fast <= self.cfg.trust_nrmse
                if ok:
                    trusted[i] = float(h)
            ax["trusted_horizon_s"] = trusted[i]
            axes[name] = ax
        w = self.sums[self.i_td]
        n_pred, n_true, n_both = w[9], w[10], w[11]
        out = {
            "axes": axes,
            "trusted_horizon_s": min(trusted),
            "window": {
                "threshold_rad": self.cfg.window_tilt_threshold_rad,
                "horizon_s": float(self.horizons_s[self.i_td]),
                "precision": n_both / n_pred if n_pred > 0 else None,
                "recall": n_both / n_true if n_true > 0 else None,
                "predicted": int(n_pred),
                "true": int(n_true),
                "scored": int(w[0]),
            },
        }
        self._cache_key, self._cache = key, out
        return out

    def mode(self, signal_std: np.ndarray) -> tuple[str, str]:
        """The landing mode these figures support and why (see the module docstring)."""
        fig = self.figures(signal_std)
        if "mode" in fig:
            return fig["mode"]
        fig["mode"] = self._mode(fig)
        return fig["mode"]

    def _mode(self, fig: dict) -> tuple[str, str]:
        cfg = self.cfg
        th = fig["trusted_horizon_s"]
        h_td = float(self.horizons_s[self.i_td])
        if th >= h_td:
            return "forecast", f"forecast trusted to {th:g} s >= touchdown horizon {h_td:g} s"
        w = fig["window"]
        need = max(1, int(math.ceil(cfg.window_min_predicted_s / cfg.quality_interval_s)))
        prec = w["precision"]
        if prec is not None and w["predicted"] >= need and prec >= cfg.window_min_precision:
            return "window", (f"forecast trusted to {th:g} s < {h_td:g} s, but its predicted windows were right "
                              f"{prec:.2f} >= {cfg.window_min_precision:g} ({w['predicted']} predicted)")
        why = (f"forecast trusted to {th:g} s < touchdown horizon {h_td:g} s, and window precision "
               + ("n/a" if prec is None else f"{prec:.2f}") + f" over {w['predicted']} predicted windows "
               f"(need >= {cfg.window_min_precision:g} over >= {need})")
        return cfg.landing_fallback, why


class LandingModeLatch:
    """Hysteresis on the landing mode, so that it does not chatter when the figures sit near a threshold.

    :meth:`update` takes, at each time ``t_s`` (s), the mode the figures support now (``""`` = not measured
    yet) and its reason, and returns the mode to act on: the first measured mode is adopted at once; after that
    a different mode is adopted only once it has been proposed without interruption for ``dwell_s``
    (``landing_mode_dwell_s``); "" (no measured forecast, e.g. a stale one) resets the latch.  While a change
    is pending the held mode keeps its last reason.
    """

    def __init__(self, dwell_s: float):
        self.dwell_s = float(dwell_s)
        self.mode = ""
        self.reason = ""
        self._candidate = ""
        self._since_s = math.nan

    def update(self, t_s: float, mode: str, reason: str) -> tuple[str, str]:
        if mode not in MODES:
            self.mode, self.reason, self._candidate = "", reason, ""
        elif not self.mode or mode == self.mode:
            self.mode, self.reason, self._candidate = mode, reason, ""
        else:
            if mode != self._candidate:
                self._candidate, self._since_s = mode, t_s
            if t_s - self._since_s >= self.dwell_s:
                self.mode, self.reason, self._candidate = mode, reason, ""
        return self.mode, self.reason


class ForecastTrackGuard:
    """Does the forecast in use still follow the deck?  A fault detector for J2 (issue 15, paper-harsh seed
    182: a forecast re-identified on 6 s of data passed its held-back check, J2 dived into a predicted tilt of
    0.03 rad while the deck's measured tilt rose from 0.18 to 0.33 rad, and the first online score arrived,
    one ``ready_horizon_s`` later, below the committed height).

    The core :meth:`offer`\\ s every forecast it uses (grid ``t0_s + k·step_s``, deck roll b4 / pitch b5 in rad,
    paper eq. 12) and hands every new deck observation to :meth:`observe`.  An observation (b4, b5) at
    ``t_obs`` is compared with the newest forecast issued at least ``lag_s`` before it (and at most
    ``lag_s`` + ``MAX_EXTRA_LAG_S``), read at ``t_obs`` by linear interpolation:

        e = max(|b̂4(t_obs) − b4|, |b̂5(t_obs) − b5|)   (rad)

    e > ``tolerance_rad`` trips the guard ("off track"); it clears once every check for ``recover_s`` has been
    within the tolerance.  ``tolerance_rad`` ≤ 0 disables it.  ``trips`` counts the times it tripped (the flight's
    summary and the campaign's ``runs.csv`` carry it).  Pure: times come in as arguments.
    """

    MAX_EXTRA_LAG_S = 0.25

    def __init__(self, lag_s: float, tolerance_rad: float, recover_s: float):
        self.lag_s = float(lag_s)
        self.tolerance_rad = float(tolerance_rad)
        self.recover_s = float(recover_s)
        self._issued: deque = deque()  # (t0_s, step_s, roll (n,), pitch (n,)), oldest first
        self.tripped = False
        self.trips = 0
        self.last_error_rad = math.nan
        self.last_check_t_s = math.nan
        self.trip_detail = ""
        self._ok_since_s = math.nan

    @property
    def enabled(self) -> bool:
        return self.tolerance_rad > 0 and self.lag_s > 0

    def offer(self, t0_s: float, step_s: float, roll_rad: np.ndarray, pitch_rad: np.ndarray) -> None:
        """A forecast the core uses (a repeat of the newest one's ``t0_s`` is ignored)."""
        if not self.enabled or not (step_s > 0) or (self._issued and t0_s <= self._issued[-1][0]):
            return
        self._issued.append((float(t0_s), float(step_s), roll_rad, pitch_rad))
        keep_from = t0_s - self.lag_s - 2.0 * self.MAX_EXTRA_LAG_S
        while len(self._issued) > 1 and self._issued[0][0] < keep_from:
            self._issued.popleft()

    def observe(self, t_obs_s: float, roll_rad: float, pitch_rad: float) -> str | None:
        """Check one deck observation; returns an event text when the guard trips or clears, else None."""
        if not self.enabled:
            return None
        latest = t_obs_s - self.lag_s
        chosen = None
        for item in self._issued:  # oldest first: keep the newest one issued at least lag_s before
            if item[0] <= latest + 1e-9:
                chosen = item
            else:
                break
        if chosen is None or chosen[0] < latest - self.MAX_EXTRA_LAG_S:
            return None  # no forecast issued at the right lead time (start, or a gap): nothing to compare
        t0, step, roll, pitch = chosen
        x = (t_obs_s - t0) / step
        k = int(x)
        if k >= len(roll) - 1:
            return None
        f = x - k  # linear interpolation between grid steps k and k + 1
        r_hat = float(roll[k] + f * (roll[k + 1] - roll[k]))
        p_hat = float(pitch[k] + f * (pitch[k + 1] - pitch[k]))
        err = max(abs(r_hat - roll_rad), abs(p_hat - pitch_rad))
        if not math.isfinite(err):
            return None
        self.last_error_rad, self.last_check_t_s = err, t_obs_s
        if err > self.tolerance_rad:
            self._ok_since_s = math.nan
            if not self.tripped:
                self.tripped = True
                self.trips += 1
                self.trip_detail = (f"deck roll/pitch {roll_rad:+.3f}/{pitch_rad:+.3f} rad measured, "
                                    f"{r_hat:+.3f}/{p_hat:+.3f} forecast {t_obs_s - t0:.2f} s before "
                                    f"(error {err:.3f} > {self.tolerance_rad:g} rad)")
                return f"forecast off track: {self.trip_detail}: J2 suspended"
            return None
        if math.isnan(self._ok_since_s):
            self._ok_since_s = t_obs_s
        if self.tripped and t_obs_s - self._ok_since_s >= self.recover_s:
            self.tripped = False
            return (f"forecast back on track (errors within {self.tolerance_rad:g} rad for "
                    f"{self.recover_s:g} s)")
        return None
