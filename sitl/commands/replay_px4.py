"""`companion-sitl replay-px4`: replay a real PX4 SITL recording's velocity / yaw-rate setpoints through the stub's
vehicle and compare the responses, per axis and segment.

    companion-sitl replay-px4 [--input ../shared/data/px4-sih/px4_sih_velocity_steps.csv] [--json]
                              [--vehicle response_time_scale=2.0 ...]

The recording (see its README) holds PX4's own velocity estimate (``pos`` rows, LOCAL_POSITION_NED, world NED m/s),
its body yaw rate (``att`` rows, ATTITUDE yawspeed, rad/s) and the setpoints sent to it (``sp`` rows, vx/vy/vz NED
m/s + yaw rate, 20 Hz).  The stub (a lockstep :class:`sitl.world.World`, calm sea, no wind, starting in a hover at
PX4's position when its ``hold`` segment began) receives the same setpoints at the same instants (shifted by
``--setpoint-lag-s``: the recorded send times sit that much ahead of PX4's reception) and is sampled at PX4's
telemetry instants (velocity: the stub autopilot's velocity estimate — what its velocity loop feeds back, as
PX4's LOCAL_POSITION_NED carries EKF2's; yaw rate: the body rate, as ATTITUDE's gyro rate).

Per step segment, on the axis that stepped (response y normalised by the step Δ: y_n = (y − y₀)/Δ, y₀ the mean over
the 0.3 s before the step, smoothed by a centred 5-sample moving average):
- ``rise63_s``: first time after the step at which y_n ≥ 0.63 (63 % of the commanded step);
- ``dead_s``, ``K``, ``tau_s``: first-order-plus-dead-time fit y_n = K (1 − e^(−(t−θ)/τ)) for t > θ over the step;
- ``overshoot``: max(0, max y_n − 1) (fraction of the step); ``steady``: mean y_n over the step's last second;
- ``rmse_m_s`` (rad/s for yaw): RMS of stub − PX4 on that axis over the step and the zero segment after it, also
  as a fraction of |Δ| (``rmse_frac``);
- ``px4_attitude_consistency_m_s`` (column "PX4 est gap", m/s), a check of the recording, not of the stub.
  Horizontal steps: the largest gap over the step between PX4's reported velocity and the velocity its own reported
  attitude implies on SIH's equations of motion (:func:`attitude_implied_velocity`); a large gap means PX4's
  estimator, not its airframe or controller, moved the reported velocity (the stub cannot and should not follow).
  Vertical steps: the largest |height rate − vz| of PX4's estimator over the step (:func:`height_rate_offset`).

The vertical feedback: while a vertical velocity is demanded PX4 feeds back its height-rate output z_deriv (blended
in by |v_sp,z| / MPC_LAND_SPEED), not the vz it reports; the two differ by up to 0.3 m/s for seconds in the
recording.  The replay feeds that recorded difference (:func:`height_rate_offset`) to the stub's loop, which has
the same switch (``--no-estimator-replay``: leave it out).
Per sine segment (vx = A sin 2πft): gain |Y|/|U| and phase lag of the least-squares fit y ≈ a sin + b cos + c
(first 2 s dropped).

Pass marks (the issue's target): rise within 15 % of PX4's, overshoot within 15 % of PX4's or 0.03 of the step
(whichever is larger: a few-percent overshoot is inside the measurement noise), RMSE ≤ 10 % of the step.
This module never imports ``companion``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DEFAULT_INPUT = "../shared/data/px4-sih/px4_sih_velocity_steps.csv"
AXES = ("vx", "vy", "vz", "yaw_rate")
SETPOINT_LAG_S = 0.007        # README: recorded setpoint times sit ~7 ms ahead of PX4's reception
BASELINE_S = 0.3
STEADY_WINDOW_S = 1.0
SINE_SKIP_S = 2.0
RISE_TOL = 0.15
OVERSHOOT_TOL = 0.15
OVERSHOOT_ABS_TOL = 0.03
RMSE_TOL = 0.10


class RecordingError(ValueError):
    """The recording is missing or malformed (the message names the file and line)."""


@dataclass
class Recording:
    """Arrays of one PX4 recording (times on PX4's clock, s)."""

    path: str
    t_pos: np.ndarray                 # LOCAL_POSITION_NED instants
    vel: np.ndarray                   # (n, 3) NED m/s
    pos: np.ndarray                   # (n, 3) NED m
    t_att: np.ndarray                 # ATTITUDE instants
    yaw_rate: np.ndarray              # body yaw rate, rad/s
    att: np.ndarray                   # (k, 3) roll, pitch, yaw (rad, ZYX Euler, PX4's estimate)
    t_sp: np.ndarray                  # setpoint send instants mapped to PX4's clock
    sp: np.ndarray                    # (m, 4) vx, vy, vz (NED m/s), yaw rate (rad/s)
    segments: list[tuple[str, float, float]] = field(default_factory=list)  # (name, first sp t, next segment's first sp t)


def _f(row: dict, key: str, path: str, line: int) -> float:
    try:
        return float(row[key])
    except (KeyError, TypeError, ValueError):
        raise RecordingError(f"{path}:{line}: column {key!r}: expected a number, got {row.get(key)!r}") from None


def load_recording(path: str | Path) -> Recording:
    """Parse the recording CSV (``#`` comment lines, then a header; see the module docstring)."""
    path = str(path)
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{path}: no such file (the PX4 SIH recording; pass --input PATH, default "
                             f"{DEFAULT_INPUT} relative to the current directory)")
    t_pos, vel, pos, t_att, yr, att, t_sp, sp, seg_names = [], [], [], [], [], [], [], [], []
    with p.open(newline="") as fh:
        lines = [(i + 1, ln) for i, ln in enumerate(fh) if not ln.startswith("#")]
    if not lines:
        raise RecordingError(f"{path}: empty file")
    reader = csv.DictReader([ln for _, ln in lines])
    need = {"t_s", "kind", "vx_m_s", "vy_m_s", "vz_m_s", "yawspeed_rad_s", "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s",
            "sp_yaw_rate_rad_s", "segment"}
    missing = need - set(reader.fieldnames or ())
    if missing:
        raise RecordingError(f"{path}:{lines[0][0]}: missing column(s) {', '.join(sorted(missing))}")
    for (line, _), row in zip(lines[1:], reader):
        kind = row["kind"]
        t = _f(row, "t_s", path, line)
        if kind == "pos":
            t_pos.append(t)
            vel.append([_f(row, k, path, line) for k in ("vx_m_s", "vy_m_s", "vz_m_s")])
            pos.append([_f(row, k, path, line) for k in ("x_m", "y_m", "z_m")])
        elif kind == "att":
            t_att.append(t)
            yr.append(_f(row, "yawspeed_rad_s", path, line))
            att.append([_f(row, k, path, line) for k in ("roll_rad", "pitch_rad", "yaw_rad")])
        elif kind == "sp":
            t_sp.append(t)
            sp.append([_f(row, k, path, line) for k in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s")])
            seg_names.append(row["segment"])
        else:
            raise RecordingError(f"{path}:{line}: unknown kind {kind!r} (pos, att or sp)")
    if len(t_sp) < 2 or len(t_pos) < 2 or len(t_att) < 2:
        raise RecordingError(f"{path}: needs pos, att and sp rows")
    rec = Recording(path, np.array(t_pos), np.array(vel), np.array(pos), np.array(t_att), np.array(yr),
                    np.array(att), np.array(t_sp), np.array(sp))
    order = np.argsort(rec.t_sp, kind="stable")
    rec.t_sp, rec.sp = rec.t_sp[order], rec.sp[order]
    seg_names = [seg_names[i] for i in order]
    starts = [0] + [i for i in range(1, len(seg_names)) if seg_names[i] != seg_names[i - 1]]
    for j, i in enumerate(starts):
        end = rec.t_sp[starts[j + 1]] if j + 1 < len(starts) else rec.t_sp[-1]
        rec.segments.append((seg_names[i], float(rec.t_sp[i]), float(end)))
    if not any(n == "hold" for n, _, _ in rec.segments):
        raise RecordingError(f"{path}: no 'hold' segment to start the replay from")
    return rec


# ---------------------------------------------------------------------------------------------------------------
# Replay through the stub

def height_rate_offset(rec: Recording) -> np.ndarray:
    """PX4's height-rate output minus its vertical velocity estimate at each ``pos`` instant (m/s): the centred
    difference of the recorded height z, (z[i+1] − z[i−1]) / (t[i+1] − t[i−1]) (EKF2's z_deriv is the derivative
    of that height estimate), minus the recorded vz (0 at the two ends)."""
    t, z = rec.t_pos, rec.pos[:, 2]
    d = np.zeros_like(z)
    if len(z) >= 3:
        d[1:-1] = (z[2:] - z[:-2]) / np.maximum(t[2:] - t[:-2], 1e-6) - rec.vel[1:-1, 2]
    return d


def replay(rec: Recording, vehicle: dict | None = None, setpoint_lag_s: float = SETPOINT_LAG_S,
           estimator: bool = True) -> dict:
    """Fly the recording's setpoints (from its ``hold`` segment on, until ``land``) through a lockstep World;
    returns the stub's velocity at PX4's ``pos`` instants and its body yaw rate at the ``att`` instants, on
    PX4's clock: ``{"t_pos", "vel", "t_att", "yaw_rate", "t_end"}``.

    ``estimator``: also replay PX4's height-rate − vz discrepancy (:func:`height_rate_offset`, held from each
    ``pos`` instant to the next) into the stub's velocity loop, which (as PX4's) feeds back the height rate
    while a vertical velocity is demanded; the stub's own estimator has no such error."""
    from sitl.scenario import scenario_from_dict
    from sitl.world import World

    t_hold = next(a for n, a, _ in rec.segments if n == "hold")
    t_end = next((a for n, a, _ in rec.segments if n == "land" and a > t_hold), float(rec.t_sp[-1]))
    i0 = int(np.searchsorted(rec.t_pos, t_hold))
    start = [float(v) for v in rec.pos[i0]]
    sc = scenario_from_dict({
        "name": "px4-replay", "description": "PX4 SIH recording replay: calm sea, no wind, hovering start",
        "sea": {"model": "calm"}, "wind": {"mean_m_s": 0.0, "gust_std_m_s": 0.0},
        "start": {"on_deck": False, "position_ned_m": start, "yaw_deg": 0.0},
        "vehicle": dict(vehicle or {}),
    }, "<replay-px4>")
    w = World(sc, seed=0)
    t0 = t_hold                                   # PX4 time of world t = 0
    sp_t = rec.t_sp + setpoint_lag_s
    j = int(np.searchsorted(sp_t, t_hold))
    events = sorted(set(np.concatenate([rec.t_pos[(rec.t_pos >= t_hold) & (rec.t_pos < t_end)],
                                        rec.t_att[(rec.t_att >= t_hold) & (rec.t_att < t_end)],
                                        sp_t[(sp_t >= t_hold) & (sp_t < t_end)]]).tolist()))
    t_offboard = t_hold + 1.2                     # OFFBOARD once the stream has lasted > 1 s (PX4's entry rule)
    in_offboard = False
    vel_at, yr_at = {}, {}
    pos_set = set(rec.t_pos.tolist())
    att_set = set(rec.t_att.tolist())
    hro = height_rate_offset(rec) if estimator else None
    for t in events:
        dt = (t - t0) - w.t_s
        if dt > 1e-9:
            w.step(dt)
        if hro is not None:   # the discrepancy PX4 reported last (at or before t), for the next interval
            k = int(np.searchsorted(rec.t_pos, t + 1e-12)) - 1
            w.controller.height_rate_offset_m_s = float(hro[k]) if k >= 0 else 0.0
        while j < len(sp_t) and sp_t[j] <= t + 1e-12:
            s = rec.sp[j]
            w.send_velocity_ned((float(s[0]), float(s[1]), float(s[2])), float(s[3]))
            j += 1
        if not in_offboard and t >= t_offboard:
            if w.set_mode("OFFBOARD") != 0:
                raise RuntimeError("the stub refused OFFBOARD during the replay")
            in_offboard = True
        v = w.vehicle_state
        if t in pos_set:   # PX4 reports its estimator's velocity: compare with the stub autopilot's estimate
            est = w.controller.velocity_estimate
            vel_at[t] = tuple(est) if est is not None else v.velocity_ned_m_s
        if t in att_set:
            yr_at[t] = v.body_rates_rad_s[2]
    tp = np.array(sorted(vel_at))
    ta = np.array(sorted(yr_at))
    return {"t_pos": tp, "vel": np.array([vel_at[t] for t in tp]), "t_att": ta,
            "yaw_rate": np.array([yr_at[t] for t in ta]), "t_end": t_end, "mode": w.vehicle_state.mode}


# ---------------------------------------------------------------------------------------------------------------
# Figures

def _smooth(y: np.ndarray, n: int = 5) -> np.ndarray:
    if len(y) < n:
        return y.copy()
    k = np.ones(n) / n
    pad = n // 2
    yp = np.concatenate([np.full(pad, y[0]), y, np.full(pad, y[-1])])
    return np.convolve(yp, k, mode="valid")


def fopdt_fit(t: np.ndarray, y_n: np.ndarray) -> tuple[float, float, float]:
    """Least-squares first-order-plus-dead-time fit y_n = K (1 − exp(−(t − θ)/τ)) (t > θ, else 0); (K, τ, θ)."""
    from scipy.optimize import least_squares

    def res(p):
        k, tau, th = p
        m = np.where(t > th, k * (1.0 - np.exp(-np.maximum(t - th, 0.0) / tau)), 0.0)
        return m - y_n

    best = None
    for th0 in (0.05, 0.15, 0.3):
        for tau0 in (0.2, 0.6):
            r = least_squares(res, (max(0.1, float(np.mean(y_n[-10:]))), tau0, th0),
                              bounds=((0.0, 0.01, 0.0), (5.0, 20.0, 2.0)))
            if best is None or r.cost < best.cost:
                best = r
    k, tau, th = best.x
    return float(k), float(tau), float(th)


def step_figures(t: np.ndarray, y: np.ndarray, t_step: float, t_end: float, delta: float) -> dict:
    """Figures of one step response (see the module docstring); t in s, y on the stepped axis."""
    base = (t >= t_step - BASELINE_S) & (t < t_step)
    y0 = float(np.mean(y[base])) if base.any() else float(y[np.searchsorted(t, t_step) - 1])
    m = (t >= t_step) & (t < t_end)
    tt, yn = t[m] - t_step, _smooth((y[m] - y0) / delta)
    above = np.nonzero(yn >= 0.63)[0]
    if len(above) and above[0] > 0:
        i = above[0]
        rise = float(tt[i - 1] + (0.63 - yn[i - 1]) * (tt[i] - tt[i - 1]) / (yn[i] - yn[i - 1]))
    elif len(above):
        rise = float(tt[0])
    else:
        rise = float("nan")
    k, tau, th = fopdt_fit(tt, (y[m] - y0) / delta)
    return {"rise63_s": rise, "dead_s": th, "K": k, "tau_s": tau,
            "overshoot": max(0.0, float(yn.max()) - 1.0), "peak": float(yn.max()),
            "steady": float(np.mean(yn[tt >= tt[-1] - STEADY_WINDOW_S]))}


def sine_figures(t: np.ndarray, y: np.ndarray, f_hz: float, t_a: float, t_b: float, amp: float) -> dict:
    """Gain and phase (deg, negative = lag) of y against amp·sin(2πf(t − t_a)) over [t_a + SINE_SKIP_S, t_b)."""
    m = (t >= t_a + SINE_SKIP_S) & (t < t_b)
    tt = t[m] - t_a
    w = 2 * math.pi * f_hz
    A = np.column_stack([np.sin(w * tt), np.cos(w * tt), np.ones_like(tt)])
    c, *_ = np.linalg.lstsq(A, y[m], rcond=None)
    return {"gain": float(math.hypot(c[0], c[1]) / amp), "phase_deg": float(math.degrees(math.atan2(c[1], c[0])))}


def attitude_implied_velocity(rec: Recording, axis: int, t_a: float, t_b: float, drag_1_s: float = 1.0,
                              dt_s: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal velocity (world NED axis 0/1, m/s) PX4's own attitude estimate implies on SIH's equations
    of motion over [t_a, t_b): v̇ = −T z_b(φ, θ, ψ)·e_axis − c v + b, with T = (g − v̇_z)/(cθ cφ) (vertical
    balance, v̇_z from the recorded vz), c the SIH linear drag, b the constant that balances the 0.5 s before t_a
    (the attitude estimate's offset), started from the recorded velocity at t_a.  Returns (t, v_implied).  Where
    the recorded velocity departs from it, PX4's velocity (or attitude) estimate departs from the physics."""
    g = 9.80665
    t = np.arange(t_a - 0.5, t_b, dt_s)
    r = np.interp(t, rec.t_att, rec.att[:, 0])
    p = np.interp(t, rec.t_att, rec.att[:, 1])
    y = np.interp(t, rec.t_att, np.unwrap(rec.att[:, 2]))
    v = np.interp(t, rec.t_pos, rec.vel[:, axis])
    az = np.gradient(np.interp(t, rec.t_pos, rec.vel[:, 2]), dt_s)
    thrust = (g - az) / (np.cos(p) * np.cos(r))
    if axis == 0:
        zb = np.cos(y) * np.sin(p) * np.cos(r) + np.sin(y) * np.sin(r)
    else:
        zb = np.sin(y) * np.sin(p) * np.cos(r) - np.cos(y) * np.sin(r)
    f = -thrust * zb
    pre = t < t_a
    b = float(np.mean(f[pre] - drag_1_s * v[pre] - np.gradient(v, dt_s)[pre])) if pre.any() else 0.0
    k0 = int(np.searchsorted(t, t_a))
    out = np.empty(len(t) - k0)
    out[0] = v[k0]
    for i in range(1, len(out)):
        j = k0 + i - 1
        out[i] = out[i - 1] + (f[j] - b - drag_1_s * out[i - 1]) * dt_s
    return t[k0:], out


def _axis_of(name: str) -> int | None:
    for i, a in enumerate(("vx", "vy", "vz")):
        if name.startswith(a) and not name.startswith("sine"):
            return i
    return 3 if name.startswith("yawrate") else None


def compare(rec: Recording, stub: dict, setpoint_lag_s: float = SETPOINT_LAG_S) -> dict:
    """Per-segment figures for PX4 and the stub and the pass marks (see the module docstring)."""
    t_end = stub["t_end"]
    px4_v = {i: (rec.t_pos, rec.vel[:, i]) for i in range(3)}
    px4_v[3] = (rec.t_att, rec.yaw_rate)
    stub_v = {i: (stub["t_pos"], stub["vel"][:, i]) for i in range(3)}
    stub_v[3] = (stub["t_att"], stub["yaw_rate"])
    steps, sines = [], []
    segs = [s for s in rec.segments if s[1] < t_end]
    for k, (name, a, b) in enumerate(segs):
        ax = _axis_of(name)
        a_l, b_l = a + setpoint_lag_s, b + setpoint_lag_s
        if ax is not None:
            i_sp = int(np.searchsorted(rec.t_sp, a + (b - a) / 2))
            delta = float(rec.sp[i_sp, ax])
            after = segs[k + 1][2] + setpoint_lag_s if k + 1 < len(segs) and segs[k + 1][0] == "zero" else b_l
            tp, yp = px4_v[ax]
            ts, ys = stub_v[ax]
            fp = step_figures(tp, yp, a_l, b_l, delta)
            fs = step_figures(ts, ys, a_l, b_l, delta)
            mp = (tp >= a_l) & (tp < after)
            ys_on_p = np.interp(tp[mp], ts, ys)
            rmse = float(np.sqrt(np.mean((ys_on_p - yp[mp]) ** 2)))
            rise_ok = abs(fs["rise63_s"] - fp["rise63_s"]) <= RISE_TOL * fp["rise63_s"]
            os_ok = abs(fs["overshoot"] - fp["overshoot"]) <= max(OVERSHOOT_TOL * fp["overshoot"], OVERSHOOT_ABS_TOL)
            est_dev = None
            if ax in (0, 1):   # PX4's estimate against its own attitude on SIH's physics (see the function)
                ti, vi = attitude_implied_velocity(rec, ax, a_l, b_l)
                est_dev = float(np.max(np.abs(np.interp(ti, tp, yp) - vi)))
            elif ax == 2:      # PX4's two vertical estimates: its height rate against its vz
                mz = (rec.t_pos >= a_l) & (rec.t_pos < b_l)
                est_dev = float(np.max(np.abs(height_rate_offset(rec)[mz])))
            steps.append({"segment": name, "axis": AXES[ax], "step": delta, "px4": fp, "stub": fs,
                          "rmse": rmse, "rmse_frac": rmse / abs(delta), "px4_attitude_consistency_m_s": est_dev,
                          "pass": {"rise63": bool(rise_ok), "overshoot": bool(os_ok),
                                   "rmse": bool(rmse <= RMSE_TOL * abs(delta))}})
        elif name.startswith("sine"):
            f_hz = float(name[4:].replace("Hz", ""))
            m = (rec.t_sp >= a) & (rec.t_sp < b)
            amp = float(np.max(np.abs(rec.sp[m, 0])))
            tp, yp = px4_v[0]
            ts, ys = stub_v[0]
            mp = (tp >= a_l + SINE_SKIP_S) & (tp < b_l)
            rmse = float(np.sqrt(np.mean((np.interp(tp[mp], ts, ys) - yp[mp]) ** 2)))
            sines.append({"segment": name, "axis": "vx", "f_hz": f_hz, "amplitude": amp,
                          "px4": sine_figures(tp, yp, f_hz, a_l, b_l, amp),
                          "stub": sine_figures(ts, ys, f_hz, a_l, b_l, amp), "rmse": rmse, "rmse_frac": rmse / amp})
    ok = all(all(s["pass"].values()) for s in steps)
    return {"input": rec.path, "steps": steps, "sines": sines, "pass": ok, "stub_mode_at_end": stub["mode"]}


def format_table(res: dict) -> str:
    """The comparison as a fixed-width text table (PX4 / stub per figure; ✓/✗ on the pass marks)."""
    mark = {True: "ok", False: "XX"}
    lines = [f"PX4 recording {res['input']}",
             "segment      axis     step | rise63 s px4/stub    | dead s px4/stub | K px4/stub  | tau s px4/stub | "
             "overshoot px4/stub   | steady px4/stub | RMSE (of step)    | PX4 est gap"]
    for s in res["steps"]:
        p, q, ok = s["px4"], s["stub"], s["pass"]
        lines.append(
            f"{s['segment']:<12} {s['axis']:<8} {s['step']:+5.2f} | {p['rise63_s']:5.2f} / {q['rise63_s']:5.2f} "
            f"{mark[ok['rise63']]} {100 * (q['rise63_s'] / p['rise63_s'] - 1):+5.0f}% | "
            f"{p['dead_s']:5.2f} / {q['dead_s']:5.2f} | {p['K']:4.2f} / {q['K']:4.2f} | "
            f"{p['tau_s']:5.2f} / {q['tau_s']:5.2f}  | {100 * p['overshoot']:5.1f}% / {100 * q['overshoot']:5.1f}% "
            f"{mark[ok['overshoot']]} | {p['steady']:5.2f} / {q['steady']:5.2f}  | "
            f"{s['rmse']:.3f} ({100 * s['rmse_frac']:4.1f}%) {mark[ok['rmse']]} | "
            + ("    -" if s["px4_attitude_consistency_m_s"] is None else f"{s['px4_attitude_consistency_m_s']:5.2f}"))
    lines.append("sine         axis   f Hz  | gain px4/stub | phase deg px4/stub | RMSE (of amplitude)")
    for s in res["sines"]:
        p, q = s["px4"], s["stub"]
        lines.append(f"{s['segment']:<12} {s['axis']:<6} {s['f_hz']:4.1f}  | {p['gain']:4.2f} / {q['gain']:4.2f}   | "
                     f"{p['phase_deg']:6.1f} / {q['phase_deg']:6.1f}    | {s['rmse']:.3f} ({100 * s['rmse_frac']:4.1f}%)")
    lines.append(f"target (rise ±{100 * RISE_TOL:.0f} %, overshoot ±max({100 * OVERSHOOT_TOL:.0f} %, "
                 f"{OVERSHOOT_ABS_TOL:.2f} of step), RMSE ≤ {100 * RMSE_TOL:.0f} % of step): "
                 f"{'PASS' if res['pass'] else 'FAIL'}")
    return "\n".join(lines)


def run(path: str | Path = DEFAULT_INPUT, vehicle: dict | None = None, setpoint_lag_s: float = SETPOINT_LAG_S,
        estimator: bool = True) -> dict:
    """Load, replay and compare (the command's work, for tests and other tools)."""
    rec = load_recording(path)
    return compare(rec, replay(rec, vehicle, setpoint_lag_s, estimator), setpoint_lag_s)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", default=DEFAULT_INPUT,
                        help=f"PX4 recording CSV (default {DEFAULT_INPUT}, relative to the current directory)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    parser.add_argument("--vehicle", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario vehicle key (e.g. response_time_scale=2); repeatable")
    parser.add_argument("--no-estimator-replay", action="store_true",
                        help="do not feed the recording's height-rate − vz discrepancy into the stub's vertical loop")
    parser.add_argument("--setpoint-lag-s", type=float, default=SETPOINT_LAG_S,
                        help=f"delay of the recorded setpoint times to PX4's reception (default {SETPOINT_LAG_S})")


def main(args: argparse.Namespace) -> int:
    from sitl.scenario import ScenarioError, parse_vehicle_overrides

    try:
        overrides = parse_vehicle_overrides(args.vehicle)
        res = run(args.input, overrides, args.setpoint_lag_s, not args.no_estimator_replay)
    except (RecordingError, ScenarioError, ValueError) as exc:
        print(f"companion-sitl replay-px4: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        if overrides:
            print("vehicle overrides: " + ", ".join(f"{k}={v}" for k, v in overrides.items()))
        print(format_table(res))
    return 0
