"""Airframe physics of the SITL stub and the vehicle as PX4 flies it: PX4's multicopter velocity loop, attitude
and rate loops on PX4's SIH quadrotor (drag, wind, battery).

Frames and units: world = PX4 local NED (m, m/s), body = FRD, ZYX Euler angles (roll φ, pitch θ, yaw ψ, rad).
Translation (specific forces, m/s², SIH's equations of motion with its linear drag, plus an optional quadratic term):
    a = g e_z − T z_b(φ, θ, ψ) − c_lin v_air − c_quad |v_air| v_air,   v_air = v − w,
with z_b = (cψ sθ cφ + sψ sφ, sψ sθ cφ − cψ sφ, cθ cφ) the body z axis in the world and T the specific thrust.

Velocity loop (:class:`VelocityController`, PX4 mc_pos_control PositionControl with a NaN position setpoint, i.e.
offboard velocity control — no smoothing or jerk limit sits between the MAVLink setpoint and this loop):
    a_sp = K_P (v_sp − v) + ∫K_I (v_sp − v) dt − K_D v̇_f + a_ff     (v̇_f: v̇ low-passed at MPC_VELD_LP)
    body z from (−a_sp,x, −a_sp,y, g) tilted at most MPC_TILTMAX_AIR; collective thrust (fraction of full) =
    (a_sp,z h/g − h)/cos(tilt) with h the hover thrust (PX4's hover-thrust estimate, converged to the truth);
    thrust limits MPC_THR_MIN/MAX, vertical priority keeping MPC_THR_XY_MARG horizontally, vertical anti-windup
    (integration stops while saturated), horizontal tracking anti-windup (error − 2/K_P · (a_sp − a_limited)),
    vertical integral bounded by g.  Vertical feedback as PX4's mc_pos_control: while a vertical velocity is
    demanded (v_sp,z ≠ 0) the loop feeds back w·z_deriv + (1 − w)·v_z, w = min(|v_sp,z| / MPC_LAND_SPEED, 1), with
    z_deriv the estimator's height rate; in the stub z_deriv = v_z (``height_rate_offset_m_s`` = 0) unless a replay
    of a real flight supplies the real estimator's z_deriv − v_z.
Attitude (:class:`Airframe`, PX4 mc_att_control + mc_rate_control on SIH's rigid body): rate setpoint
ω_sp = MC_ROLL_P (φ_sp − φ) (pitch alike) limited to MC_ROLLRATE_MAX; the closed rate loop as a first-order lag
(``rate_tau_s``); the yaw rate follows its setpoint (offboard yaw rate is a feed-forward, the yaw setpoint tracks
the current heading) through the yaw-torque low-pass MC_YAW_TQ_CUTOFF and ``yaw_rate_tau_s``; T follows its command with the motor lag SIH_T_TAU.
Angular rates are Euler-angle rates (the small-tilt approximation of the body rates).

Mismatch knobs (VehicleConfig.response_gain_scale, response_time_scale, extra_dead_time_s) act on the setpoints
the vehicle receives and on the loop's time scale: see :class:`VelocityController`.

Pure Python floats on purpose: one step costs a few microseconds, which keeps the lockstep world ≫ 20× real time.
This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import math
from collections import deque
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
        self._buf: list = []
        self._i = 0
        self._gust_coef: tuple[float, float, float, float] | None = None  # (Δt, e^(−Δt/τ), σ√(1−e²), σ_z√(1−e²))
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
                self._buf = self._rng.standard_normal((4096, 3)).tolist()  # the same draws, as floats
                self._i = 0
            n0, n1, n2 = self._buf[self._i]
            self._i += 1
            coef = self._gust_coef
            if coef is None or coef[0] != dt_s:
                e = math.exp(-dt_s / c.gust_tau_s)
                k = math.sqrt(max(0.0, 1.0 - e * e))
                coef = self._gust_coef = (dt_s, e, c.gust_std_m_s * k, (c.gust_std_m_s / 3.0) * k)
            _, e, sk, sk_z = coef
            g0, g1, g2 = self._gust
            self._gust = [e * g0 + sk * n0, e * g1 + sk * n1, e * g2 + sk_z * n2]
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
    """Rigid-body multirotor state (world NED) with PX4's attitude and rate loops, integrated with semi-implicit
    Euler (see the module docstring).  ``response_time_scale`` stretches the attitude, rate and motor dynamics."""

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
        s = cfg.response_time_scale
        self._k_att = cfg.attitude_p_1_s / s
        self._rate_max = math.radians(cfg.rate_max_deg_s)
        self._tau_rate = cfg.rate_tau_s * s
        self._tau_yaw = cfg.yaw_rate_tau_s * s
        self._tau_yaw_tq = s / (2.0 * math.pi * cfg.yaw_torque_cutoff_hz)
        self._tau_thrust = cfg.thrust_tau_s * s
        self._yaw_cmd_f = 0.0          # yaw-rate command after the yaw-torque low-pass
        self._yaw_rate_out = 0.0       # the yaw rate this model wrote last (another writer → re-seed the filter)
        self._gains_dt: tuple | None = None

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

    def _gains(self, dt_s: float) -> tuple:
        """The first-order lag factors of one step of ``dt_s`` (rate, yaw-torque, yaw-rate, thrust; each ≤ 1),
        cached while the step repeats."""
        g = self._gains_dt
        if g is None or g[0] != dt_s:
            k_rate = dt_s / self._tau_rate
            k_t = dt_s / self._tau_thrust
            g = self._gains_dt = (dt_s, 1.0 if k_rate > 1.0 else k_rate, min(1.0, dt_s / self._tau_yaw_tq),
                                  min(1.0, dt_s / self._tau_yaw), 1.0 if k_t > 1.0 else k_t)
        return g

    def step(self, dt_s: float, cmd: AttitudeThrustCommand, wind_ned) -> None:
        c = self.cfg
        rmax, k_att = self._rate_max, self._k_att
        _, k_rate, k_yaw_tq, k_yaw, k_t = self._gains_dt if self._gains_dt is not None and \
            self._gains_dt[0] == dt_s else self._gains(dt_s)
        p_sp = k_att * (cmd.roll_rad - self.roll)
        q_sp = k_att * (cmd.pitch_rad - self.pitch)
        p_sp = rmax if p_sp > rmax else (-rmax if p_sp < -rmax else p_sp)
        q_sp = rmax if q_sp > rmax else (-rmax if q_sp < -rmax else q_sp)
        self.roll_rate += (p_sp - self.roll_rate) * k_rate
        self.pitch_rate += (q_sp - self.pitch_rate) * k_rate
        roll = self.roll = self.roll + self.roll_rate * dt_s
        pitch = self.pitch = self.pitch + self.pitch_rate * dt_s
        if self.yaw_rate != self._yaw_rate_out:            # the deck contact moved the airframe meanwhile
            self._yaw_cmd_f = self.yaw_rate
        self._yaw_cmd_f += (cmd.yaw_rate_rad_s - self._yaw_cmd_f) * k_yaw_tq
        self.yaw_rate += (self._yaw_cmd_f - self.yaw_rate) * k_yaw
        self._yaw_rate_out = self.yaw_rate
        yaw = self.yaw = (self.yaw + self.yaw_rate * dt_s + math.pi) % (2.0 * math.pi) - math.pi  # wrap_pi
        t_cmd = cmd.thrust_m_s2
        t_cmd = self.thrust_max if t_cmd > self.thrust_max else (0.0 if t_cmd < 0.0 else t_cmd)
        thrust = self.thrust = self.thrust + (t_cmd - self.thrust) * k_t
        cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
        vel, pos = self.vel, self.pos
        vax, vay, vaz = vel[0] - wind_ned[0], vel[1] - wind_ned[1], vel[2] - wind_ned[2]
        kd = c.drag_lin_1_s
        if c.drag_quad_1_m:
            kd += c.drag_quad_1_m * math.sqrt(vax * vax + vay * vay + vaz * vaz)
        # a = g e_z − T z_b − k_d v_air, z_b = body z axis in the world (see body_z_axis)
        ax = -thrust * (cy * sp * cr + sy * sr) - kd * vax
        ay = -thrust * (sy * sp * cr - cy * sr) - kd * vay
        az = G_M_S2 - thrust * (cp * cr) - kd * vaz
        self.acc = [ax, ay, az]
        vel[0] += ax * dt_s
        vel[1] += ay * dt_s
        vel[2] += az * dt_s
        pos[0] += vel[0] * dt_s
        pos[1] += vel[1] * dt_s
        pos[2] += vel[2] * dt_s


class VelocityController:
    """PX4's multicopter velocity loop (offboard velocity + yaw-rate setpoints): velocity setpoint (world NED, m/s)
    + yaw-rate setpoint (rad/s) → attitude setpoint + specific thrust (see the module docstring for the equations;
    gains and limits from :class:`sitl.scenario.VehicleConfig`, PX4 names there).

    Setpoint path: a received setpoint is multiplied by ``response_gain_scale`` and delayed by
    ``setpoint_latency_s + extra_dead_time_s`` (a transport delay on the controller's own clock) before it reaches
    the PID.  ``response_time_scale`` = s time-scales the closed loop: K_P/s, K_I/s², the derivative filter's
    cut-off /s, the latency ×s (and the airframe's lags, see :class:`Airframe`); since the drag is physical, the
    controller adds c_lin (1 − 1/s) v so that the still-air dynamics (1 + K_D) v̇ = K_P e + K_I ∫e − c_lin v become
    exactly those of y(t/s).
    """

    def __init__(self, cfg: VehicleConfig, tilt_max_rad: float | None = None, land_speed_m_s: float = 0.7):
        self.cfg = cfg
        self.land_speed_m_s = land_speed_m_s                  # MPC_LAND_SPEED: the z-feedback blend's full-weight speed
        self.tilt_max = tilt_max_rad if tilt_max_rad is not None else math.radians(cfg.tilt_max_deg)
        s = cfg.response_time_scale
        self.kp = (cfg.vel_xy_p_acc_1_s / s, cfg.vel_xy_p_acc_1_s / s, cfg.vel_z_p_acc_1_s / s)
        self.ki = (cfg.vel_xy_i_acc_1_s2 / s ** 2, cfg.vel_xy_i_acc_1_s2 / s ** 2, cfg.vel_z_i_acc_1_s2 / s ** 2)
        self.kd = (cfg.vel_xy_d_acc, cfg.vel_xy_d_acc, cfg.vel_z_d_acc)
        self._drag_comp = cfg.drag_lin_1_s * (1.0 - 1.0 / s)
        self._deriv_tau_s = s / (2.0 * math.pi * cfg.vel_deriv_lp_hz)
        self.thrust_max = cfg.thrust_to_weight * G_M_S2
        self._kf: tuple[float, float] | None = None           # (Δt, the derivative low-pass factor at Δt)
        self.hover = G_M_S2 / self.thrust_max                 # hover thrust (fraction of full)
        self.delay_s = cfg.setpoint_latency_s * s + cfg.extra_dead_time_s
        self.est_delay_xy_s = cfg.vel_estimate_delay_xy_s * s
        self.est_delay_z_s = cfg.vel_estimate_delay_z_s * s
        self.gain = cfg.response_gain_scale
        self._cos_tilt, self._sin_tilt = math.cos(self.tilt_max), math.sin(self.tilt_max)
        self._thr_min, self._thr_max = cfg.thr_min_frac, cfg.thr_max_frac
        self._thr_xy_marg = cfg.thr_xy_margin_frac
        self.reset()

    def reset(self) -> None:
        self.integ = [0.0, 0.0, 0.0]                          # velocity-loop integral, m/s²
        self._v_prev = None
        self._vdot = [0.0, 0.0, 0.0]
        self._clock_s = 0.0
        self._queue: deque = deque()
        self._vq_xy: deque = deque()
        self._vq_z: deque = deque()
        self.velocity_estimate = None                         # the estimator's velocity at the last update (NED m/s)
        # EKF2's height-rate output (vehicle_local_position.z_deriv, the derivative of its height estimate) minus
        # its vertical velocity (vz), m/s.  In the stub both come from the same truth, so 0; a replay of a recorded
        # flight sets it from the recording (their difference is the real estimator's, not a function of setpoints).
        self.height_rate_offset_m_s = 0.0
        self.vz_feedback = None                               # the vertical velocity the loop fed back last (m/s)

    @staticmethod
    def _delay_line(q: deque, now: float, delay: float, value):
        """Push ``value`` at ``now``; return the newest value at least ``delay`` old (the oldest one at first)."""
        q.append((now, value))
        due = now - delay + 1e-12
        while len(q) > 1 and q[1][0] <= due:
            q.popleft()
        return q[0][1]

    def _estimate(self, v) -> tuple[float, float, float]:
        """The estimator's velocity: the truth ``est_delay_xy_s`` (horizontal) / ``est_delay_z_s`` (vertical) ago."""
        dxy, dz = self.est_delay_xy_s, self.est_delay_z_s
        vxy = self._delay_line(self._vq_xy, self._clock_s, dxy, (v[0], v[1])) if dxy > 0.0 else (v[0], v[1])
        vz = self._delay_line(self._vq_z, self._clock_s, dz, v[2]) if dz > 0.0 else v[2]
        return (vxy[0], vxy[1], vz)

    def _delayed(self, v_sp, yaw_rate_sp: float):
        """The setpoint as the PID sees it: scaled by the gain knob, ``delay_s`` old (the oldest one at first)."""
        g = self.gain
        sp = (v_sp[0] * g, v_sp[1] * g, v_sp[2] * g, yaw_rate_sp * g)
        if self.delay_s <= 0.0:
            return sp
        return self._delay_line(self._queue, self._clock_s, self.delay_s, sp)

    def update(self, dt_s: float, v_sp, v, a, yaw_rad: float, yaw_rate_sp: float,
               acc_ff=(0.0, 0.0, 0.0)) -> AttitudeThrustCommand:
        """One control step of ``dt_s``: v_sp, v (world NED, m/s), a (unused: PX4 differentiates its velocity
        estimate), yaw (rad), yaw-rate setpoint (rad/s), acceleration feed-forward (m/s²)."""
        now = self._clock_s = self._clock_s + dt_s
        # the setpoint and the estimate through their delay lines (_delayed, _estimate, written out)
        g = self.gain
        sp = (v_sp[0] * g, v_sp[1] * g, v_sp[2] * g, yaw_rate_sp * g)
        if self.delay_s > 0.0:
            q = self._queue
            q.append((now, sp))
            due = now - self.delay_s + 1e-12
            while len(q) > 1 and q[1][0] <= due:
                q.popleft()
            sp = q[0][1]
        vx_sp, vy_sp, vz_sp, r_sp = sp
        dxy, dz = self.est_delay_xy_s, self.est_delay_z_s
        if dxy > 0.0:
            q = self._vq_xy
            q.append((now, (v[0], v[1])))
            due = now - dxy + 1e-12
            while len(q) > 1 and q[1][0] <= due:
                q.popleft()
            vx, vy = q[0][1]
        else:
            vx, vy = v[0], v[1]
        if dz > 0.0:
            q = self._vq_z
            q.append((now, v[2]))
            due = now - dz + 1e-12
            while len(q) > 1 and q[1][0] <= due:
                q.popleft()
            vz = q[0][1]
        else:
            vz = v[2]
        self.velocity_estimate = (vx, vy, vz)
        # Velocity derivative for the D term: finite difference, first-order low-pass (MPC_VELD_LP).
        vp, vd = self._v_prev, self._vdot
        if vp is not None:
            kf = self._kf
            if kf is None or kf[0] != dt_s:
                kf = self._kf = (dt_s, dt_s / (self._deriv_tau_s + dt_s))
            kf = kf[1]
            vd[0] += ((vx - vp[0]) / dt_s - vd[0]) * kf
            vd[1] += ((vy - vp[1]) / dt_s - vd[1]) * kf
            vd[2] += ((vz - vp[2]) / dt_s - vd[2]) * kf
        self._v_prev = (vx, vy, vz)
        # PX4 mc_pos_control: while a vertical velocity is demanded (|v_sp,z| > 0, no altitude setpoint) the loop
        # feeds back the height-rate output z_deriv instead of vz, blended in over the landing-speed range:
        # v_fb,z = w z_deriv + (1 − w) vz,  w = min(|v_sp,z| / MPC_LAND_SPEED, 1).
        vz_fb = vz
        if vz_sp != 0.0 and self.height_rate_offset_m_s != 0.0:
            w = abs(vz_sp) / self.land_speed_m_s
            vz_fb = vz + (1.0 if w > 1.0 else w) * self.height_rate_offset_m_s
        self.vz_feedback = vz_fb
        kp, ki, kd, integ = self.kp, self.ki, self.kd, self.integ
        ex, ey, ez = vx_sp - vx, vy_sp - vy, vz_sp - vz_fb
        dc = self._drag_comp
        ax = kp[0] * ex + integ[0] - kd[0] * vd[0] + acc_ff[0] + dc * vx
        ay = kp[1] * ey + integ[1] - kd[1] * vd[1] + acc_ff[1] + dc * vy
        az = kp[2] * ez + integ[2] - kd[2] * vd[2] + acc_ff[2] + dc * vz
        g, h = G_M_S2, self.hover
        # Attitude from the horizontal acceleration assuming 1 g vertically, tilt-limited (PX4 limitTilt).
        n = math.sqrt(ax * ax + ay * ay + g * g)
        bx, by, bz = -ax / n, -ay / n, g / n
        if bz < self._cos_tilt:
            hn = math.sqrt(bx * bx + by * by)
            st = self._sin_tilt
            bx, by, bz = bx / hn * st, by / hn * st, self._cos_tilt
        thr_min, thr_max = self._thr_min, self._thr_max
        # Collective thrust (fraction, NED: negative = up) projected on the planned body z, at least MPC_THR_MIN.
        coll = (az * h / g - h) / bz
        if coll > -thr_min:
            coll = -thr_min
        tx, ty, tz = bx * coll, by * coll, bz * coll
        if (tz >= -thr_min and ez >= 0.0) or (tz <= -thr_max and ez <= 0.0):
            ez = 0.0                                          # vertical anti-windup
        # Vertical priority, keeping a horizontal margin.
        txy = math.sqrt(tx * tx + ty * ty)
        alloc_h = txy if txy < self._thr_xy_marg else self._thr_xy_marg
        tz_lim = -math.sqrt(max(0.0, thr_max * thr_max - alloc_h * alloc_h))
        if tz < tz_lim:
            tz = tz_lim
        txy_max = math.sqrt(max(0.0, thr_max * thr_max - tz * tz))
        if txy > txy_max:
            tx, ty = tx / txy * txy_max, ty / txy * txy_max
        # Horizontal tracking anti-windup: the integral unwinds what saturation cut off.
        arw = 2.0 / kp[0]
        ex -= arw * (ax - tx * g / h)
        ey -= arw * (ay - ty * g / h)
        integ[0] += ex * ki[0] * dt_s
        integ[1] += ey * ki[1] * dt_s
        iz = integ[2] + ez * ki[2] * dt_s
        integ[2] = g if iz > g else (-g if iz < -g else iz)
        # Specific thrust vector the rotors produce (m/s², NED) → attitude setpoint at the current heading.
        tm = self.thrust_max
        fx, fy, fz = tx * tm, ty * tm, tz * tm
        thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        fxh = cy * fx + sy * fy
        fyh = -sy * fx + cy * fy
        # Body z axis = −f/|f|, in the heading frame (sθcφ, −sφ, cθcφ)  ⇒  φ = asin(f_yh/|f|), θ = atan2(−f_xh, up).
        sphi = fyh / thrust
        roll = math.asin(1.0 if sphi > 1.0 else (-1.0 if sphi < -1.0 else sphi))
        pitch = math.atan2(-fxh, -fz)
        r = 3.5 if r_sp > 3.5 else (-3.5 if r_sp < -3.5 else r_sp)
        return AttitudeThrustCommand(roll, pitch, r, thrust)
