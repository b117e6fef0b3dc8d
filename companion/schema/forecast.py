"""Deck-motion forecaster settings (paper §III-A; DESIGN.md §3).

See :mod:`companion.pipeline.forecaster` for the readiness criterion and the model choice, and
:mod:`companion.pipeline.modes` / :mod:`companion.pipeline.observer` for identification and observer.
Angles in radians, variances in rad².
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ForecastConfig:
    """Mode identification, Kalman observer, forecast horizon, readiness and model choice."""

    # which forecaster: FFT modes + Kalman observer, sliding-window AR(p), or "auto" (per axis, online by the
    # recent measured forecast error of both)
    model: Literal["fft_kalman", "ar", "auto"] = "auto"
    # the forecast's horizon: covers MPC-NE's (mpc.prediction_steps × mpc.step_s = 1 s) and the landing window
    # around the touchdown (touchdown_horizon_s ± window_halfwidth_s)
    horizon_s: float = 1.5
    step_s: float = 0.01
    # --- mode identification (modes.py): the window grows from min_window_s up to window_s
    window_s: float = 60.0
    min_window_s: float = 6.0
    fft_interval_s: float = 5.0
    # warm-up (not ready, within warmup_s of the start or of losing readiness): faster and more thorough
    # re-identification
    warmup_interval_s: float = 2.0
    warmup_s: float = 30.0
    # after warm-up, the nonlinear frequency search runs at every refine_every-th identification (linear
    # amplitude/phase re-fit for the current frequencies in between)
    refine_every: int = 3
    # rate of the uniform grid the samples are binned onto before FFT and least squares (capped by the data's
    # own rate)
    resample_rate_hz: float = 10.0
    amp_gate: float = 0.05
    max_modes: int = 6
    min_freq_hz: float = 0.03
    max_freq_hz: float = 1.0
    # --- Kalman observer (observer.py)
    process_noise_lambda: float = 1e-5
    # "measured": R = noise variance estimated from the data at each identification (floored at
    # observation_noise_floor_rad2); "fixed": R = observation_noise_rad2 (the authors' 0.05)
    observation_noise_mode: Literal["measured", "fixed"] = "measured"
    observation_noise_rad2: float = 0.05
    observation_noise_floor_rad2: float = 1e-6
    outlier_gate_sigma: float = 5.0
    outlier_max_consecutive: int = 5
    mode_match_tol_hz: float = 0.01
    # on re-identification, matched modes take the identified amplitude/phase ("fit") or keep the observer's
    # ("keep", the paper); see observer.manage_modes
    reid_state: Literal["fit", "keep"] = "fit"
    # frequencies handed to the observer: re-fitted on the whole window starting from the held-back model's
    # ("refit"), or the held-back model's own ("holdback": cheaper, exactly the validated set)
    reid_frequencies: Literal["refit", "holdback"] = "refit"
    # --- readiness (forecaster.py): measured error of forecasts made ready_horizon_s earlier
    ready_horizon_s: float = 1.0
    # FFT-Kalman: the modes are identified on the window without its last ready_holdback_s, which are then
    # forecast and scored (the held-back check)
    ready_holdback_s: float = 1.0
    ready_nrmse: float = 0.15
    # once ready, readiness is withdrawn only above ready_exit_ratio × ready_nrmse (hysteresis)
    ready_exit_ratio: float = 1.3
    ready_window_s: float = 4.0
    ready_fast_window_s: float = 1.0
    ready_min_scored_s: float = 2.0
    score_interval_s: float = 0.1
    # --- AR(p) baseline (ar_forecast.py)
    ar_order: int = 30
    ar_rate_hz: float = 10.0
    ar_window_s: float = 60.0
    # the window is refitted every ar_refit_interval_s (a sea's AR coefficients change over minutes, not seconds)
    ar_refit_interval_s: float = 2.0
    # ridge × mean diagonal of the normal matrix (from 1e-10 if 0), raised tenfold while the solve is singular
    # or the fit unstable: a 10 Hz grid of a smooth sea makes the normal matrix nearly singular, and any fixed
    # ridge biases the fit (Humboldt record, 1 s nRMSE +3 % at 1e-6; a seeded AR(4) process +8 % at 0.25 s
    # with 1e-9)
    ar_ridge: float = 0.0
    # memory of the AR fit: 0 = least squares over the last ar_window_s; > 0 = exponentially forgetting least
    # squares (recursive, information form) with this time constant, intercept included
    ar_forgetting_s: float = 120.0
    # --- auto: window over which the models' recent errors are compared
    auto_window_s: float = 12.0
    auto_switch_ratio: float = 0.8
    auto_unready_ratio: float = 0.5
    # from auto_background_after_s after the first observation, on an axis where FFT-Kalman has rarely been
    # ready, its brief readiness no longer decides auto's choice and (while it measures worse than AR(p)) its
    # steady searches try no new modes; 0 = never (see forecaster.AutoForecaster)
    auto_background_after_s: float = 20.0
    # --- measured quality of the published forecast and the landing mode (forecast_quality.py)
    # horizons at which nRMSE, the calibration of the variance and the 1σ/2σ coverage are measured online
    quality_horizons_s: tuple[float, ...] = (0.25, 0.5, 1.0)
    # a record of the published forecast this often (successive records' errors overlap: more would cost
    # without adding much)
    quality_interval_s: float = 0.2
    # the figures cover the scored forecasts of the last quality_window_s, and count once
    # quality_min_scored_s worth of them exist (before that: the model's own variance, nothing trusted)
    quality_window_s: float = 60.0
    quality_min_scored_s: float = 10.0
    # the forecast is trusted up to the largest quality horizon where the nRMSE over the last trust_window_s is
    # <= trust_nrmse on both axes
    trust_nrmse: float = 0.3
    trust_window_s: float = 10.0
    # the descent from the window-mode hold (mission.window_hold_height_m): the touchdown is this far ahead when
    # the landing is committed (about 1.3 s from 1 m in the SITL stub)
    touchdown_horizon_s: float = 1.3
    # a landing window: tilt below window_tilt_threshold_rad (8°) at the touchdown; the forecast predicts one
    # when the tilt bound with window_sigma_k calibrated σ on roll and pitch is below it
    window_tilt_threshold_rad: float = 0.13962634015954636  # 8°
    window_sigma_k: float = 0.5
    # mode "window" (land only through predicted windows) needs this measured precision over at least
    # window_min_predicted_s worth of predicted windows
    window_min_precision: float = 0.9
    window_min_predicted_s: float = 2.0
    # when the forecast supports neither mode: land ignoring the tilt forecast within the mission's envelope
    # ("tilt_agnostic") or do not land ("abort")
    landing_fallback: Literal["tilt_agnostic", "abort"] = "tilt_agnostic"
    # hysteresis: a new landing mode is acted on once the figures have supported it for landing_mode_dwell_s
    # without interruption (the first measured mode at once)
    landing_mode_dwell_s: float = 2.0
    # window_now (the mission commits a window-mode descent on it) needs the tilt bound below the threshold at
    # every forecast step within window_halfwidth_s of the touchdown horizon (0: at the touchdown step only)
    window_halfwidth_s: float = 0.2
    # the forecast-tracking guard (companion.pipeline.forecast_quality.ForecastTrackGuard): each deck observation
    # is compared with the forecast issued track_lag_s before it; a roll or pitch error above
    # track_tolerance_rad suspends readiness, the landing mode and window_now (J2 off) until the errors stayed
    # within it for track_recover_s (0 disables the guard)
    track_lag_s: float = 0.4
    track_tolerance_rad: float = 0.06
    track_recover_s: float = 1.0

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        for key in ("horizon_s", "step_s", "window_s", "min_window_s", "fft_interval_s", "warmup_interval_s", "warmup_s",
                    "resample_rate_hz", "max_freq_hz", "process_noise_lambda", "observation_noise_rad2",
                    "observation_noise_floor_rad2", "outlier_gate_sigma", "mode_match_tol_hz", "ready_horizon_s",
                    "ready_holdback_s", "ready_nrmse", "ready_window_s", "ready_fast_window_s", "score_interval_s", "ar_rate_hz",
                    "ar_window_s", "ar_refit_interval_s", "auto_window_s", "quality_window_s", "quality_interval_s", "trust_nrmse",
                    "trust_window_s",
                    "touchdown_horizon_s", "window_tilt_threshold_rad", "window_sigma_k"):
            if getattr(self, key) <= 0:
                problems.append((key, "must be > 0"))
        for key in ("min_freq_hz", "ready_min_scored_s", "ar_ridge", "auto_background_after_s",
                    "ar_forgetting_s", "quality_min_scored_s", "window_min_predicted_s", "landing_mode_dwell_s",
                    "window_halfwidth_s", "track_lag_s", "track_tolerance_rad", "track_recover_s"):
            if getattr(self, key) < 0:
                problems.append((key, "must be >= 0"))
        if not 0 <= self.amp_gate < 1:
            problems.append(("amp_gate", "must be in [0, 1)"))
        if self.max_modes < 1:
            problems.append(("max_modes", "must be >= 1"))
        if self.refine_every < 1:
            problems.append(("refine_every", "must be >= 1"))
        if self.ar_order < 1:
            problems.append(("ar_order", "must be >= 1"))
        if self.outlier_max_consecutive < 0:
            problems.append(("outlier_max_consecutive", "must be >= 0"))
        for key in ("auto_switch_ratio", "auto_unready_ratio"):
            if not 0 < getattr(self, key) <= 1:
                problems.append((key, "must be in (0, 1]"))
        if not self.quality_horizons_s or any(not 0 < h <= self.horizon_s for h in self.quality_horizons_s):
            problems.append(("quality_horizons_s", "must be a non-empty list of horizons in (0, horizon_s]"))
        if self.touchdown_horizon_s > self.horizon_s:
            problems.append(("touchdown_horizon_s", "must be <= horizon_s (the forecast must reach the touchdown)"))
        if not 0 < self.window_min_precision <= 1:
            problems.append(("window_min_precision", "must be in (0, 1]"))
        if self.quality_min_scored_s >= self.quality_window_s:
            problems.append(("quality_min_scored_s", "must be < quality_window_s"))
        if self.ready_exit_ratio < 1:
            problems.append(("ready_exit_ratio", "must be >= 1"))
        if self.ready_holdback_s <= self.ready_horizon_s / 2:
            problems.append(("ready_holdback_s", "must be > ready_horizon_s / 2 (the held-back check scores that part)"))
        if self.min_window_s <= self.ready_holdback_s:
            problems.append(("min_window_s", "must be > ready_holdback_s"))
        if self.min_window_s > self.window_s:
            problems.append(("min_window_s", "must be <= window_s"))
        if self.min_freq_hz >= self.max_freq_hz:
            problems.append(("max_freq_hz", "must be > min_freq_hz"))
        if self.step_s > self.horizon_s:
            problems.append(("step_s", "must be <= horizon_s"))
        if self.ar_order >= self.ar_window_s * self.ar_rate_hz / 2:
            problems.append(("ar_order", "must be < half the AR window in samples (ar_window_s × ar_rate_hz / 2)"))
        return problems
