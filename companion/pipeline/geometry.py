"""Camera → body → world: the deck pose in PX4 local NED at each frame's capture time (DESIGN.md §2).

Pure stage.  Chain of rigid transforms (X_a = R_a_b · X_b + t_a_b):

    X_cam   = R_cam_pad · X_pad + t_cam_pad                       (pose.py)
    X_body  = R_body_cam · X_cam + t_body_cam                     (extrinsics, config ``camera.extrinsic_*``)
    X_world = R_world_body(t_c) · X_body + p_world_body(t_c)      (vehicle attitude and position at capture time)

so R_world_pad = R_world_body · R_body_cam · R_cam_pad and p_pad = p_body + R_world_body (t_body_cam +
R_body_cam t_cam_pad).  The deck's roll b4, pitch b5 and yaw are the ZYX Euler angles of R_world_pad
(R = Rz(yaw) Ry(pitch) Rx(roll)); tilt = arccos(cos b4 · cos b5) = arccos(R_world_pad[2, 2]).

The vehicle pose at the capture time t_c is interpolated between the two telemetry samples around it
(:func:`interpolate_vehicle`: linear in position, slerp in attitude) — never the latest sample: at 0.3 rad/s of
vehicle roll a 30 ms lag would put 0.5° of error straight into the deck tilt.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.messages import DeckPose, VehicleState


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    pitch = -math.asin(float(np.clip(R[2, 0], -1.0, 1.0)))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of the unit quaternion (w, x, y, z) (body → world for VehicleState.attitude_q)."""
    w, x, y, z = np.asarray(q, float) / max(float(np.linalg.norm(q)), 1e-12)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def slerp(q0: Sequence[float], q1: Sequence[float], u: float) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions (w, x, y, z), u ∈ [0, 1]."""
    a = np.asarray(q0, float) / np.linalg.norm(q0)
    b = np.asarray(q1, float) / np.linalg.norm(q1)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
        return q / np.linalg.norm(q)
    th = math.acos(min(d, 1.0))
    return (math.sin((1 - u) * th) * a + math.sin(u * th) * b) / math.sin(th)


@dataclass(frozen=True)
class Extrinsics:
    """Camera pose on the airframe: X_body = R_body_cam · X_cam + t_body_cam_m (body FRD, metres)."""

    R_body_cam: np.ndarray
    t_body_cam_m: np.ndarray

    @classmethod
    def from_config(cls, translation_m: Sequence[float], rpy_deg: Sequence[float]) -> "Extrinsics":
        r, p, y = (math.radians(float(a)) for a in rpy_deg)
        return cls(rpy_to_matrix(r, p, y), np.asarray(translation_m, float).reshape(3))


@dataclass(frozen=True)
class VehiclePose:
    """Vehicle position (NED m) and attitude (body FRD → NED) at one instant."""

    t_s: float
    position_ned_m: np.ndarray
    R_world_body: np.ndarray


def interpolate_vehicle(states: Sequence[VehicleState], t_s: float, max_extrapolation_s: float = 0.2) -> VehiclePose | None:
    """Vehicle pose at ``t_s`` from time-sorted telemetry: linear position, slerp attitude between the samples
    around ``t_s``.  Outside the record, position is extrapolated with the nearest sample's velocity and the
    attitude held, up to ``max_extrapolation_s``; beyond that (or with no samples) None."""
    if not states:
        return None
    times = [s.t_s for s in states]
    i = bisect.bisect_right(times, t_s)
    if i == 0 or i == len(states):
        s = states[0] if i == 0 else states[-1]
        dt = t_s - s.t_s
        if abs(dt) > max_extrapolation_s:
            return None
        p = np.asarray(s.position_ned_m, float) + np.asarray(s.velocity_ned_m_s, float) * dt
        return VehiclePose(t_s, p, quat_to_matrix(s.attitude_q))
    a, b = states[i - 1], states[i]
    span = b.t_s - a.t_s
    u = 0.0 if span <= 0 else (t_s - a.t_s) / span
    p = (1 - u) * np.asarray(a.position_ned_m, float) + u * np.asarray(b.position_ned_m, float)
    q = slerp(a.attitude_q, b.attitude_q, u)
    return VehiclePose(t_s, p, quat_to_matrix(q))


def level_pad_normal_cam(extr: Extrinsics, R_world_body: np.ndarray) -> np.ndarray:
    """Normal (into the deck, +z down) of a level deck in camera coordinates: the IPPE continuity prior."""
    return (extr.R_body_cam.T @ np.asarray(R_world_body).T @ np.array([0.0, 0.0, 1.0]))


def deck_pose_world(t_s: float, R_cam_pad: np.ndarray, t_cam_pad: np.ndarray, extr: Extrinsics,
                    vehicle: VehiclePose, *, reprojection_error_px: float = float("nan"),
                    sigma_tilt_rad: float = float("nan"), sigma_position_m: float = float("nan"),
                    tag_ids: tuple[int, ...] = ()) -> DeckPose:
    """The deck pose in NED at capture time ``t_s`` (see the module docstring for the chain)."""
    R_wb = np.asarray(vehicle.R_world_body, float)
    R_world_pad = R_wb @ extr.R_body_cam @ np.asarray(R_cam_pad, float)
    p = np.asarray(vehicle.position_ned_m, float) + R_wb @ (
        extr.t_body_cam_m + extr.R_body_cam @ np.asarray(t_cam_pad, float).reshape(3))
    roll, pitch, yaw = matrix_to_rpy(R_world_pad)
    # Angle between the pad normal and the vertical; atan2 form keeps precision near zero tilt (acos does not).
    tilt = math.atan2(math.hypot(float(R_world_pad[2, 0]), float(R_world_pad[2, 1])), float(R_world_pad[2, 2]))
    return DeckPose(t_s=float(t_s), position_ned_m=(float(p[0]), float(p[1]), float(p[2])), roll_rad=roll,
                    pitch_rad=pitch, yaw_rad=yaw, tilt_rad=tilt, reprojection_error_px=float(reprojection_error_px),
                    sigma_tilt_rad=float(sigma_tilt_rad), sigma_position_m=float(sigma_position_m),
                    tag_ids=tuple(tag_ids))


def still_level_vehicle(t_s: float) -> VehiclePose:
    """The vehicle pose assumed without telemetry: at the NED origin, level, heading north."""
    return VehiclePose(t_s, np.zeros(3), np.eye(3))
