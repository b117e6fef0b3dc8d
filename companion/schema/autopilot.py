"""Autopilot link settings (DESIGN.md §6)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class AutopilotConfig:
    """How the daemon talks to PX4."""

    connection_url: str = "udpin://0.0.0.0:14540"
    setpoint_method: Literal["local_ned", "body_ned"] = "local_ned"
    connect_timeout_s: float = 30.0

    def validate(self) -> list[tuple[str, str]]:
        return [("connect_timeout_s", "must be > 0")] if self.connect_timeout_s <= 0 else []
