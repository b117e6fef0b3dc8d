"""Safety limits (DESIGN.md §5-6)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SafetyConfig:
    """Deadman, limits and timeouts that hold whatever the controller asks."""

    deadman_s: float = 0.25
    horizontal_speed_max_m_s: float = 3.0
    vertical_speed_max_m_s: float = 1.5
    yaw_rate_max_rad_s: float = 1.0
    tag_loss_timeout_s: float = 10.0

    def validate(self) -> list[tuple[str, str]]:
        return [(k, "must be > 0") for k in ("deadman_s", "horizontal_speed_max_m_s", "vertical_speed_max_m_s",
                                             "yaw_rate_max_rad_s", "tag_loss_timeout_s") if getattr(self, k) <= 0]
