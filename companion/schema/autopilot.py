"""Autopilot link settings (DESIGN.md §6)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class AutopilotConfig:
    """How the daemon talks to PX4 (MAVSDK 4).

    ``setpoint_method``: ``local_ned`` streams SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED, type_mask 0x05C7)
    through MAVSDK's MavlinkDirect plugin; ``body_ned`` sends MAVSDK offboard body-frame velocity + yawspeed,
    the NED velocity rotated by the current yaw.  ``*_rate_hz`` are the telemetry rates requested with
    MAV_CMD_SET_MESSAGE_INTERVAL (not HEARTBEAT: PX4 sends it at a fixed 1 Hz).  ``arm_in_daemon``: the mission may arm a vehicle resting on the deck.
    """

    connection_url: str = "udpin://0.0.0.0:14540"
    setpoint_method: Literal["local_ned", "body_ned"] = "local_ned"
    connect_timeout_s: float = 30.0
    healthy_timeout_s: float = 30.0
    command_timeout_s: float = 3.0
    position_rate_hz: float = 50.0
    attitude_rate_hz: float = 50.0
    landed_state_rate_hz: float = 10.0
    battery_rate_hz: float = 2.0
    rate_measure_s: float = 2.0
    arm_in_daemon: bool = True
    force_disarm_on_touchdown: bool = True

    def validate(self) -> list[tuple[str, str]]:
        return [(k, "must be > 0") for k in (
            "connect_timeout_s", "healthy_timeout_s", "command_timeout_s", "position_rate_hz", "attitude_rate_hz",
            "landed_state_rate_hz", "battery_rate_hz", "rate_measure_s") if getattr(self, k) <= 0]
