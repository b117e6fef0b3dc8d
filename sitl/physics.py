"""Airframe physics of the SITL stub: rigid-body translation, first-order attitude and thrust, drag, wind, battery,
and a PX4-like velocity controller.

Frames and units: world = PX4 local NED (m, m/s), body = FRD, ZYX Euler angles (roll φ, pitch θ, yaw ψ, rad).
Translation (specific forces, m/s²):
    a = g e_z − T z_b(φ, θ, ψ) − c_lin v_air − c_quad |v_air| v_air,   v_air = v − w,
with z_b = (cψ sθ cφ + sψ sφ, sψ sθ cφ − cψ sφ, cθ cφ) the body z axis in the world and T the specific thrust.
Attitude: φ, θ follow their setpoints as first-order lags (time constant ``attitude_tau_s``, rate-limited);
yaw rate follows its setpoint with ``yaw_tau_s``; T follows its command with ``thrust_tau_s`` (motor lag).
The velocity controller mirrors PX4's multicopter velocity loop (PID on velocity → acceleration setpoint →
thrust vector with vertical priority and a tilt limit, MPC_*_VEL_*_ACC gains).

Pure Python floats on purpose: one step costs a few microseconds, which keeps the lockstep world ≫ 20× real time.
This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.scenario import VehicleConfig, WindConfig

G_M_S2 = 9.80665


def body_z_axis(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The body FRD z axis expressed in the world NED frame for ZYX Euler angles (rad)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)


def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_world_from_body = Rz(ψ) Ry(θ) Rx(φ) (3×3)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) Hamilton quaternion of the ZYX Euler angles (MAVLink ATTITUDE_QUATERNION order)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of R_world_from_body."""
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Wind:
    """Mean wind plus first-order Gauss–Markov gusts per axis (vertical σ/3), clipped to ``max_m_s`` (world NED).

    Discrete exact update: w_g ← e^(−Δt/τ) w_g + σ √(1 − e^(−2Δt/τ)) n,  n ~ N(0, 1) from the seeded generator.
    """

    def __init__(self, cfg: WindConfig, rng: np.random.Generator):
        self.cfg = cfg
        d = math.radians(cfg.from_deg)
        self.mean = (-cfg.mean_m_s * math.cos(d), -cfg.mean_m_s * math.sin(d), 0.0)
        self._rng = rng
        self._gust = [0.0, 0.0, 0.0]
        self._buf = np.zeros((0, 3))
        self._i = 0
        self.velocity_m_s = self._clip(self.mean)

    def _clip(self, w: tuple[float, float, float]) -> tuple[float, float, float]:
        s = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
        if s > self.cfg.max_m_s and s > 0:
            k = self.cfg.max_m_s / s
            return (w[0] * k, w[1] * k, w[2] * k)
        return w

    def step(self, dt_s: float) -> tuple[float, float, float]:
        c = self.cfg
        if c.gust_std_m_s > 0:
            if self._i >= len(self._buf):
                self._buf = self._rng.standard_normal((4096, 3))
                self._i = 0
            n = self._buf[self._i]
            self._i += 1
            e = math.exp(-dt_s / c.gust_tau_s)
            k = math.sqrt(max(0.0, 1.0 - e * e))
            sig = (c.gust_std_m_s, c.gust_std_m_s, c.gust_std_m_s / 3.0)
            self._gust = [e * g + s * k * float(x) for g, s, x in zip(self._gust, sig, n)]
        m = self.mean
        self.velocity_m_s = self._clip((m[0] + self._gust[0], m[1] + self._gust[1], m[2] + self._gust[2]))
        return self.velocity_m_s


class Battery:
    """Battery drain: current I = I_hover (T/T_hover)^1.5 when armed (0.4 A idle), consumed charge integrates I;
    voltage = cells (3.5 + 0.7 remaining) − I R (R = 0.02 Ω)."""

    def __init__(self, cfg: VehicleConfig):
        self.cfg = cfg
        self.remaining = cfg.initial_battery
        self.consumed_mah = 0.0
        self.current_a = 0.4
        self.voltage_v = self._voltage()

    def _voltage(self) -> float:
        return self.cfg.battery_cells * (3.5 + 0.7 * max(0.0, self.remaining)) - 0.02 * self.current_a

    def step(self, dt_s: float, thrust_ratio: float, armed: bool) -> None:
        self.current_a = self.cfg.hover_current_a * max(0.0, thrust_ratio) ** 1.5 if armed else 0.4
        d = self.current_a * dt_s / 3.6
        self.consumed_mah += d
        self.remaining = max(0.0, self.remaining - d / self.cfg.battery_capacity_mah)
        self.voltage_v = self._voltage()

    def set_remaining(self, remaining: float) -> None:
        self.remaining = min(1.0, max(0.0, remaining))
        self.voltage_v = self._voltage()


@dataclass
class AttitudeThrustCommand:
    """Roll and pitch setpoints (rad), yaw-rate setpoint (rad/s), specific thrust (m/s², along −z_b)."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    thrust_m_s2: float = 0.0


class Airframe:
    """Rigid-body multirotor state (world NED) integrated with semi-implicit Euler (see the module docstring)."""

    ROLL_PITCH_RATE_MAX_RAD_S = math.radians(220.0)

    def __init__(self, cfg: VehicleConfig, position_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0):
        self.cfg = cfg
        self.pos = list(map(float, position_ned_m))
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.roll = 0.0
        self.pitch = 0.0
        self.yaw = float(yaw_rad)
        self.roll_rate = 0.0   # Euler-angle rates, rad/s
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0
        self.thrust = 0.0      # specific thrust, m/s²
        self.thrust_max = cfg.thrust_to_weight * G_M_S2

    @property
    def hover_thrust_ratio(self) -> float:
        return self.thrust / G_M_S2

    def body_rates(self) -> tuple[float, float, float]:
        """Body angular rates (p, q, r) in rad/s from the Euler rates."""
        sr, cr = math.sin(self.roll), math.cos(self.roll)
        sp, cp = math.sin(self.pitch), math.cos(self.pitch)
        p = self.roll_rate - self.yaw_rate * sp
        q = self.pitch_rate * cr + self.yaw_rate * cp * sr
        r = -self.pitch_rate * sr + self.yaw_rate * cp * cr
        return p, q, r

    def step(self, dt_s: float, cmd: AttitudeThrustCommand, wind_ned) -> None:
        c = self.cfg
        k_att = min(1.0, dt_s / c.attitude_tau_s)
        rmax = self.ROLL_PITCH_RATE_MAX_RAD_S * dt_s
        dr = max(-rmax, min(rmax, (cmd.roll_rad - self.roll) * k_att))
        dp = max(-rmax, min(rmax, (cmd.pitch_rad - self.pitch) * k_att))
        self.roll += dr
        self.pitch += dp
        self.roll_rate, self.pitch_rate = dr / dt_s, dp / dt_s
        self.yaw_rate += (cmd.yaw_rate_rad_s - self.yaw_rate) * min(1.0, dt_s / c.yaw_tau_s)
        self.yaw = wrap_pi(self.yaw + self.yaw_rate * dt_s)
        t_cmd = max(0.0, min(self.thrust_max, cmd.thrust_m_s2))
        self.thrust += (t_cmd - self.thrust) * min(1.0, dt_s / c.thrust_tau_s)
        zb = body_z_axis(self.roll, self.pitch, self.yaw)
        va = (self.vel[0] - wind_ned[0], self.vel[1] - wind_ned[1], self.vel[2] - wind_ned[2])
        sa = math.sqrt(va[0] ** 2 + va[1] ** 2 + va[2] ** 2)
        kd = c.drag_lin_1_s + c.drag_quad_1_m * sa
        acc = [-self.thrust * zb[i] - kd * va[i] for i in range(3)]
        acc[2] += G_M_S2
        self.acc = acc
        for i in range(3):
            self.vel[i] += acc[i] * dt_s
            self.pos[i] += self.vel[i] * dt_s


class VelocityController:
    """PX4-like velocity loop: velocity setpoint (world NED, m/s) + yaw-rate setpoint → attitude/thrust command.

    acc_sp = K_P (v_sp − v) + K_I ∫(v_sp − v) dt − K_D a, horizontal gains MPC_XY_VEL_{P,I,D}_ACC = 1.8/0.4/0.2,
    vertical MPC_Z_VEL_{P,I,D}_ACC = 4.0/2.0/0.0; thrust vector F = g e_z − acc_sp … expressed as the specific
    thrust the body must produce: T z_b = g e_z − acc_sp, vertical priority, horizontal part limited so the tilt
    stays ≤ tilt_max; integrators frozen while saturated (anti-windup).  Yaw rate passes through (clipped).
    """

    def __init__(self, cfg: VehicleConfig, tilt_max_rad: float | None = None):
        self.cfg = cfg
        self.tilt_max = tilt_max_rad if tilt_max_rad is not None else math.radians(cfg.tilt_max_deg)
        self.kp = (1.8, 1.8, 4.0)
        self.ki = (0.4, 0.4, 2.0)
        self.kd = (0.2, 0.2, 0.0)
        self.thrust_max = cfg.thrust_to_weight * G_M_S2
        self.reset()

    def reset(self) -> None:
        self.integ = [0.0, 0.0, 0.0]

    def update(self, dt_s: float, v_sp, v, a, yaw_rad: float, yaw_rate_sp: float,
               acc_ff=(0.0, 0.0, 0.0)) -> AttitudeThrustCommand:
        err = [v_sp[i] - v[i] for i in range(3)]
        acc = [self.kp[i] * err[i] + self.ki[i] * self.integ[i] - self.kd[i] * a[i] + acc_ff[i] for i in range(3)]
        # Specific thrust vector that the rotors must produce (pointing up = −z): f = acc − g e_z.
        fx, fy, fz = acc[0], acc[1], acc[2] - G_M_S2
        up = max(0.1 * G_M_S2, min(self.thrust_max * math.cos(self.tilt_max), -fz))  # vertical priority
        lim_h = up * math.tan(self.tilt_max)
        lim_h = min(lim_h, math.sqrt(max(0.0, self.thrust_max ** 2 - up ** 2)))
        h = math.hypot(fx, fy)
        sat_h = h > lim_h
        if sat_h:
            fx, fy = fx * lim_h / h, fy * lim_h / h
        sat_z = (-fz) != up
        for i, sat in ((0, sat_h), (1, sat_h), (2, sat_z)):
            if not sat or err[i] * self.integ[i] < 0:
                self.integ[i] = max(-5.0, min(5.0, self.integ[i] + err[i] * dt_s))
        thrust = math.sqrt(fx * fx + fy * fy + up * up)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        fxh = cy * fx + sy * fy
        fyh = -sy * fx + cy * fy
        # Body z axis = −f/|f|, in the heading frame (sθcφ, −sφ, cθcφ)  ⇒  φ = asin(f_yh/|f|), θ = atan2(−f_xh, up).
        roll = math.asin(max(-1.0, min(1.0, fyh / thrust)))
        pitch = math.atan2(-fxh, up)
        return AttitudeThrustCommand(roll, pitch, max(-3.0, min(3.0, yaw_rate_sp)), thrust)
