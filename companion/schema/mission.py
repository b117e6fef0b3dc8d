"""Mission state machine settings (DESIGN.md §5)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MissionConfig:
    """Heights and timeouts of search, align, wait and land."""

    control_rate_hz: float = 20.0
    search_height_m: float = 8.0
    align_height_m: float = 3.0

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.control_rate_hz <= 0:
            problems.append(("control_rate_hz", "must be > 0"))
        if self.align_height_m <= 0:
            problems.append(("align_height_m", "must be > 0"))
        return problems
