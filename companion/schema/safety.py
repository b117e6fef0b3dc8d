"""Safety limits (DESIGN.md §5-6)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class SafetyConfig:
    """Deadman, limits, timeouts, battery reserve, the box around the deck and the preflight parameter audit.

    - ``deadman_s``: if the control loop has not produced a setpoint for this long, the deadman thread commands
      zero velocity; after ``deadman_handback_s`` more it stops offboard into PX4 Hold.  Together (plus the
      deadman's poll and the mode change's round trip) they must stay under 1 s: control is handed back within
      1 s of losing the loop (issue 15's fault table measures it on the stub).
    - ``tag_loss_timeout_s``: tag lost → hold and climb at ``tag_loss_climb_rate_m_s`` (to at most
      ``tag_loss_max_height_m`` above the last pad height); give up (hand back in Hold) after the timeout.
    - ``battery_reserve_fraction``: below it no new attempt starts (an attempt in its final descent may finish);
      below ``battery_critical_fraction`` hand back at once.
    - The box: ``box_half_width_m`` horizontally around the pad and at most ``box_height_m`` above it; setpoint
      components that push further out are removed, and beyond ``box_margin_m`` outside the box we hand back.
    - Parameter audit (``param_audit``: ``refuse`` stops the mission on a dangerous parameter, ``warn`` logs it).
    """

    deadman_s: float = 0.5
    deadman_handback_s: float = 0.2
    horizontal_speed_max_m_s: float = 3.0
    vertical_speed_max_m_s: float = 1.5
    yaw_rate_max_rad_s: float = 1.0
    tag_loss_timeout_s: float = 10.0
    tag_loss_climb_rate_m_s: float = 0.5
    tag_loss_max_height_m: float = 8.0
    battery_reserve_fraction: float = 0.25
    battery_critical_fraction: float = 0.12
    box_half_width_m: float = 15.0
    box_height_m: float = 25.0
    box_margin_m: float = 5.0
    param_audit: Literal["refuse", "warn"] = "refuse"
    offboard_loss_timeout_max_s: float = 1.5
    min_position_rate_hz: float = 20.0
    min_attitude_rate_hz: float = 20.0
    min_landed_state_rate_hz: float = 2.0

    def validate(self) -> list[tuple[str, str]]:
        problems = [(k, "must be > 0") for k in (
            "deadman_s", "deadman_handback_s", "horizontal_speed_max_m_s", "vertical_speed_max_m_s",
            "yaw_rate_max_rad_s", "tag_loss_timeout_s", "tag_loss_climb_rate_m_s", "tag_loss_max_height_m",
            "box_half_width_m", "box_height_m", "offboard_loss_timeout_max_s") if getattr(self, k) <= 0]
        for k in ("box_margin_m", "min_position_rate_hz", "min_attitude_rate_hz", "min_landed_state_rate_hz"):
            if getattr(self, k) < 0:
                problems.append((k, "must be >= 0"))
        for k in ("battery_reserve_fraction", "battery_critical_fraction"):
            if not 0.0 <= getattr(self, k) < 1.0:
                problems.append((k, "must be in [0, 1)"))
        if self.battery_critical_fraction > self.battery_reserve_fraction:
            problems.append(("battery_critical_fraction", "must be <= battery_reserve_fraction"))
        return problems
