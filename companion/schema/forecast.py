"""Deck-motion forecaster settings (paper §III-A; DESIGN.md §3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ForecastConfig:
    """Mode identification, Kalman observer, forecast horizon, readiness and model choice."""

    model: Literal["fft_kalman", "ar", "auto"] = "fft_kalman"
    horizon_s: float = 1.0
    step_s: float = 0.01
    window_s: float = 60.0
    fft_interval_s: float = 5.0
    resample_rate_hz: float = 30.0
    amp_gate: float = 0.05
    max_modes: int = 6
    process_noise_lambda: float = 0.001
    observation_noise_rad2: float = 0.05

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        for key in ("horizon_s", "step_s", "window_s", "fft_interval_s", "resample_rate_hz"):
            if getattr(self, key) <= 0:
                problems.append((key, "must be > 0"))
        if not 0 <= self.amp_gate < 1:
            problems.append(("amp_gate", "must be in [0, 1)"))
        if self.max_modes < 1:
            problems.append(("max_modes", "must be >= 1"))
        return problems
