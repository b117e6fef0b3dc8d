"""Deck-tilt forecaster: the interface every model implements, the readiness criterion, and the factory.

Interface (INTERFACES.md)::

    f = make_forecaster(cfg)            # cfg: companion.schema.forecast.ForecastConfig
    f.update(obs)                       # DeckObservation, causal, one at a time; NaN roll/pitch = missing
    f.forecast(t_s) -> DeckForecast     # grid t_s + k·step_s, k = 0..n−1, n = round(horizon_s/step_s) + 1
    f.ready, f.ready_since_s, f.model_name

Models (``cfg.model``):

- ``fft_kalman`` (:class:`FftKalmanForecaster`) — the paper's §III-A: mode identification over a growing,
  sliding window (:mod:`companion.pipeline.modes`) re-run every ``fft_interval_s`` (``warmup_interval_s``
  during warm-up), feeding one Kalman observer per axis (:mod:`companion.pipeline.observer`).
- ``ar`` (:class:`companion.pipeline.ar_forecast.ArForecaster`) — sliding-window AR(p), the baseline.
- ``auto`` (:class:`AutoForecaster`) — runs both and, per axis, forecasts with the one whose measured error
  over the last ``auto_window_s`` is lower (with hysteresis).
- ``persistence`` (:class:`companion.pipeline.ar_forecast.PersistenceForecaster`, not selectable by config:
  a benchmark reference) — the last observation held.

Readiness criterion (the paper's "FFT accuracy" made measurable), per axis; the forecaster is ready when both
roll and pitch are.  It rests on measured forecast errors on samples the forecast had not seen:

1. **Held-back check** (FFT-Kalman, at every identification): the modes are identified on the window without
   its last ``ready_holdback_s`` (1 s), that model forecasts the held-back observations, and the nRMSE of the
   ones ``ready_horizon_s``/2 … ``ready_holdback_s`` ahead (outliers beyond 4 robust σ left out) must be
   ≤ ``ready_nrmse`` (0.15); an identification due while that second is not observed (a gap: the tag out of
   view) waits until it is, rather than scoring nothing.  The observer gets these validated frequencies
   (during warm-up, if they failed the check, re-fitted on the whole window starting from them).
2. **Online scores** (every model): every ``score_interval_s`` the forecaster records its own forecast
   ``ready_horizon_s`` ahead; when the observations around that instant arrive, it is scored against them
   (linear interpolation between the two valid observations around the target; not scored across gaps
   > 0.5 s; observations the model rejected as outliers are not used).  Per axis, nRMSE = RMS error /
   standard deviation of the axis' observations over the last ``window_s``.  nRMSE over the last
   ``ready_fast_window_s`` (1 s) and over the last ``ready_window_s`` (4 s) must both be ≤ ``ready_nrmse``.
   The observations carry measurement noise, which no forecast can predict: half the measured noise
   variance (:func:`companion.pipeline.modes.noise_variance` of the latest samples — the part certainly in
   the score) is taken out of the mean squared errors, here and in the held-back check, and the standard
   deviation that normalises them is that of the signal without the noise, √(var − noise var); an axis
   whose variance is more than 90 % noise is never ready.
   Models without a held-back check (AR, persistence) need at least ``ready_min_scored_s`` worth of scores
   (×0.8 for dropped frames) before they can be ready; the FFT-Kalman model may be ready on its held-back
   check alone until its first online scores arrive (one ``ready_horizon_s`` later), and its online scores
   are cleared when the mode set changes (they were earned by another model).

Hysteresis: once an axis is ready, its limits widen to ``ready_exit_ratio`` × ``ready_nrmse`` (so that
readiness does not flap on noise around the limit).  The fast window withdraws readiness within about a second
when the sea changes or the model breaks; pure noise is never ready (its best forecast has nRMSE ≈ 1).  ``ready_since_s`` is the time of the observation at which it
last became ready (None while not ready).

Measured quality and the landing mode (:mod:`companion.pipeline.forecast_quality`): every forecaster that
publishes forecasts (auto, not the models inside it) scores what it published at the quality horizons and adds
to each :class:`DeckForecast` the calibrated 1σ per step, the trusted horizon, the landing mode
(``forecast`` / ``window`` / the configured fallback) with its reason, ``window_now`` and the measured window
precision/recall.  ``ready`` keeps the criterion above.

Pure: no clock reads, no I/O; times come from the observations.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import replace
from typing import Protocol, runtime_checkable

import numpy as np

from companion.messages import DeckForecast, DeckObservation
from companion.pipeline.forecast_quality import ForecastQuality, tilt_upper_rad
from companion.pipeline.modes import identify_modes, median, noise_variance, refit_modes
from companion.pipeline.observer import DeckObserver
from companion.schema.forecast import ForecastConfig

AXES = ("roll", "pitch")
MAX_SCORE_GAP_S = 0.5
# warm-up search effort: candidates tried per growth step, and how often a warm-up identification starts cold
WARM_SPLIT = 1  # mode splits tried per growth step
WARM_RESID = 1  # residual-spectrum peaks tried per growth step
COLD_EVERY = 2  # the cold start (FFT peaks alone) at every COLD_EVERY-th warm-up identification of an axis
BG_MEMORY_S = 60.0  # memory of the share of time FFT-Kalman was ready (auto's background pace)
BG_READY_SHARE = 0.25  # ... below which an unready axis that measures worse than AR(p) goes on the background pace
PROBE_EVERY = 2  # see FftKalmanForecaster._identify (suspended axes)
HELD_MIN_SAMPLES = 5  # an identification waits until the held-back span holds this many valid samples
HELD_MAX_LEAD = 0.4  # ... starting within this fraction of the span from its beginning
HELD_RETRY_S = 0.25  # ... and is retried this often until it does
AR_BG_REFIT_FACTOR = 5.0  # AR(p) refits this much less often while FFT-Kalman is ready and chosen for the axis
AR_BG_SCORE_EVERY = 2  # ... and scores at every 2nd score interval while it is the spare on both axes
STD_REFRESH_S = 1.0  # signal and noise statistics of the readiness criterion refreshed this often
NOISE_SAMPLES = 300  # the latest samples the measurement-noise estimate for the readiness scores uses


@runtime_checkable
class DeckForecaster(Protocol):
    """What the MPC, the dry-run and the daemon call (INTERFACES.md)."""

    def update(self, obs: DeckObservation) -> None: ...

    def forecast(self, t_s: float) -> DeckForecast: ...

    @property
    def ready(self) -> bool: ...

    @property
    def ready_since_s(self) -> float | None: ...

    @property
    def model_name(self) -> str: ...


# ------------------------------------------------------------------------------------------------------------
# sample buffer and error tracking


class SampleBuffer:
    """Growing ring of (t_s, roll, pitch) samples; keeps at least the last ``keep_s`` seconds."""

    def __init__(self, keep_s: float, capacity: int = 4096):
        self.keep_s = keep_s
        self.t = np.empty(capacity)
        self.v = np.empty((2, capacity))
        self.start = 0
        self.end = 0

    def append(self, t_s: float, roll: float, pitch: float) -> None:
        if self.end == len(self.t):
            # drop what is older than keep_s, then compact or grow
            lo = int(np.searchsorted(self.t[self.start:self.end], t_s - self.keep_s)) + self.start
            lo = min(lo, self.end)
            n = self.end - lo
            if n > len(self.t) // 2:
                cap = 2 * len(self.t)
                t = np.empty(cap)
                v = np.empty((2, cap))
            else:
                t, v = self.t, self.v
            t[:n] = self.t[lo:self.end]
            v[:, :n] = self.v[:, lo:self.end]
            self.t, self.v, self.start, self.end = t, v, 0, n
        self.t[self.end] = t_s
        self.v[0, self.end] = roll
        self.v[1, self.end] = pitch
        self.end += 1

    def window(self, t_from_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Views (t, values[2, n]) of the samples with t ≥ t_from_s."""
        lo = int(np.searchsorted(self.t[self.start:self.end], t_from_s)) + self.start
        return self.t[lo:self.end], self.v[:, lo:self.end]

    @property
    def first_t(self) -> float:
        return float(self.t[self.start]) if self.end > self.start else math.nan

    def __len__(self) -> int:
        return self.end - self.start


class _WindowMean:
    """Running mean of values stamped with times over the last ``window_s``."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self.items: deque[tuple[float, float]] = deque()
        self.total = 0.0

    def add(self, t_s: float, value: float) -> None:
        self.items.append((t_s, value))
        self.total += value

    def trim(self, now_s: float) -> None:
        lim = now_s - self.window_s
        while self.items and self.items[0][0] < lim:
            self.total -= self.items.popleft()[1]
        if not self.items:
            self.total = 0.0

    @property
    def count(self) -> int:
        return len(self.items)

    def mean(self) -> float:
        return self.total / len(self.items) if self.items else math.inf


class ErrorTracker:
    """Scores forecasts of one axis made ``horizon_s`` ahead against the observations that later arrive.

    ``windows`` are running means of squared errors over different spans (readiness: slow and fast; the last
    one: the auto-selection window).  :meth:`reset` starts a new *epoch*: the readiness windows are cleared
    and forecasts made before it no longer count for them, but every forecast keeps counting for the last
    window (auto compares the forecasts actually published).
    """

    def __init__(self, windows_s: tuple[float, ...]):
        self.pending: deque[tuple[float, float, int]] = deque()
        self.windows = [_WindowMean(w) for w in windows_s]
        self.prev_t = math.nan
        self.prev_y = math.nan
        self.epoch = 0

    def push(self, target_t_s: float, prediction: float) -> None:
        self.pending.append((target_t_s, prediction, self.epoch))

    def observe(self, t_s: float, y: float) -> None:
        """A valid observation: resolve every pending forecast whose target time it reaches."""
        pt, py = self.prev_t, self.prev_y
        while self.pending and self.pending[0][0] <= t_s:
            target, pred, epoch = self.pending.popleft()
            if target >= pt and t_s - pt <= MAX_SCORE_GAP_S:
                truth = py + (y - py) * ((target - pt) / (t_s - pt)) if t_s > pt else y
                e2 = (pred - truth) ** 2
                ws = self.windows if epoch == self.epoch else self.windows[-1:]
                for w in ws:
                    w.add(target, e2)
        self.prev_t, self.prev_y = t_s, y

    def trim(self, now_s: float) -> None:
        for w in self.windows:
            w.trim(now_s)

    def reset(self) -> None:
        self.epoch += 1
        for w in self.windows[:-1]:
            w.items.clear()
            w.total = 0.0

    def clear(self) -> None:
        """Forget everything: pending forecasts and every window (a model that stops forecasting the axis)."""
        self.reset()
        self.pending.clear()
        self.windows[-1].items.clear()
        self.windows[-1].total = 0.0

    def span_s(self, now_s: float) -> float:
        """How far back the last window's scores reach (0 without any)."""
        items = self.windows[-1].items
        return now_s - items[0][0] if items else 0.0


# ------------------------------------------------------------------------------------------------------------
# base class: buffer, scoring, readiness, forecast grid


class _ForecasterBase(ABC):
    """Shared machinery: sample buffer, held-back scoring of the model's own forecasts, readiness."""

    name = "base"

    def __init__(self, cfg: ForecastConfig):
        self.cfg = cfg
        self.n_steps = int(round(cfg.horizon_s / cfg.step_s)) + 1
        self._tau_grid = cfg.step_s * np.arange(self.n_steps)
        self.buffer = SampleBuffer(max(cfg.window_s, cfg.ar_window_s) + 1.0)
        wins = (cfg.ready_window_s, cfg.ready_fast_window_s, cfg.auto_window_s)
        self.trackers = [ErrorTracker(wins) for _ in AXES]
        self.t_last: float | None = None
        self.t_first: float | None = None
        self._next_score_t = -math.inf
        self.score_every = 1  # scores at every score_every-th score_interval_s (auto: AR(p) as the spare)
        self._next_std_t = -math.inf
        self.signal_std = np.full(2, math.nan)
        self.noise_var = [0.0, 0.0]
        self._std_t = math.nan  # time of the last _refresh_std
        # a model fed the same observations (auto's FFT-Kalman, updated first) whose statistics are reused
        self._stats_source: _ForecasterBase | None = None
        self._axis_ready = [False, False]
        self._ready = False
        self._ready_since: float | None = None
        self._unready_since: float | None = None
        self._min_scored = max(1, int(math.ceil(0.8 * cfg.ready_min_scored_s / cfg.score_interval_s)))
        self.n_updates = 0
        self.n_missing = 0
        # measured quality of the published forecast (None for a model inside auto: auto measures its own)
        self.quality: ForecastQuality | None = ForecastQuality(cfg)

    # -- to be provided by the models ----------------------------------------------------------------------
    @abstractmethod
    def _update_model(self, t_s: float, ys: tuple[float, float]) -> list[bool]:
        """Feed one observation (time, (roll, pitch); NaN = missing) to the model; per axis, whether the value
        was used (False for missing values and for outliers the model rejected: those are not scored)."""

    @abstractmethod
    def _predict_axis(self, axis: int, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of axis ``axis`` at absolute times ``t_s`` (≥ the last observation)."""

    def _model_usable(self, axis: int) -> bool:
        return True

    def _extra_ready(self, axis: int) -> bool:
        """A model-specific extra readiness condition (FFT-Kalman: the held-back check)."""
        return True

    def _predict_point(self, axis: int, t_s: float) -> float:
        """Forecast mean of one axis at one time (used for scoring; models may do it faster)."""
        return float(self._predict_axis(axis, np.array([t_s]))[0][0])

    def _predict_few(self, axis: int, t_s: np.ndarray):
        """Mean and variance of one axis at a few times (the quality records; models may do it faster)."""
        return self._predict_axis(axis, t_s)

    def _predict_points(self, t_s: float) -> list[float]:
        """Forecast means of both axes at one time."""
        return [self._predict_point(i, t_s) for i in range(2)]

    # -- interface --------------------------------------------------------------------------------------------
    @property
    def model_name(self) -> str:
        return self.name

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def ready_since_s(self) -> float | None:
        return self._ready_since

    def axis_ready(self, axis: int) -> bool:
        return self._axis_ready[axis]

    def recent_mse(self, axis: int) -> float:
        """Mean squared error of the scored forecasts over the last ``auto_window_s`` (inf if none)."""
        return self.trackers[axis].windows[2].mean()

    def update(self, obs: DeckObservation) -> None:
        t = float(obs.t_s)
        if not math.isfinite(t) or (self.t_last is not None and t < self.t_last):
            return  # out-of-order or invalid time: ignored (the replay tool rejects such input earlier)
        ys = (float(obs.roll_rad), float(obs.pitch_rad))
        if self.t_first is None:
            self.t_first = t
        self.n_updates += 1
        if not (math.isfinite(ys[0]) and math.isfinite(ys[1])):
            self.n_missing += 1
        if self._stats_source is None:  # a model whose statistics come from another keeps no buffer of its own
            self.buffer.append(t, ys[0], ys[1])
        accepted = self._update_model(t, ys)
        self.t_last = t
        for i, y in enumerate(ys):
            if accepted[i]:
                tr = self.trackers[i]
                if tr.pending and tr.pending[0][0] <= t:
                    tr.observe(t, y)
                else:  # nothing to resolve (the usual case): what observe would do
                    tr.prev_t, tr.prev_y = t, y
        if t >= self._next_std_t:
            self._refresh_std(t)
        if t >= self._next_score_t:
            self._next_score_t = t + self.cfg.score_interval_s * self.score_every
            self._score_and_check(t)
        if self.quality is not None:
            _quality_step(self.quality, t, tuple(y if a else math.nan for y, a in zip(ys, accepted)),
                          self._predict_few)

    def forecast(self, t_s: float) -> DeckForecast:
        times = t_s + self._tau_grid
        means, vars_ = [], []
        for i in range(2):
            m, v = self._predict_axis(i, times)
            means.append(m)
            vars_.append(v)
        extra = {} if self.quality is None else _quality_kwargs(self.quality, self.signal_std, self._tau_grid,
                                                                   means, vars_)
        return DeckForecast(
            t0_s=float(t_s), step_s=self.cfg.step_s, roll_rad=means[0], pitch_rad=means[1],
            roll_var_rad2=vars_[0], pitch_var_rad2=vars_[1], ready=self._ready, model=self.model_name, **extra,
        )

    def quality_figures(self) -> dict | None:
        """The measured quality figures of the published forecast (:meth:`ForecastQuality.figures`)."""
        return None if self.quality is None else self.quality.figures(self.signal_std)

    # -- readiness ------------------------------------------------------------------------------------------
    def _refresh_std(self, t: float) -> None:
        self._next_std_t = t + STD_REFRESH_S
        self._std_t = t
        src = self._stats_source
        if src is not None and src._std_t == t:
            # same observations, same window, refreshed at this very update: the same figures
            self.signal_std[:] = src.signal_std
            self.noise_var = list(src.noise_var)
            return
        _, v = (src or self).buffer.window(t - self.cfg.window_s)
        for i in range(2):
            x = v[i][np.isfinite(v[i])]
            self.signal_std[i] = float(x.std()) if len(x) >= 2 else math.nan
            self.noise_var[i] = noise_variance(v[i][-NOISE_SAMPLES:])

    def _score_and_check(self, t: float) -> None:
        h = self.cfg.ready_horizon_s
        preds = self._predict_points(t + h)
        online = self._needs_online_evidence()
        for i in range(2):
            tr = self.trackers[i]
            usable = self._model_usable(i)
            if usable:
                tr.pending.append((t + h, preds[i], tr.epoch))
            tr.trim(t)
            self._axis_ready[i] = self._check_axis(i, usable, online)
        self._set_ready(all(self._axis_ready), t)

    def clean_std(self, i: int) -> float:
        """Standard deviation of axis ``i`` without its measurement noise, √(var − noise var); NaN when the
        noise makes up more than 90 % of the variance (nothing there to forecast)."""
        var = self.signal_std[i] ** 2
        clean = var - self.noise_var[i]
        return math.sqrt(clean) if clean > 0.1 * var else math.nan

    def _check_axis(self, i: int, usable: bool, online: bool) -> bool:
        """The readiness criterion of axis ``i`` (module docstring); ``usable`` = :meth:`_model_usable`,
        ``online`` = :meth:`_needs_online_evidence` (passed in: they are asked once per score)."""
        std = self.clean_std(i)
        if not usable or not (std > 0) or not self._extra_ready(i):
            return False
        slow, fast = self.trackers[i].windows[:2]
        if online and (slow.count < self._min_scored or fast.count < 1):
            return False
        # hysteresis: once ready, the limit is ready_exit_ratio times wider
        ratio = self.cfg.ready_exit_ratio if self._axis_ready[i] else 1.0
        lim = (ratio * self.cfg.ready_nrmse * std) ** 2
        # the observations scored against carry measurement noise: take out the part of it that is certainly
        # there (half its variance: a value interpolated between two noisy samples has between ½ and 1 of it)
        nv = 0.5 * self.noise_var[i]
        return ((fast.count == 0 or fast.mean() - nv <= lim)
                and (slow.count < self._min_scored or slow.mean() - nv <= lim))

    def _needs_online_evidence(self) -> bool:
        """Whether readiness needs scored online forecasts (models without a held-back check do)."""
        return True

    def _set_ready(self, ready: bool, t: float) -> None:
        if ready and not self._ready:
            self._ready_since = t
        if not ready:
            if self._ready and self._ready_since is not None and t - self._ready_since >= self.cfg.warmup_s:
                self._unready_since = t  # lost after a long ready spell: a new sea, warm up again
            self._ready_since = None
        self._ready = ready

    def nrmse_recent(self, axis: int) -> float:
        """nRMSE of the scored forecasts over the last ``ready_window_s`` (inf if none)."""
        std = self.signal_std[axis]
        m = self.trackers[axis].windows[0].mean()
        return math.sqrt(m) / std if std > 0 and math.isfinite(m) else math.inf


# ------------------------------------------------------------------------------------------------------------
# FFT modes + Kalman observer


class FftKalmanForecaster(_ForecasterBase):
    """The paper's §III-A estimator: modes re-identified periodically, one Kalman observer per axis.

    Identification of axis j runs when ``t ≥ next_id[j]`` over the last ``min(window_s, t − t_first)`` seconds
    (once at least ``min_window_s`` of data exist); roll and pitch are identified on different updates so that
    one update never pays for both.  R is the measured noise variance of the window
    (``observation_noise_mode: measured``).

    Warm-up (not ready, and within ``warmup_s`` of the first observation or of losing a readiness that had
    lasted at least ``warmup_s``): every ``warmup_interval_s``; on an axis not ready yet with the thorough
    search (a cold start from the FFT peaks besides the previous frequencies when the warm-started model fails
    the held-back check, at every ``COLD_EVERY``-th warm-up identification of the axis, the lower BIC wins; a
    mode split and a residual candidate per growth step, frequencies that failed the held-back check re-fitted
    on the whole window), on a ready one with the cheap search below (24 harsh seeds: same nRMSE and
    readiness, 4 % less cost).  Otherwise every ``fft_interval_s`` with the cheap search (previous
    frequencies, one residual candidate, frequencies of the held-back fit), and only every ``refine_every``-th
    time: in between, amplitudes, phases and offset are re-fitted linearly for the current frequencies
    (held-back check included).  The cheap search tries no new modes on an axis that is ready (its model passes
    both checks; when it fails one, the search grows again).  The cost stays bounded, also on a sea where the
    model never gets ready (broadband).

    Background pace (set by :class:`AutoForecaster` through ``throttled``, on a broadband sea where AR(p)
    measures better): the cheap search tries no new modes, and during the warm-up the interval stays
    ``warmup_interval_s`` but, while its last held-back check failed, the search is the cheap one (an axis whose
    model has passed the held-back check keeps the thorough search: the cheap one can leave a mode of a multi-sine
    sea unresolved).  Past the warm-up, an axis on the background pace whose held-back check fails is **suspended**: its
    observer carries the offset only, its forecasts are not scored, and auto forecasts it with AR(p); with
    both axes suspended the observer idles (its cost is mostly per call, not per mode).  Its identifications
    go on at the steady pace from its last frequencies, every ``PROBE_EVERY``-th nonlinear one from the FFT
    peaks alone (a sea that has turned regular is found, which the broadband sea's frequencies would not let
    the fit reach); the first one that passes the held-back check resumes the axis with the identified modes
    (fresh covariance blocks, scores restarted).  After a broadband sea turns into the harsh multi-sine, auto
    is ready on FFT-Kalman about one window length later, no later than FFT-Kalman alone (tested).

    Each identification is also the **held-back check** of the readiness criterion: the modes are identified
    on the window *without* its last ``ready_holdback_s`` seconds; that model forecasts the held-back samples,
    and its nRMSE on those between ``ready_horizon_s``/2 and ``ready_holdback_s`` ahead (robust: errors beyond
    4 robust σ, i.e. outliers, are left out) must be ≤ ``ready_nrmse``.  The frequencies so validated are
    then kept, and only amplitudes, phases and offset are refitted on the whole window (linear least
    squares, :func:`companion.pipeline.modes.refit_modes`) before they go to the observer.  When the mode set
    changes (count, or a frequency moving by more than ``mode_match_tol_hz``), the axis' online scores are
    cleared: they were earned by another model.
    """

    name = "fft_kalman"

    def __init__(self, cfg: ForecastConfig):
        super().__init__(cfg)
        r0 = cfg.observation_noise_rad2 if cfg.observation_noise_mode == "fixed" else 1e-4
        self.observer = DeckObserver(2, cfg.process_noise_lambda, r0, cfg.outlier_gate_sigma,
                                     cfg.outlier_max_consecutive, cfg.mode_match_tol_hz,
                                     reid_state=cfg.reid_state)
        self.next_id = [math.inf, math.inf]
        self.identified = [False, False]
        self.throttled = [False, False]  # set by auto: the background pace (class docstring)
        self.suspended = [False, False]  # background: the axis' observer carries no modes (see _identify)
        self.holdback_nrmse = [math.inf, math.inf]
        self.last_modes: list = [None, None]
        self.n_identifications = 0
        self._steady_ids = [0, 0]
        self._cold_turn = [0, 0]

    def _model_usable(self, axis: int) -> bool:
        return self.identified[axis] and not self.suspended[axis]

    def _extra_ready(self, axis: int) -> bool:
        ratio = self.cfg.ready_exit_ratio if self._axis_ready[axis] else 1.0
        return self.holdback_nrmse[axis] <= ratio * self.cfg.ready_nrmse

    def _needs_online_evidence(self) -> bool:
        return False

    def _update_model(self, t: float, ys: tuple[float, float]) -> list[bool]:
        cfg = self.cfg
        if self.n_updates == 1:
            self.next_id = [t + cfg.min_window_s, t + cfg.min_window_s + 1e-6]
        if self.suspended[0] and self.suspended[1]:
            # no axis carries modes: the observer idles (a resumption's set_modes restarts it from the fit)
            accepted = [y == y for y in ys]
        else:
            accepted = self.observer.update(t, ys)
        for i in range(2):
            if t >= self.next_id[i]:
                self._identify(i, t)
                break  # at most one identification per update
        return accepted

    def _identify(self, i: int, t: float) -> None:
        cfg = self.cfg
        warm_pace = self._warming_up(t)
        self.next_id[i] = t + (cfg.warmup_interval_s if warm_pace else cfg.fft_interval_s)
        # the thorough warm-up search, except on an axis that is ready (its model passes both checks) or that
        # auto has put on the background pace while its last held-back check failed: those keep the warm-up's
        # interval with the cheap search
        warm = warm_pace and not (self._axis_ready[i]
                                  or (self.throttled[i] and not self.holdback_nrmse[i] <= cfg.ready_nrmse))
        tw, v = self.buffer.window(t - cfg.window_s)
        y = v[i]
        cut = int(np.searchsorted(tw, t - cfg.ready_holdback_s, side="right"))
        if cut < 16:
            return
        # the held-back check needs the held-back second observed: right after a gap in the observations (the tag
        # out of view) it would score nothing (inf) and withdraw readiness until the next identification, 5 s
        # later -- postpone the identification until the held-back span is covered again
        scored_from = t - cfg.ready_holdback_s + 0.5 * cfg.ready_horizon_s
        held = tw[int(np.searchsorted(tw, scored_from, side="right")):]
        held = held[np.isfinite(y[len(tw) - len(held):])]
        span = t - scored_from
        if len(held) < HELD_MIN_SAMPLES or held[0] - scored_from > HELD_MAX_LEAD * span:
            self.next_id[i] = t + HELD_RETRY_S
            return
        # the current frequencies (a suspended axis: those of its last identification)
        old_f = self.last_modes[i].freq_hz if self.suspended[i] else self.observer.freq_hz[i]
        self._steady_ids[i] = 0 if warm else self._steady_ids[i] + 1
        # a suspended axis forecasts nothing: every PROBE_EVERY-th of its nonlinear searches starts from the FFT
        # peaks alone, so that a sea that has turned regular is found (the previous frequencies would hold the
        # fit in the broadband sea's optimum)
        probe = self.suspended[i] and self._steady_ids[i] % (PROBE_EVERY * cfg.refine_every) == 0
        if not warm_pace and len(old_f) and self._steady_ids[i] % cfg.refine_every != 0:
            # cheap identification: amplitudes and phases for the current frequencies (linear least squares)
            hb = refit_modes(tw[:cut], y[:cut], old_f, fit_rate_hz=cfg.resample_rate_hz)
        else:
            kw = dict(fit_rate_hz=cfg.resample_rate_hz, amp_gate=cfg.amp_gate, max_modes=cfg.max_modes,
                      min_freq_hz=cfg.min_freq_hz, max_freq_hz=cfg.max_freq_hz,
                      split_candidates=WARM_SPLIT if warm else 0, residual_candidates=WARM_RESID if warm else 1,
                      # no new modes tried on an axis that is ready (its model passes both checks; once it
                      # fails one, the search grows again) or on the background pace
                      grow=warm or probe or not (self._axis_ready[i] or self.throttled[i]))
            hb = identify_modes(tw[:cut], y[:cut], prior_freq_hz=() if probe else old_f, **kw)
        t_cut = t - cfg.ready_holdback_s
        skip = int(np.searchsorted(tw, t_cut + 0.5 * cfg.ready_horizon_s, side="right"))
        std = self.clean_std(i)
        score = math.inf if hb is None else self._holdback_score(hb, tw[skip:], y[skip:], std)
        self._cold_turn[i] += 1
        if warm and len(old_f) and not score <= cfg.ready_nrmse and self._cold_turn[i] % COLD_EVERY == 0:
            # warm-up cold start: the previous frequencies can hold the fit in a local minimum while the window
            # is short, so a search from the FFT peaks alone runs too and the lower BIC wins (what
            # identify_modes(cold_start=True) does) -- only when the warm-started model fails the held-back
            # check (a model that passes it needs no rescue; this halves the warm-up cost), and at every
            # COLD_EVERY-th warm-up identification of the axis
            cold = identify_modes(tw[:cut], y[:cut], **kw)
            if cold is not None and (hb is None or cold.bic < hb.bic):
                hb = cold
                score = self._holdback_score(hb, tw[skip:], y[skip:], std)
        if hb is None:
            return
        self.holdback_nrmse[i] = score
        # the held-back model's frequencies re-fitted on the whole window during warm-up, unless they already
        # passed the held-back check (then a linear re-fit of the amplitudes and phases: frequencies kept)
        if cfg.reid_frequencies == "refit" and warm and not score <= cfg.ready_nrmse:
            modes = identify_modes(tw, y, fit_rate_hz=cfg.resample_rate_hz, amp_gate=cfg.amp_gate,
                                   max_modes=cfg.max_modes, min_freq_hz=cfg.min_freq_hz,
                                   max_freq_hz=cfg.max_freq_hz, prior_freq_hz=hb.freq_hz, grow=False)
        else:
            modes = refit_modes(tw, y, hb.freq_hz, fit_rate_hz=cfg.resample_rate_hz)
        if modes is None:
            return
        if cfg.observation_noise_mode == "measured":
            self.observer.r[i] = max(modes.noise_var, cfg.observation_noise_floor_rad2)
        self.identified[i] = True
        self.last_modes[i] = modes
        self.n_identifications += 1
        if self.throttled[i] and not warm_pace and not score <= cfg.ready_nrmse:
            # background pace past the warm-up, and the held-back check failed: the axis is suspended -- its
            # observer carries the offset only (the filter's cost falls with its size), nothing is scored, and
            # the identifications go on from the last frequencies until one passes the held-back check
            if not self.suspended[i]:
                self.suspended[i] = True
                self.observer.set_modes(i, replace(modes, freq_hz=modes.freq_hz[:0], amp=modes.amp[:0],
                                                   phase_rad=modes.phase_rad[:0]))
                self.trackers[i].clear()
            return
        changed = self.suspended[i] or len(old_f) != len(modes.freq_hz) or (
            len(old_f) > 0 and float(np.max(np.abs(np.sort(old_f) - np.sort(modes.freq_hz)))) > cfg.mode_match_tol_hz)
        self.suspended[i] = False
        self.observer.set_modes(i, modes)
        if changed:
            # forecasts made with the previous mode set say nothing about this one
            self.trackers[i].reset()

    def _warming_up(self, t: float) -> bool:
        """Warm-up: not ready, and within ``warmup_s`` of the first observation or of losing readiness."""
        if self._ready:
            return False
        since = self._unready_since if self._unready_since is not None else self.t_first
        return since is None or t - since < self.cfg.warmup_s

    @staticmethod
    def _holdback_score(hb, t_held: np.ndarray, y_held: np.ndarray, std: float) -> float:
        """nRMSE of the held-back model's forecast of the held-back samples (outliers beyond 4 robust σ plus
        3 noise σ left out; half the measured noise variance taken out of the mean square, as for the online
        scores); inf without enough samples."""
        ok = np.isfinite(y_held)
        if ok.sum() < 3 or not std > 0:
            return math.inf
        err = hb.sample(t_held[ok]) - y_held[ok]
        med = median(err)
        mad = median(np.abs(err - med))
        keep = np.abs(err - med) <= 4.0 * 1.4826 * mad + 3.0 * math.sqrt(hb.noise_var) + 1e-12
        return float(np.sqrt(max(np.mean(err[keep] ** 2) - 0.5 * hb.noise_var, 0.0))) / std

    def _predict_axis(self, axis: int, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = self.observer
        t0 = obs.t_s if obs.t_s is not None else float(t_s[0])
        return obs.forecast(axis, np.asarray(t_s) - t0)

    def _predict_point(self, axis: int, t_s: float) -> float:
        return self._predict_points(t_s)[axis]

    def _predict_points(self, t_s: float) -> list[float]:
        obs = self.observer
        return obs.mean_at(t_s - (obs.t_s if obs.t_s is not None else t_s))


# ------------------------------------------------------------------------------------------------------------
# auto


class AutoForecaster:
    """Runs FFT-Kalman and AR(p) side by side; per axis, forecasts with the one of lower recent measured error.

    The error is the mean squared error of each model's own forecasts ``ready_horizon_s`` ahead, scored on
    held-back observations over the last ``auto_window_s`` (see the readiness criterion).  Per axis, starting
    with AR(p): if exactly one model is ready for the axis, that one (its measured error is within the
    readiness limit, the other's is not); otherwise the choice switches only when the other model's error is
    below ``auto_switch_ratio`` times the current one's (hysteresis: no flapping between two equal models),
    and when neither is ready, FFT-Kalman takes over from AR only below ``auto_unready_ratio`` times AR's error
    (on a broadband sea the two are close and AR is the safer one).
    Ready when, for each axis, the chosen model is ready for that axis.

    After ``auto_background_after_s`` (past the warm-up every harsh-sea seed needs: first ready by 18 s on 12
    seeds), per axis, with the share of the recent time FFT-Kalman was ready (exponential memory
    ``BG_MEMORY_S``) below ``BG_READY_SHARE`` (a broadband sea, where it is ready only in brief spells):

    - its readiness no longer counts for the choice (those spells forecast no better than AR(p): without this
      auto was 2.6 % worse than AR(p) at 1 s on the irregular bench sea, with it equal); it can still take
      over by measuring clearly better;
    - if it is also not ready and measures worse than AR(p), it is put on the background pace (see
      :class:`FftKalmanForecaster`: cheaper searches, and past the warm-up the axis is suspended while its
      held-back check fails; a suspended axis is always forecast with AR(p)).

    FFT-Kalman takes over from AR(p) by measured error only when its comparison window reaches back at least
    0.8 ``auto_window_s`` (a few seconds of scores after a resumption are no match for AR(p)'s full window:
    without this rule, such takeovers after a resumption cost up to 30 % at 1 s on single irregular seeds).

    Conversely, AR(p) refits ``AR_BG_REFIT_FACTOR`` times less often on an axis where FFT-Kalman is ready and
    chosen, and while that holds on both axes it scores at every ``AR_BG_SCORE_EVERY``-th score interval (its
    readiness and error windows still hold 20 and 60 scores).  Measured on 12 seeds × 180 s of each sea: same
    nRMSE and readiness on the harsh sea as without these rules; on the irregular one auto equals AR(p) (1 s
    nRMSE 0.330 both; 0.332 without the rules) at two thirds of the cost per update.
    """

    name = "auto"

    def __init__(self, cfg: ForecastConfig):
        from companion.pipeline.ar_forecast import ArForecaster

        self.cfg = cfg
        self.models = [FftKalmanForecaster(cfg), ArForecaster(cfg)]
        self.models[1]._stats_source = self.models[0]  # signal and noise statistics computed once
        for m in self.models:
            m.quality = None  # auto measures the quality of what it publishes
        self.quality = ForecastQuality(cfg)
        self.choice = [1, 1]
        self._fk_ready_w = [0.0, 0.0]  # FFT-Kalman's ready time per axis, exponentially forgotten
        self._elapsed_w = 0.0
        self._t_prev: float | None = None
        self._decided_for = -math.inf  # the models' next scoring time when the choice was last made
        self._ready = False
        self._ready_since: float | None = None

    @property
    def model_name(self) -> str:
        return self.name

    @property
    def n_updates(self) -> int:
        return self.models[0].n_updates

    @property
    def n_missing(self) -> int:
        return self.models[0].n_missing

    @property
    def t_last(self) -> float | None:
        return self.models[0].t_last

    @property
    def chosen(self) -> tuple[str, str]:
        return tuple(self.models[c].name for c in self.choice)  # type: ignore[return-value]

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def ready_since_s(self) -> float | None:
        return self._ready_since

    def axis_ready(self, axis: int) -> bool:
        return self.models[self.choice[axis]].axis_ready(axis)

    def _published_axis(self, axis: int, t_s: np.ndarray):
        return self.models[self.choice[axis]]._predict_few(axis, t_s)

    def quality_figures(self) -> dict:
        """The measured quality figures of the published forecast (:meth:`ForecastQuality.figures`)."""
        return self.quality.figures(self.models[0].signal_std)

    def update(self, obs: DeckObservation) -> None:
        self._update(obs)
        t = float(obs.t_s)
        if math.isfinite(t) and self.models[0].t_last == t:
            ys = (float(obs.roll_rad), float(obs.pitch_rad))
            # the values AR(p) accepted (its outlier gate) are the outcomes scored
            acc = self.models[1].axes
            ys = tuple(y if ax.last_t == t and ax.last_y == y else math.nan for y, ax in zip(ys, acc))
            _quality_step(self.quality, t, ys, self._published_axis)

    def _update(self, obs: DeckObservation) -> None:
        fk, ar = self.models
        fk.update(obs)
        ar.update(obs)
        # readiness changes only when the models score (every score_interval_s, both at the same updates):
        # the choice is made then, on the errors measured up to that instant
        if fk._next_score_t == self._decided_for:
            return
        self._decided_for = fk._next_score_t
        t = float(obs.t_s)
        cfg = self.cfg
        r = cfg.auto_switch_ratio
        ar_ready = ar._axis_ready
        after = cfg.auto_background_after_s
        late = after > 0 and fk.t_first is not None and t - fk.t_first >= after
        # after auto_background_after_s, FFT-Kalman's readiness counts for the choice only on an axis where it
        # has been ready a fair share of the recent time: on a broadband sea it is ready in brief spells that
        # forecast no better than AR(p) (it can still take over by measuring clearly better, see below)
        fk_counts = [fk._axis_ready[i] and not (late and self._fk_ready_w[i] < BG_READY_SHARE * self._elapsed_w)
                     for i in range(2)]
        e_fk = [fk.recent_mse(0), fk.recent_mse(1)]
        e_ar = [ar.recent_mse(0), ar.recent_mse(1)]
        choice = self.choice
        for i in range(2):
            # (a suspended FFT-Kalman axis is neither ready nor scored: its error is inf, AR(p) is chosen)
            if fk_counts[i] != ar_ready[i]:
                # the ready one's measured error is within the readiness limit, the other's is not
                choice[i] = 0 if fk_counts[i] else 1
            else:
                # neither ready (a broadband sea, or warm-up): FFT-Kalman must be clearly better to take over
                r_in = r if fk_counts[i] else cfg.auto_unready_ratio
                # FFT-Kalman takes over by measured error only on a (nearly) full comparison window: a few
                # seconds of scores after a resumption are no match for AR(p)'s auto_window_s
                full = fk.trackers[i].span_s(t) >= 0.8 * cfg.auto_window_s
                if choice[i] == 1 and full and e_fk[i] < r_in * e_ar[i]:
                    choice[i] = 0
                elif choice[i] == 0 and e_ar[i] < r * e_fk[i]:
                    choice[i] = 1
        fk_ready = fk._axis_ready
        ready = (fk_ready[0] if choice[0] == 0 else ar_ready[0]) and (fk_ready[1] if choice[1] == 0 else ar_ready[1])
        # share of recent time FFT-Kalman was ready per axis: ready time over elapsed time, both forgotten with
        # time constant BG_MEMORY_S (so the share is unbiased from the first observation on)
        if self._t_prev is not None and t > self._t_prev:
            dt = t - self._t_prev
            decay = math.exp(-dt / BG_MEMORY_S)
            self._elapsed_w = self._elapsed_w * decay + dt
            for i in range(2):
                self._fk_ready_w[i] = self._fk_ready_w[i] * decay + (dt if fk_ready[i] else 0.0)
        self._t_prev = t
        spare = [choice[i] == 0 and fk_ready[i] for i in range(2)]
        for i in range(2):
            # AR(p) on the background pace while FFT-Kalman is ready and chosen for the axis (a spare: its
            # coefficients of a 60 s window hardly move in a few seconds)
            ar.axes[i].refit_interval = cfg.ar_refit_interval_s * (AR_BG_REFIT_FACTOR if spare[i] else 1.0)
        # ... and, while it is the spare on both axes, it scores at every AR_BG_SCORE_EVERY-th score interval
        ar.score_every = AR_BG_SCORE_EVERY if spare[0] and spare[1] else 1
        if late:
            for i in range(2):
                # background pace for an FFT-Kalman axis that is not ready, has rarely been ready, and measures
                # worse than AR(p)
                # (a suspended axis stays on it until its held-back check passes)
                rarely = self._fk_ready_w[i] < BG_READY_SHARE * self._elapsed_w
                worse = math.isfinite(e_fk[i]) and math.isfinite(e_ar[i]) and e_fk[i] > e_ar[i]
                fk.throttled[i] = fk.suspended[i] or (not fk_ready[i] and rarely and worse)
        if ready and not self._ready:
            self._ready_since = t
        if not ready:
            self._ready_since = None
        self._ready = ready

    def forecast(self, t_s: float) -> DeckForecast:
        # each axis from its chosen model only (what that model's own forecast(t_s) gives for the axis)
        choice = self.choice
        means, vars_ = [], []
        for i in range(2):
            m = self.models[choice[i]]
            mean, var = m._predict_axis(i, t_s + m._tau_grid)
            means.append(mean)
            vars_.append(var)
        fk = self.models[0]
        if choice[0] != choice[1] and fk.observer.jump[1 - choice.index(0)] != 0.0:
            # FFT-Kalman's other axis: its forecast also retires a faded re-identification jump
            # (DeckObserver.forecast), which forecasting it here as a whole model would have done
            j = 1 - choice.index(0)
            fk._predict_axis(j, t_s + fk._tau_grid)
        extra = _quality_kwargs(self.quality, fk.signal_std, fk._tau_grid, means, vars_)
        return DeckForecast(
            t0_s=float(t_s), step_s=self.cfg.step_s, roll_rad=means[0], pitch_rad=means[1],
            roll_var_rad2=vars_[0], pitch_var_rad2=vars_[1], ready=self._ready,
            model=f"auto(roll={self.chosen[0]},pitch={self.chosen[1]})", **extra,
        )


# ------------------------------------------------------------------------------------------------------------


def _quality_step(q: ForecastQuality, t: float, ys: tuple[float, float], predict_axis) -> None:
    """Score the recorded forecasts the observation ``ys`` (NaN = missing or rejected) resolves, and every
    ``quality_interval_s`` record the published forecast (``predict_axis(axis, times) -> (mean, var)``) at the
    quality horizons."""
    q.observe(t, ys)
    if t >= q.next_push_t:
        times = t + q.horizons_s
        mv = [predict_axis(i, times) for i in range(2)]
        q.push(t, np.array([mv[0][0], mv[1][0]]), np.array([mv[0][1], mv[1][1]]))


def _quality_kwargs(q: ForecastQuality, signal_std: np.ndarray, tau_s: np.ndarray, means: list, vars_: list) -> dict:
    """The DeckForecast fields of the measured quality: calibrated σ per step, trusted horizon, landing mode,
    whether the touchdown time is a predicted window, window precision/recall."""
    cfg = q.cfg
    sig = [q.sigma(i, tau_s, vars_[i]) for i in range(2)]
    # the grid steps within window_halfwidth_s of the touchdown (one step when 0): the bound must hold at each
    last = len(tau_s) - 1
    k0 = min(max(int(round((cfg.touchdown_horizon_s - cfg.window_halfwidth_s) / cfg.step_s)), 0), last)
    k1 = min(max(int(round((cfg.touchdown_horizon_s + cfg.window_halfwidth_s) / cfg.step_s)), k0), last)
    sl = slice(k0, k1 + 1)
    ub = tilt_upper_rad(np.asarray(means[0][sl]), np.asarray(means[1][sl]), sig[0][sl], sig[1][sl],
                        cfg.window_sigma_k)
    now = bool((ub < cfg.window_tilt_threshold_rad).all())
    fig = q.figures(signal_std)
    mode, why = q.mode(signal_std)
    w = fig["window"]
    return dict(roll_sigma_rad=sig[0], pitch_sigma_rad=sig[1], trusted_horizon_s=fig["trusted_horizon_s"],
                landing_mode=mode, landing_mode_reason=why, window_now=now,
                window_precision=math.nan if w["precision"] is None else w["precision"],
                window_recall=math.nan if w["recall"] is None else w["recall"],
                window_predicted=int(w["predicted"]),
                quality_measured=bool(w["scored"] >= q.min_scored_count))


def make_forecaster(cfg: ForecastConfig, model: str | None = None) -> DeckForecaster:
    """The forecaster selected by ``cfg.model`` (or ``model``: fft_kalman, ar, auto, persistence)."""
    from companion.pipeline.ar_forecast import ArForecaster, PersistenceForecaster

    name = model or cfg.model
    table = {"fft_kalman": FftKalmanForecaster, "ar": ArForecaster, "auto": AutoForecaster,
             "persistence": PersistenceForecaster}
    try:
        return table[name](cfg)
    except KeyError:
        raise ValueError(f"unknown forecast model {name!r}; known: {', '.join(table)}") from None
