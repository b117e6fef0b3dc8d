"""`companion dry-run`: the whole pipeline over a recorded video, commanding nothing.

    companion dry-run --video FILE [--calib FILE] [--telemetry FILE] [--output DIR] [--json] [--config FILE]

Per frame: detect the pad (tracking, as the daemon does) → pad pose → deck pose in NED with the vehicle pose
interpolated at the frame's capture time → forecaster update → forecast → MPC solve at the control rate (20 Hz
of video time; the setpoint is held between solves).  Nothing is sent anywhere.

Outputs in ``--output`` (default ``dry-run-out``):

- ``frames.csv`` — per frame: time, seq, search mode, tag ids, reprojection error, deck pose (NED x, y, z,
  roll, pitch, yaw, tilt, 1-σ tilt), forecast readiness and model, forecast roll/pitch/tilt 0.25, 0.5 and 1.0 s
  ahead, the setpoint the MPC would send (NED velocity, yaw rate), the MPC status, processing time.
- ``report.png`` — observed tilt against the forecasts (each plotted at the time it forecasts), detection gaps
  shaded, and the setpoints.

Telemetry (``--telemetry``): a CSV with a header ``t_s, x_m, y_m, z_m`` (NED), optional ``vx_m_s, vy_m_s,
vz_m_s``, and the attitude as ``qw, qx, qy, qz`` (body FRD → NED) or ``roll_rad, pitch_rad, yaw_rad``; its
``t_s`` is on the video's clock.  Or a MAVLink ``.tlog`` (pymavlink): ATTITUDE_QUATERNION or ATTITUDE plus
LOCAL_POSITION_NED, on ``time_boot_ms``; the first message is aligned with the first frame unless
``--telemetry-offset-s`` says otherwise (video time = telemetry time − offset).  Without telemetry the camera
is taken as level and still at the NED origin.

Exit codes: 0 done, 2 bad input (unreadable video, calibration, telemetry or config; the reason is printed).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.adapters.calibration import CalibrationError, default_calibration, load_calibration
from companion.adapters.camera import FileSource
from companion.config import CompanionConfig, ConfigError, load_config
from companion.messages import VehicleState

HORIZONS_S = (0.25, 0.5, 1.0)


class InputError(Exception):
    """Bad input file; the message says which and why."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--video", required=True, help="video file, image directory or glob of images")
    parser.add_argument("--calib", help="OpenCV or ROS calibration YAML (default: config camera.calibration_file)")
    parser.add_argument("--telemetry", help="vehicle pose: CSV or MAVLink .tlog (default: level and still)")
    parser.add_argument("--telemetry-offset-s", type=float, default=None,
                        help="video time = telemetry time - offset (default: 0 for CSV, first message for .tlog)")
    parser.add_argument("--output", default="dry-run-out", help="output directory (frames.csv, report.png)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--config", help="config file (default: built-in defaults)")
    parser.add_argument("--no-mpc", action="store_true", help="skip the MPC (detection and forecast only)")


# ----------------------------------------------------------------------------------------------- telemetry

def _quat_from_rpy(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def read_telemetry_csv(path: str, offset_s: float = 0.0) -> list[VehicleState]:
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    with f:
        reader = csv.DictReader(f)
        cols = set(reader.fieldnames or [])
        need = {"t_s", "x_m", "y_m", "z_m"}
        if not need <= cols:
            raise InputError(f"{path}: header needs columns {sorted(need)}, has {sorted(cols)}")
        has_q = {"qw", "qx", "qy", "qz"} <= cols
        has_rpy = {"roll_rad", "pitch_rad", "yaw_rad"} <= cols
        if not (has_q or has_rpy):
            raise InputError(f"{path}: attitude columns missing (qw,qx,qy,qz or roll_rad,pitch_rad,yaw_rad)")
        out: list[VehicleState] = []
        for line, row in enumerate(reader, start=2):
            try:
                def num(k, default=None):
                    v = row.get(k)
                    if v is None or v == "":
                        if default is None:
                            raise ValueError(f"column {k} is empty")
                        return default
                    x = float(v)
                    if not math.isfinite(x):
                        raise ValueError(f"column {k} is not finite ({v})")
                    return x
                t = num("t_s") - offset_s
                pos = (num("x_m"), num("y_m"), num("z_m"))
                vel = (num("vx_m_s", 0.0), num("vy_m_s", 0.0), num("vz_m_s", 0.0))
                q = ((num("qw"), num("qx"), num("qy"), num("qz")) if has_q
                     else _quat_from_rpy(num("roll_rad"), num("pitch_rad"), num("yaw_rad")))
            except ValueError as e:
                raise InputError(f"{path}:{line}: {e}") from None
            if np.linalg.norm(q) < 1e-6:
                raise InputError(f"{path}:{line}: zero quaternion")
            if out and t <= out[-1].t_s:
                raise InputError(f"{path}:{line}: t_s must increase ({t + offset_s} after {out[-1].t_s + offset_s})")
            out.append(VehicleState(t, pos, vel, attitude_q=q))
    if not out:
        raise InputError(f"{path}: no telemetry rows")
    return out


def read_tlog(path: str, offset_s: float | None = None) -> list[VehicleState]:
    """ATTITUDE_QUATERNION (or ATTITUDE) + LOCAL_POSITION_NED from a MAVLink telemetry log, on time_boot_ms."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    try:
        from pymavlink import mavutil

        mlog = mavutil.mavlink_connection(path, dialect="common")
    except Exception as e:  # pymavlink raises many kinds
        raise InputError(f"{path}: not a readable MAVLink log ({e})") from None
    att: list[tuple[float, tuple]] = []
    pos: list[tuple[float, tuple, tuple]] = []
    have_quat = False
    try:
        while True:
            m = mlog.recv_match(type=["ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED"], blocking=False)
            if m is None:
                break
            kind = m.get_type()
            t = m.time_boot_ms / 1000.0
            if kind == "ATTITUDE_QUATERNION":
                if not have_quat:
                    att.clear()
                    have_quat = True
                att.append((t, (m.q1, m.q2, m.q3, m.q4)))
            elif kind == "ATTITUDE" and not have_quat:
                att.append((t, _quat_from_rpy(m.roll, m.pitch, m.yaw)))
            elif kind == "LOCAL_POSITION_NED":
                pos.append((t, (m.x, m.y, m.z), (m.vx, m.vy, m.vz)))
    except Exception as e:
        raise InputError(f"{path}: corrupt MAVLink log ({e})") from None
    if not att:
        raise InputError(f"{path}: no ATTITUDE or ATTITUDE_QUATERNION messages")
    att.sort(key=lambda a: a[0])
    pos.sort(key=lambda p: p[0])
    t0 = att[0][0] if offset_s is None else offset_s
    pt = np.array([p[0] for p in pos]) if pos else np.zeros(0)
    out: list[VehicleState] = []
    for t, q in att:
        if pos:
            xyz = tuple(float(np.interp(t, pt, [p[1][i] for p in pos])) for i in range(3))
            vel = tuple(float(np.interp(t, pt, [p[2][i] for p in pos])) for i in range(3))
        else:
            xyz, vel = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if out and t - t0 <= out[-1].t_s:
            continue
        out.append(VehicleState(t - t0, xyz, vel, attitude_q=tuple(float(v) for v in q)))
    return out


def read_telemetry(path: str, offset_s: float | None) -> list[VehicleState]:
    if path.lower().endswith((".tlog", ".bin", ".mavlink")):
        return read_tlog(path, offset_s)
    return read_telemetry_csv(path, 0.0 if offset_s is None else offset_s)


# ----------------------------------------------------------------------------------------------- the run

@dataclass
class _Summary:
    frames: int = 0
    detected: int = 0
    corrupt: int = 0
    tilts: list = None


def _progress(i: int, total: int, t0: float) -> None:
    width = 30
    if total > 0:
        frac = min(i / total, 1.0)
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        msg = f"\rdry-run [{bar}] {100 * frac:5.1f}% {i}/{total} frames, {time.monotonic() - t0:.0f} s"
    else:
        msg = f"\rdry-run {i} frames, {time.monotonic() - t0:.0f} s"
    print(msg, end="", file=sys.stderr, flush=True)


def _fmt(x, nd=6) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return "" if not math.isfinite(x) else f"{x:.{nd}g}"
    return str(x)


def _controller(cfg):
    try:
        from companion.pipeline.mpc import DeckTilt, MpcReference, make_controller
    except ImportError as e:
        print(f"companion dry-run: MPC unavailable ({e}); setpoints left empty", file=sys.stderr)
        return None, None, None
    return make_controller(cfg.mpc), DeckTilt, MpcReference


def run(args: argparse.Namespace) -> dict:
    try:
        cfg = load_config(args.config) if args.config else CompanionConfig()
    except ConfigError as e:
        raise InputError("config problems:\n  " + "\n  ".join(str(p) for p in e.problems)) from None
    try:
        source = FileSource(args.video, cfg.camera.fps)
    except (OSError, ValueError) as e:
        raise InputError(str(e)) from None
    first = source.read()
    if first is None:
        raise InputError(f"{args.video}: no readable frame")
    h_px, w_px = first.image.shape
    calib_path = args.calib or cfg.camera.calibration_file
    try:
        calib = load_calibration(calib_path).scaled_to(w_px, h_px) if calib_path else default_calibration(w_px, h_px)
    except CalibrationError as e:
        raise InputError(str(e)) from None
    states = read_telemetry(args.telemetry, args.telemetry_offset_s) if args.telemetry else None

    from companion.pipeline.detect import DetectorSettings, cached_backend
    from companion.pipeline.forecaster import make_forecaster
    from companion.pipeline.geometry import Extrinsics, interpolate_vehicle, still_level_vehicle
    from companion.pipeline.pose import PadTracker
    from companion.vision_worker import analyse_frame

    out_dir = Path(args.output)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out_dir}: cannot create ({e.strerror or e})") from None
    extr = Extrinsics.from_config(cfg.camera.extrinsic_translation_m, cfg.camera.extrinsic_rpy_deg)
    backend = cached_backend(DetectorSettings.from_config(cfg.vision), "dry-run")
    tracker = PadTracker.from_config(cfg.vision, calib.K, calib.dist)
    forecaster = make_forecaster(cfg.forecast)
    ctrl, DeckTilt, MpcReference = (None, None, None) if args.no_mpc else _controller(cfg)
    control_period_s = 1.0 / max(getattr(cfg.mission, "control_rate_hz", 20.0), 1e-3)

    header = ["t_s", "seq", "mode", "tag_ids", "reprojection_error_px", "deck_x_m", "deck_y_m", "deck_z_m",
              "deck_roll_rad", "deck_pitch_rad", "deck_yaw_rad", "deck_tilt_rad", "sigma_tilt_rad",
              "forecast_ready", "forecast_model"]
    for h in HORIZONS_S:
        header += [f"forecast_roll_{h:g}s_rad", f"forecast_pitch_{h:g}s_rad", f"forecast_tilt_{h:g}s_rad"]
    header += ["setpoint_vn_m_s", "setpoint_ve_m_s", "setpoint_vd_m_s", "setpoint_yaw_rate_rad_s", "mpc_status",
               "processing_ms"]
    rows_t, rows_tilt, rows_fc, rows_sp, rows_det = [], [], {h: [] for h in HORIZONS_S}, [], []
    summary = _Summary(tilts=[])
    last_deck = None
    next_solve_t = -math.inf
    setpoint = None
    status = ""
    total = source.declared_frames
    t_start = time.monotonic()
    csv_path = out_dir / "frames.csv"
    with open(csv_path, "w", newline="", encoding="utf-8") as fcsv:
        w = csv.writer(fcsv)
        w.writerow(header)
        frame = first
        while frame is not None:
            summary.frames += 1
            t = frame.t_capture_s
            c0 = time.perf_counter()
            vehicle = interpolate_vehicle(states, t) if states else still_level_vehicle(t)
            res, deck, obs = analyse_frame(tracker, backend, frame, extr, vehicle)
            forecaster.update(obs)
            fc = forecaster.forecast(t)
            fc_vals = []
            for h in HORIZONS_S:
                k = int(round(h / fc.step_s))
                if k < len(fc.roll_rad):
                    r, p = float(fc.roll_rad[k]), float(fc.pitch_rad[k])
                    fc_vals.append((r, p, float(fc.tilt_rad[k])))
                else:
                    fc_vals.append((float("nan"),) * 3)
            if deck is not None:
                summary.detected += 1
                summary.tilts.append(deck.tilt_rad)
                last_deck = deck
            if ctrl is not None and t >= next_solve_t:
                next_solve_t = t + control_period_s
                if last_deck is None:
                    setpoint, status = (0.0, 0.0, 0.0, 0.0), "hold: no pad yet"
                else:
                    v = vehicle
                    vel = np.zeros(3)
                    if states:
                        i = int(np.searchsorted([s.t_s for s in states], t))
                        vel = np.asarray(states[min(i, len(states) - 1)].velocity_ned_m_s, float)
                    p = np.asarray(v.position_ned_m, float) if v is not None else np.zeros(3)
                    yaw = math.atan2(v.R_world_body[1, 0], v.R_world_body[0, 0]) if v is not None else 0.0
                    state = np.array([p[0], vel[0], 0.0, p[1], vel[1], 0.0, p[2], vel[2], 0.0, yaw, 0.0, 0.0])
                    deck_z = last_deck.position_ned_m[2]
                    landing = bool(fc.ready)
                    target_z = deck_z if landing else deck_z - cfg.mission.align_height_m
                    ref = MpcReference(np.array([last_deck.position_ned_m[0], last_deck.position_ned_m[1], target_z]),
                                       last_deck.yaw_rad, deck_z)
                    tilt = DeckTilt.from_forecast(fc, t, cfg.mpc.step_s, cfg.mpc.prediction_steps + 1) if landing else None
                    sol = ctrl.solve(state, ref, tilt, landing, t_s=t)
                    vv = np.asarray(sol.velocity_ned_m_s, float)
                    if np.all(np.isfinite(vv)) and math.isfinite(sol.yaw_rate_rad_s):
                        setpoint = (float(vv[0]), float(vv[1]), float(vv[2]), float(sol.yaw_rate_rad_s))
                    else:
                        setpoint = (0.0, 0.0, 0.0, 0.0)
                    status = sol.status if sol.ok else f"fallback: {sol.fallback_reason}"
            proc_ms = (time.perf_counter() - c0) * 1e3
            pose = res.pose
            row = [_fmt(t, 9), frame.seq, res.mode, " ".join(str(i) for i in (pose.tag_ids if pose else ())),
                   _fmt(pose.reprojection_error_px if pose else None, 4)]
            if deck is not None:
                row += [_fmt(deck.position_ned_m[0]), _fmt(deck.position_ned_m[1]), _fmt(deck.position_ned_m[2]),
                        _fmt(deck.roll_rad), _fmt(deck.pitch_rad), _fmt(deck.yaw_rad), _fmt(deck.tilt_rad),
                        _fmt(deck.sigma_tilt_rad, 4)]
            else:
                row += [""] * 8
            row += [int(bool(fc.ready)), fc.model]
            for r, p, tl in fc_vals:
                row += [_fmt(r), _fmt(p), _fmt(tl)]
            row += [_fmt(x) for x in setpoint] if setpoint is not None else [""] * 4
            row += [status, _fmt(proc_ms, 4)]
            w.writerow(row)
            rows_t.append(t)
            rows_tilt.append(deck.tilt_rad if deck is not None else float("nan"))
            rows_det.append(deck is not None)
            for h, (_, _, tl) in zip(HORIZONS_S, fc_vals):
                rows_fc[h].append(tl if fc.ready else float("nan"))
            rows_sp.append(setpoint if setpoint is not None else (float("nan"),) * 4)
            if summary.frames % 10 == 0:
                _progress(summary.frames, total, t_start)
            frame = source.read()
    _progress(summary.frames, total, t_start)
    print(file=sys.stderr)
    summary.corrupt = source.stats.corrupt
    source.close()
    _plot(out_dir / "report.png", np.array(rows_t), np.array(rows_tilt), {h: np.array(v) for h, v in rows_fc.items()},
          np.array(rows_sp, float), np.array(rows_det, bool), args.video)
    tilts_deg = np.degrees(np.array(summary.tilts)) if summary.tilts else np.array([])
    return {"frames": summary.frames, "detected": summary.detected, "corrupt": summary.corrupt,
            "tilt_deg": {"median": float(np.median(tilts_deg)) if tilts_deg.size else None,
                         "max": float(np.max(tilts_deg)) if tilts_deg.size else None},
            "output": str(out_dir)}


def _plot(path: Path, t, tilt, fc, sp, det, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    a1.plot(t, np.degrees(tilt), ".", ms=2.5, color="k", label="observed tilt")
    for h, color in zip(HORIZONS_S, ("tab:green", "tab:orange", "tab:red")):
        a1.plot(t + h, np.degrees(fc[h]), "-", lw=1, color=color, alpha=0.8, label=f"forecast {h:g} s ahead")
    # Shade detection gaps (runs of frames without a deck pose).
    i = 0
    while i < det.size:
        if not det[i]:
            j = i
            while j + 1 < det.size and not det[j + 1]:
                j += 1
            a1.axvspan(t[max(i - 1, 0)], t[min(j + 1, det.size - 1)], color="tab:gray", alpha=0.25, lw=0)
            i = j + 1
        else:
            i += 1
    a1.set_ylabel("deck tilt (deg)")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title(f"dry-run: {Path(title).name} — {int(det.sum())}/{det.size} frames with a deck pose (gaps shaded)")
    if sp.size:
        for i, (lab, color) in enumerate(zip(("v north", "v east", "v down"), ("tab:blue", "tab:purple", "tab:brown"))):
            a2.plot(t, sp[:, i], lw=1, color=color, label=lab)
        a2.plot(t, sp[:, 3], lw=1, ls="--", color="k", label="yaw rate (rad/s)")
    a2.set_ylabel("MPC setpoint (m/s)")
    a2.set_xlabel("video time (s)")
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    try:
        summary = run(args)
    except InputError as e:
        print(f"companion dry-run: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"companion dry-run: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({k: summary[k] for k in ("frames", "detected", "corrupt", "tilt_deg")}))
    else:
        td = summary["tilt_deg"]
        tilt = f"tilt median {td['median']:.2f} deg, max {td['max']:.2f} deg" if td["median"] is not None else "no tilt"
        print(f"dry-run: {summary['frames']} frames, {summary['detected']} with a deck pose, {summary['corrupt']} corrupt; "
              f"{tilt}; wrote {summary['output']}/frames.csv and report.png")
    return 0
