"""Messages that flow between stages: frozen dataclasses, units in field names.

Frames: world = PX4 local NED (x north, y east, z down), body = FRD, camera = OpenCV (x right, y down,
z out of the lens).  Angles in radians.  Every message carries the time it *describes* (``t_s``: frame capture
or FC sample time) on the daemon's monotonic clock, in seconds.

Append new message types at the end; do not change the meaning of an existing field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def deck_tilt_rad(roll_rad, pitch_rad):
    """Angle between the pad normal and the vertical for pad roll b4 and pitch b5 (ZYX, radians; DESIGN.md §2).

    The pad normal in NED is the third column of R = Rz(ψ) Ry(b5) Rx(b4):
    n = (·, ·, cos b5 cos b4) with a horizontal part of length ‖(sin b5 cos b4, sin b4)‖ (independent of ψ), so
    tilt = atan2(‖(sin b5 cos b4, sin b4)‖, cos b5 cos b4) — the same angle as arccos(cos b4 cos b5), without the
    loss of precision of arccos near zero tilt (where landings happen).  Scalars give a float, arrays an array."""
    r = np.asarray(roll_rad, dtype=float)
    p = np.asarray(pitch_rad, dtype=float)
    cr = np.cos(r)
    tilt = np.arctan2(np.hypot(np.sin(p) * cr, np.sin(r)), np.cos(p) * cr)
    return float(tilt) if tilt.ndim == 0 else tilt


@dataclass(frozen=True)
class DeckObservation:
    """One observation of the deck attitude: roll b4 and pitch b5 of the pad relative to the world horizontal.

    ``heave_m`` is the deck height (NED z of the pad centre, metres, down positive) when known, else NaN.
    A NaN roll or pitch marks a missing observation (dropped frame) and is skipped by the estimators.
    """

    t_s: float
    roll_rad: float
    pitch_rad: float
    heave_m: float = float("nan")


@dataclass(frozen=True)
class DeckForecast:
    """Deck-tilt forecast on a uniform grid ``t_s[k] = t0_s + k * step_s``, k = 0..n-1 (paper eq. 12).

    ``*_var_rad2`` is the forecast variance per step.  ``ready`` is the readiness criterion of the forecaster
    at ``t0_s`` (see the forecaster's docs); the MPC switches J2 on only when it is true.

    Measured quality (:mod:`companion.pipeline.forecast_quality`; producers without it leave the defaults):
    ``*_sigma_rad`` the calibrated 1σ per step (the model's σ scaled by the measured error/σ ratio, so that
    about 68 % of outcomes fall within it); ``trusted_horizon_s`` how far ahead the forecast's measured nRMSE is
    acceptable (0 = nowhere); ``landing_mode`` the landing it supports — ``forecast`` (J2 over the whole
    descent), ``window`` (descend only when ``window_now``), ``tilt_agnostic`` or ``abort`` (the configured
    fallback), "" when not measured — with ``landing_mode_reason``; ``window_now``: the tilt bound at the
    touchdown time (``window_sigma_k`` calibrated σ) is below the window threshold; ``window_precision`` /
    ``window_recall`` the measured share of predicted windows that were true / of true windows predicted
    (NaN until measured), ``window_predicted`` over how many scored predicted-window instants; ``quality_measured``: at least ``quality_min_scored_s`` of forecasts have been scored
    at the touchdown horizon (before that the mode is the fallback by default, not a measured verdict).
    """

    t0_s: float
    step_s: float
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    roll_var_rad2: np.ndarray
    pitch_var_rad2: np.ndarray
    ready: bool
    model: str = ""
    heave_m: np.ndarray | None = None
    roll_sigma_rad: np.ndarray | None = None
    pitch_sigma_rad: np.ndarray | None = None
    trusted_horizon_s: float = 0.0
    landing_mode: str = ""
    landing_mode_reason: str = ""
    window_now: bool = False
    window_precision: float = float("nan")
    window_recall: float = float("nan")
    window_predicted: int = 0
    quality_measured: bool = False

    @property
    def t_s(self) -> np.ndarray:
        return self.t0_s + self.step_s * np.arange(len(self.roll_rad))

    @property
    def tilt_rad(self) -> np.ndarray:
        """Angle between the pad normal and the vertical per step (:func:`deck_tilt_rad`)."""
        return deck_tilt_rad(self.roll_rad, self.pitch_rad)


@dataclass(frozen=True)
class VehicleState:
    """Vehicle state in the world frame at ``t_s``: position, velocity, acceleration (NED) and attitude.

    ``attitude_q`` is the body-FRD → NED rotation as a unit quaternion (w, x, y, z).
    """

    t_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    acceleration_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0
    fc_time_boot_ms: int | None = None

    @property
    def yaw_rad(self) -> float:
        w, x, y, z = self.attitude_q
        return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


@dataclass(frozen=True)
class TagDetection:
    """One tag found in one frame: id, its four corners in pixels (OpenCV convention, pixel centres at
    integer coordinates, order: the tag's own corner order), and the detector's decision margin."""

    tag_id: int
    corners_px: np.ndarray
    decision_margin: float = 0.0


@dataclass(frozen=True)
class DeckPose:
    """Pose of the pad in the world (NED) at the capture time ``t_s`` of the frame it was measured in.

    Position of the pad centre in metres; roll/pitch/yaw (ZYX) of the pad frame relative to NED in radians;
    ``tilt_rad`` = :func:`deck_tilt_rad` (roll, pitch).  ``sigma_*`` are 1-σ uncertainties.
    """

    t_s: float
    position_ned_m: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    tilt_rad: float
    reprojection_error_px: float = float("nan")
    sigma_tilt_rad: float = float("nan")
    sigma_position_m: float = float("nan")
    tag_ids: tuple[int, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Setpoint:
    """What the daemon commands: NED velocity and yaw rate (SET_POSITION_TARGET_LOCAL_NED, type_mask 0x05C7)."""

    t_s: float
    velocity_ned_m_s: tuple[float, float, float]
    yaw_rate_rad_s: float

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.velocity_ned_m_s)) and np.isfinite(self.yaw_rate_rad_s))


@dataclass(frozen=True)
class FlightControllerStatus:
    """What the flight controller reports about itself at ``t_s`` (daemon monotonic clock, seconds).

    ``flight_mode``: PX4 mode name decoded from HEARTBEAT.custom_mode (``OFFBOARD``, ``HOLD``, ``POSCTL``,
    ``ALTCTL``, ``MANUAL``, ``LAND``, ``RTL``, ``TAKEOFF``, ``MISSION``, ... or ``UNKNOWN``).
    ``landed_state``: EXTENDED_SYS_STATE.landed_state (0 undefined, 1 on ground, 2 in air, 3 taking off,
    4 landing).  ``battery_fraction``: remaining charge in [0, 1], NaN when unknown.
    ``thrust_fraction``: collective thrust in [0, 1] when known, else NaN.
    """

    t_s: float
    armed: bool
    flight_mode: str
    landed_state: int = 0
    battery_fraction: float = float("nan")
    connected: bool = True
    thrust_fraction: float = float("nan")
    fc_time_boot_ms: int | None = None
