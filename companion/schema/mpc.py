"""MPC-NE settings (paper §III-B..D; DESIGN.md §4)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class MpcConfig:
    """Prediction model, horizons, objective weights and limits of the landing controller."""

    controller: Literal["mpc_ne", "standard"] = "mpc_ne"
    step_s: float = 0.01
    prediction_steps: int = 100
    control_steps: int = 40
    alpha_landing: float = 1200.0
    wait_height_m: float = 1.1
    velocity_max_m_s: float = 2.0
    acceleration_max_m_s2: float = 3.0

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.step_s <= 0:
            problems.append(("step_s", "must be > 0"))
        if self.prediction_steps < 1:
            problems.append(("prediction_steps", "must be >= 1"))
        if not 1 <= self.control_steps <= self.prediction_steps:
            problems.append(("control_steps", "must be in [1, prediction_steps]"))
        return problems
