"""`companion dry-run`: what the daemon would have commanded over a recorded video, commanding nothing.

    companion dry-run --video FILE [--calib FILE] [--telemetry FILE] [--output DIR] [--json] [--config FILE]
    companion dry-run --flight RUN_DIR [--output DIR] [--json]      (--video RUN_DIR does the same)

The daemon's own tick (:class:`companion.runner.TickRunner`: pose intake, the forecaster driven inline with the
daemon's update rule, the mission with all its gates, MPC-NE, the safety filter) runs at the control rate on the
video's clock against :class:`companion.adapters.replay.ReplayPort`, which reports the recorded vehicle state,
acknowledges actions and records the setpoints instead of sending them.  Frames are analysed in order by the
daemon's vision code, each at the first tick at or after it reached the companion (``t_received_s`` of a flight
record, else its capture time), with the vehicle pose interpolated from the telemetry received by then.

``--flight RUN_DIR`` replays a flight record (:mod:`companion.recorder`, recorded with the camera): its frames
(``camera/``), telemetry (``telemetry.csv``), configuration (``config.yaml``, unless ``--config``), calibration
(``camera.yaml`` when present), tick times and flight-controller status (``ticks.csv``).  The setpoints then match
the ones the flight sent, tick by tick, within solver tolerance (``tests/test_dry_run_replay.py``).

Outputs in ``--output`` (default ``dry-run-out``):

- ``ticks.csv``, ``events.log``, ``summary.json`` — the flight record of the replayed tick (columns
  :data:`companion.core.RECORD_COLUMNS`: phase, MPC terms, the setpoint the daemon would have sent, ...);
- ``frames.csv`` — per frame: time, seq, search mode, tag ids, reprojection error, deck pose (NED x, y, z,
  roll, pitch, yaw, tilt, 1-σ tilt), forecast readiness and model, forecast roll/pitch/tilt 0.25, 0.5 and 1.0 s
  ahead, the setpoint of the tick that took the frame in (NED velocity, yaw rate), the MPC status, processing time;
- ``report.png`` — observed tilt against the forecasts (each plotted at the time it forecasts), detection gaps
  shaded, and the setpoints.

A plain video gets the operator's ``start`` command at its first tick.  ``--no-mpc``: detection and forecast only (the same forecaster driver, no mission, no setpoints).

Telemetry (``--telemetry``): a CSV with a header ``t_s, x_m, y_m, z_m`` (NED), optional ``vx_m_s, vy_m_s,
vz_m_s``, ``ax_m_s2, ay_m_s2, az_m_s2``, ``yaw_rate_rad_s``, ``fc_time_boot_ms``, and the attitude as ``qw, qx,
qy, qz`` (body FRD → NED) or ``roll_rad, pitch_rad, yaw_rad``; its ``t_s`` is on the video's clock.  Or a MAVLink
``.tlog`` (pymavlink): ATTITUDE_QUATERNION or ATTITUDE plus LOCAL_POSITION_NED, on ``time_boot_ms``; the first
message is aligned with the first frame unless ``--telemetry-offset-s`` says otherwise (video time = telemetry time
− offset).  Without telemetry the camera is taken as level and still at the NED origin.

Exit codes: 0 done, 2 bad input (unreadable video, calibration, telemetry, flight record or config; the reason is
printed).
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
    parser.add_argument("--video", help="video file, image directory or glob of images (required without --flight); "
                                        "a flight record directory is read as --flight")
    parser.add_argument("--flight", help="a flight record directory (recorded with the camera) to replay")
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
                acc = (num("ax_m_s2", 0.0), num("ay_m_s2", 0.0), num("az_m_s2", 0.0))
                yaw_rate = num("yaw_rate_rad_s", 0.0)
                boot = row.get("fc_time_boot_ms")
                boot_ms = int(float(boot)) if boot not in (None, "") else None
                q = ((num("qw"), num("qx"), num("qy"), num("qz")) if has_q
                     else _quat_from_rpy(num("roll_rad"), num("pitch_rad"), num("yaw_rad")))
            except ValueError as e:
                raise InputError(f"{path}:{line}: {e}") from None
            if np.linalg.norm(q) < 1e-6:
                raise InputError(f"{path}:{line}: zero quaternion")
            if out and t <= out[-1].t_s:
                raise InputError(f"{path}:{line}: t_s must increase ({t + offset_s} after {out[-1].t_s + offset_s})")
            out.append(VehicleState(t, pos, vel, acc, q, yaw_rate, boot_ms))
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


# ----------------------------------------------------------------------------------------------- flight records


class RecordedCamera:
    """The frames of a flight record in recording order (``camera/frames.csv``), with the time each reached the
    companion.  Same reading interface as :class:`FileSource` (``read``, ``declared_frames``, ``stats.corrupt``)."""

    def __init__(self, run_dir: Path):
        from companion.adapters.camera import CameraStats
        from companion.recorder import read_camera_index

        try:
            self.index = read_camera_index(run_dir)
        except OSError as e:
            raise InputError(f"{run_dir}: no camera recording ({e.strerror or e})") from None
        if not self.index:
            raise InputError(f"{run_dir / 'camera' / 'frames.csv'}: no frames recorded")
        self.dir = Path(run_dir) / "camera"
        self.declared_frames = len(self.index)
        self.stats = CameraStats()
        self._i = 0
        self.last_received_s = float("nan")

    def read(self):
        import cv2

        from companion.adapters.camera import Frame, to_gray

        while self._i < len(self.index):
            seq, t_cap, name, t_recv = self.index[self._i]
            self._i += 1
            img = cv2.imread(str(self.dir / name), cv2.IMREAD_UNCHANGED)
            if img is None or img.size == 0:
                self.stats.corrupt += 1
                continue
            self.stats.frames += 1
            self.last_received_s = t_recv
            return Frame(t_cap, seq, to_gray(img))
        return None

    def close(self) -> None:
        return None


def read_fc_status(cols: dict) -> list:
    """The flight-controller status the flight saw at each tick, from a record's ``ticks.csv`` columns."""
    from companion.messages import FlightControllerStatus

    out = []
    for i, t in enumerate(cols["t_s"]):
        mode = cols["fc_mode"][i]
        if not isinstance(mode, str) or mode == "":
            continue  # no FC status at that tick
        boot = cols["fc_time_boot_ms"][i]
        thrust = cols.get("fc_thrust_fraction", [float("nan")] * len(cols["t_s"]))[i]
        out.append(FlightControllerStatus(float(t), bool(cols["fc_armed"][i]), mode, int(cols["fc_landed_state"][i]),
                                          float(cols["battery_fraction"][i]), True, float(thrust),
                                          int(boot) if math.isfinite(boot) else None))
    return out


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


def _forecast_at(fc, t_s: float):
    """(roll, pitch, tilt) of forecast ``fc`` at time ``t_s`` (nearest grid step), NaN outside its grid."""
    if fc is None or fc.step_s <= 0:
        return (float("nan"),) * 3
    k = int(round((t_s - fc.t0_s) / fc.step_s))
    if 0 <= k < len(fc.roll_rad):
        return float(fc.roll_rad[k]), float(fc.pitch_rad[k]), float(fc.tilt_rad[k])
    return (float("nan"),) * 3


def _is_flight_record(path: Path) -> bool:
    """A flight record directory recorded with the camera (``ticks.csv`` and ``camera/frames.csv``)."""
    return path.is_dir() and (path / "ticks.csv").is_file() and (path / "camera" / "frames.csv").is_file()


def _inputs(args: argparse.Namespace):
    """Config, frame source, calibration, telemetry and (for --flight) the recorded ticks and FC status."""
    flight = Path(args.flight) if args.flight else None
    if flight is None and args.video and _is_flight_record(Path(args.video)):
        args.flight, args.video = args.video, None      # --video RUN_DIR: the recorder's camera recording
        flight = Path(args.flight)
    if flight is None and not args.video:
        raise InputError("--video or --flight is required")
    if flight is not None and not (flight / "ticks.csv").is_file():
        raise InputError(f"{flight}: not a flight record (no ticks.csv)")
    cfg_path = args.config or (str(flight / "config.yaml") if flight is not None and (flight / "config.yaml").is_file()
                               else None)
    try:
        cfg = load_config(cfg_path) if cfg_path else CompanionConfig()
    except ConfigError as e:
        raise InputError("config problems:\n  " + "\n  ".join(str(p) for p in e.problems)) from None
    if flight is not None and not args.video:
        source = RecordedCamera(flight)
    else:
        try:
            source = FileSource(args.video, cfg.camera.fps)
        except (OSError, ValueError) as e:
            raise InputError(str(e)) from None
    calib_path = args.calib or (str(flight / "camera.yaml") if flight is not None and (flight / "camera.yaml").is_file()
                                else cfg.camera.calibration_file)
    telemetry = args.telemetry or (str(flight / "telemetry.csv") if flight is not None else None)
    offset = args.telemetry_offset_s if args.telemetry_offset_s is not None or flight is None else 0.0
    states = read_telemetry(telemetry, offset) if telemetry else None
    ticks_t, fc_records = None, None
    if flight is not None:
        from companion.recorder import read_ticks

        try:
            cols = read_ticks(flight)
        except (OSError, ValueError) as e:
            raise InputError(f"{flight / 'ticks.csv'}: {e}") from None
        ticks_t = [float(t) for t in cols["t_s"]]
        fc_records = read_fc_status(cols)
    return cfg, source, calib_path, states, ticks_t, fc_records


def run(args: argparse.Namespace) -> dict:
    cfg, source, calib_path, states, ticks_t, fc_records = _inputs(args)
    first = source.read()
    if first is None:
        raise InputError(f"{args.video or args.flight}: no readable frame")
    h_px, w_px = first.image.shape
    try:
        calib = load_calibration(calib_path).scaled_to(w_px, h_px) if calib_path else default_calibration(w_px, h_px)
    except CalibrationError as e:
        raise InputError(str(e)) from None

    from companion.adapters.replay import ReplayPort
    from companion.core import Core
    from companion.deck_frames import FrameAnalyser
    from companion.forecast_driver import InlineForecaster
    from companion.messages import DeckObservation
    from companion.pipeline.forecaster import make_forecaster
    from companion.pipeline.geometry import still_level_vehicle
    from companion.recorder import Recorder
    from companion.runner import TickInputs, TickRunner

    out_dir = Path(args.output)
    try:
        rec = Recorder(out_dir, exact_dir=True)
    except OSError as e:
        raise InputError(f"{out_dir}: cannot create ({e.strerror or e})") from None
    vision = FrameAnalyser(cfg, calib, owner="dry-run")
    forecaster = InlineForecaster(make_forecaster, cfg.forecast)
    port = ReplayPort(states, fc_records, t0_s=ticks_t[0] if ticks_t else first.t_capture_s)
    runner = None
    if not args.no_mpc:
        core = Core.from_config(cfg, autostart=True, clock_for_solve=time.perf_counter, forecaster=forecaster)
        runner = TickRunner(cfg, core, port, rec)
    period_s = 1.0 / cfg.mission.control_rate_hz

    header = ["t_s", "seq", "mode", "tag_ids", "reprojection_error_px", "deck_x_m", "deck_y_m", "deck_z_m",
              "deck_roll_rad", "deck_pitch_rad", "deck_yaw_rad", "deck_tilt_rad", "sigma_tilt_rad",
              "forecast_ready", "forecast_model"]
    for h in HORIZONS_S:
        header += [f"forecast_roll_{h:g}s_rad", f"forecast_pitch_{h:g}s_rad", f"forecast_tilt_{h:g}s_rad"]
    header += ["setpoint_vn_m_s", "setpoint_ve_m_s", "setpoint_vd_m_s", "setpoint_yaw_rate_rad_s", "mpc_status",
               "processing_ms"]
    rows_t, rows_tilt, rows_fc, rows_sp, rows_det = [], [], {h: [] for h in HORIZONS_S}, [], []
    summary = _Summary(tilts=[])
    total = source.declared_frames
    t_start = time.monotonic()
    n_state = 0
    last_pose_t = -math.inf

    def received(frame) -> float:
        t_recv = getattr(source, "last_received_s", float("nan"))
        return t_recv if math.isfinite(t_recv) else frame.t_capture_s

    tick_iter = iter(ticks_t) if ticks_t is not None else None
    next_tick = next(tick_iter) if tick_iter is not None else first.t_capture_s
    frame, t_recv = first, received(first)
    with open(out_dir / "frames.csv", "w", newline="", encoding="utf-8") as fcsv:
        w = csv.writer(fcsv)
        w.writerow(header)
        while next_tick is not None:
            t = next_tick
            port.advance_to(t)
            while states and n_state < len(states) and states[n_state].t_s <= t + 1e-9:
                vision.history.append(states[n_state])  # the telemetry received by this tick
                n_state += 1
            taken = []  # (frame, track result, deck pose, ms) taken in at this tick
            while frame is not None and t_recv <= t + 1e-6:
                summary.frames += 1
                c0 = time.perf_counter()
                res, deck, _ = vision.analyse(frame, None if states else still_level_vehicle(frame.t_capture_s))
                taken.append((frame, res, deck, (time.perf_counter() - c0) * 1e3))
                if summary.frames % 10 == 0:
                    _progress(summary.frames, total, t_start)
                frame = source.read()
                t_recv = received(frame) if frame is not None else math.inf
            poses = tuple(d for _, _, d, _ in taken if d is not None)
            if runner is not None:
                # A plain video: the operator's start command at the first tick (a flight record's mission started
                # as it did in flight: autostart in its config).
                cmd = "start" if ticks_t is None and runner.ticks == 0 else None
                out = runner.tick(TickInputs(t, poses, cmd)).output
                fc, ready = out.forecast, bool(out.record["forecast_ready"])
                sp = out.setpoint
                status = str(out.record["mpc_status"])
            else:
                for d in poses:  # the core's intake rule: finite, in time order
                    if d.t_s > last_pose_t and all(math.isfinite(x) for x in (d.roll_rad, d.pitch_rad, *d.position_ned_m)):
                        forecaster.update(DeckObservation(d.t_s, d.roll_rad, d.pitch_rad, d.position_ned_m[2]))
                        last_pose_t = d.t_s
                try:
                    fc = forecaster.forecast(t)
                except LookupError:
                    fc = None
                ready, sp, status = bool(fc is not None and fc.ready), None, ""
            for fr, res, deck, proc_ms in taken:
                fc_vals = [_forecast_at(fc, fr.t_capture_s + h) for h in HORIZONS_S]
                if deck is not None:
                    summary.detected += 1
                    summary.tilts.append(deck.tilt_rad)
                pose = res.pose
                row = [_fmt(fr.t_capture_s, 9), fr.seq, res.mode, " ".join(str(i) for i in (pose.tag_ids if pose else ())),
                       _fmt(pose.reprojection_error_px if pose else None, 4)]
                if deck is not None:
                    row += [_fmt(deck.position_ned_m[0]), _fmt(deck.position_ned_m[1]), _fmt(deck.position_ned_m[2]),
                            _fmt(deck.roll_rad), _fmt(deck.pitch_rad), _fmt(deck.yaw_rad), _fmt(deck.tilt_rad),
                            _fmt(deck.sigma_tilt_rad, 4)]
                else:
                    row += [""] * 8
                row += [int(ready), fc.model if fc is not None else ""]
                for r, p, tl in fc_vals:
                    row += [_fmt(r), _fmt(p), _fmt(tl)]
                spv = (*sp.velocity_ned_m_s, sp.yaw_rate_rad_s) if sp is not None else None
                row += [_fmt(float(x)) for x in spv] if spv is not None else [""] * 4
                row += [status, _fmt(proc_ms, 4)]
                w.writerow(row)
                rows_t.append(fr.t_capture_s)
                rows_tilt.append(deck.tilt_rad if deck is not None else float("nan"))
                rows_det.append(deck is not None)
                for h, (_, _, tl) in zip(HORIZONS_S, fc_vals):
                    rows_fc[h].append(tl if ready else float("nan"))
                rows_sp.append(spv if spv is not None else (float("nan"),) * 4)
            if tick_iter is not None:
                next_tick = next(tick_iter, None)
            else:
                next_tick = t + period_s if frame is not None else None
    _progress(summary.frames, total, t_start)
    print(file=sys.stderr)
    summary.corrupt = source.stats.corrupt
    source.close()
    run_summary = runner.summary() if runner is not None else {}
    rec.write_summary({**run_summary, "frames": summary.frames, "detected": summary.detected,
                       "corrupt": summary.corrupt})
    rec.close()
    _plot(out_dir / "report.png", np.array(rows_t), np.array(rows_tilt), {h: np.array(v) for h, v in rows_fc.items()},
          np.array(rows_sp, float).reshape(-1, 4), np.array(rows_det, bool), args.video or args.flight)
    tilts_deg = np.degrees(np.array(summary.tilts)) if summary.tilts else np.array([])
    return {"frames": summary.frames, "detected": summary.detected, "corrupt": summary.corrupt,
            "tilt_deg": {"median": float(np.median(tilts_deg)) if tilts_deg.size else None,
                         "max": float(np.max(tilts_deg)) if tilts_deg.size else None},
            "ticks": run_summary.get("ticks", 0), "setpoints": len(port.setpoints),
            "final_phase": run_summary.get("final_phase"), "output": str(out_dir)}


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
        print(json.dumps({k: summary[k] for k in ("frames", "detected", "corrupt", "tilt_deg", "ticks", "setpoints",
                                                  "final_phase")}))
    else:
        td = summary["tilt_deg"]
        tilt = f"tilt median {td['median']:.2f} deg, max {td['max']:.2f} deg" if td["median"] is not None else "no tilt"
        print(f"dry-run: {summary['frames']} frames, {summary['detected']} with a deck pose, {summary['corrupt']} corrupt; "
              f"{tilt}; {summary['ticks']} ticks, {summary['setpoints']} setpoints, final phase "
              f"{summary['final_phase']}; wrote {summary['output']}/ticks.csv, frames.csv and report.png")
    return 0
