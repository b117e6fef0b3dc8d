"""Flight-record settings."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RecorderConfig:
    """Where and how each run is recorded (one directory per run)."""

    directory: str = "runs"
    flush_interval_s: float = 0.1
    record_camera: bool = False

    def validate(self) -> list[tuple[str, str]]:
        return [("flush_interval_s", "must be > 0")] if self.flush_interval_s <= 0 else []
