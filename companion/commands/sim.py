"""`companion sim [--scenario NAME] [--json]`: start the SITL stub and the daemon together, report the landing.

Two real processes on loopback: ``companion-sitl run`` (PX4-like MAVLink vehicle, sea, deck and camera stream; it
listens on OS-chosen ports and prints them) and ``companion run`` (the daemon, exactly what systemd starts, with a
config derived from ``--config`` pointing at those ports, the SITL's camera calibration and pad layout).  When the
daemon ends its mission the SITL's own touchdown record (ground truth: deck tilt, sink speed relative to the deck,
offset from the pad centre) is fetched over its control channel and combined with the daemon's flight record
(phases, time since the forecast was ready) into the landing report; plots go into the run directory
(``companion report RUN_DIR`` regenerates them).

JSON (``--json``): ``{"landed": bool, "touchdown": {"tilt_deg", "sink_m_s", "offset_m", "time_since_ready_s"},
"phases": {phase: seconds}, "run_dir": ..., ...}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from companion.config import ConfigError, default_config_path, load_config, to_plain


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper-harsh", help="SITL scenario (default paper-harsh)")
    parser.add_argument("--config", default=None, help="base daemon config (default: the shipped defaults)")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    parser.add_argument("--json", action="store_true", help="print the landing report as JSON")
    parser.add_argument("--record-dir", default=None, help="where run directories go (default recorder.directory)")
    parser.add_argument("--timeout-s", type=float, default=420.0, help="give up after this long (default 420)")
    parser.add_argument("--no-plots", action="store_true", help="skip the report plots")
    parser.add_argument("--lockstep", action="store_true",
                        help="no processes: run the same per-tick core against sitl.world.World in lockstep, faster "
                             "than real time (camera rendered and analysed by the same vision code)")
    parser.add_argument("--truth-deck", action="store_true",
                        help="with --lockstep: feed the true deck pose (+ noise) instead of rendering the camera")
    parser.add_argument("--duration-s", type=float, default=300.0, help="with --lockstep: simulated time limit")
    parser.add_argument("--seeds", type=int, default=0,
                        help="with --lockstep: a campaign over seeds 1..N, printing landing statistics (DESIGN.md §7)")
    from companion.commands import sim_external

    sim_external.configure(parser)


# ---------------------------------------------------------------------------------------------------- lockstep


def run_lockstep(base_cfg, scenario: str, seed: int | None = None, duration_s: float = 300.0,
                 camera: bool = True, record_dir: str | None = None, noise_rad: float = 0.005) -> dict:
    """The per-tick :class:`companion.core.Core` (real forecaster and MPC) against :class:`sitl.world.World` on the
    simulation clock: telemetry from the world's true state, setpoints and actions straight into the world, deck poses
    from the rendered camera through the vision pipeline (``camera``) or from the true deck plus Gaussian noise.
    Returns the landing report (same shape as the real-time one)."""
    import numpy as np

    from companion.core import Core, CoreInputs
    from companion.messages import DeckPose, FlightControllerStatus, VehicleState
    from sitl.world import World

    world = World(scenario, seed=seed)
    sc = world.scenario
    tags = tuple((t[0], t[1], t[2], t[3]) for t in sc.deck.tags)
    from companion.schema.vision import TagSpec

    cfg = dataclasses.replace(
        base_cfg, vision=dataclasses.replace(base_cfg.vision, pad_tags=tuple(TagSpec(int(i), float(sz), float(x), float(y))
                                                                           for i, sz, x, y in tags)),
        camera=dataclasses.replace(base_cfg.camera, width_px=sc.camera.width_px, height_px=sc.camera.height_px,
                                   fps=sc.camera.fps, extrinsic_translation_m=tuple(sc.camera.extrinsic_translation_m),
                                   extrinsic_rpy_deg=tuple(sc.camera.extrinsic_rpy_deg)))
    core = Core.from_config(cfg, autostart=True)
    rng = np.random.default_rng(0 if seed is None else seed)
    vision = None
    if camera:
        from companion.adapters.camera import Frame
        from companion.pipeline.detect import DetectorSettings, make_backend
        from companion.pipeline.geometry import Extrinsics
        from companion.pipeline.pose import PadTracker
        from companion.vision_worker import VehicleHistory, analyse_frame

        c = sc.camera
        K = np.array([[c.fx_px, 0.0, c.cx_px], [0.0, c.fy_px, c.cy_px], [0.0, 0.0, 1.0]])
        history = VehicleHistory()
        vision = (make_backend(DetectorSettings.from_config(cfg.vision)),
                  PadTracker.from_config(cfg.vision, K, np.zeros(5)),
                  Extrinsics.from_config(cfg.camera.extrinsic_translation_m, cfg.camera.extrinsic_rpy_deg), history,
                  Frame, analyse_frame)
        world.enable_camera(True)
    rec = None
    if record_dir:
        from companion.recorder import Recorder

        rec = Recorder(record_dir, f"lockstep-{scenario}")
    period = 1.0 / cfg.mission.control_rate_hz
    next_frame = 0.0
    pending: list = []
    phase_t: dict[str, float] = {}
    last_phase, last_t = None, 0.0
    while world.t_s < duration_s:
        world.step(period)
        t = world.t_s
        v = world.vehicle_state
        vs = VehicleState(t, v.position_ned_m, v.velocity_ned_m_s, v.acceleration_ned_m_s2, v.quaternion,
                          v.body_rates_rad_s[2], int(t * 1000))
        fc = FlightControllerStatus(t, v.armed, v.mode, v.landed_state, v.battery_remaining, True,
                                    float(v.thrust_ratio), int(t * 1000))
        if vision is not None:
            backend, tracker, extr, history, Frame, analyse = vision
            history.append(vs)
            for t_cap, seq, img in world.camera_frames():
                _, deck, _ = analyse(tracker, backend, Frame(t_capture_s=t_cap, seq=seq, image=img), extr,
                                     history.at(t_cap))
                if deck is not None:
                    pending.append(deck)
        else:
            while next_frame <= t:
                d = world.deck_state
                r = d.roll_rad + rng.normal(0.0, noise_rad)
                p = d.pitch_rad + rng.normal(0.0, noise_rad)
                pending.append(DeckPose(t, tuple(float(x) for x in d.centre_ned_m), r, p, 0.0,
                                        math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p))))))
                next_frame += 1.0 / sc.camera.fps
        out = core.step(CoreInputs(vs, fc, tuple(pending)), t)
        pending = []
        if out.setpoint is not None:
            world.send_velocity_ned(out.setpoint.velocity_ned_m_s, out.setpoint.yaw_rate_rad_s)
        for a in out.actions:
            if a == "arm":
                world.arm()
            elif a == "start_offboard":
                world.set_mode("OFFBOARD")
            elif a == "disarm":
                world.disarm(force=cfg.autopilot.force_disarm_on_touchdown)
            elif a == "hand_back":
                world.hold()
        if rec is not None:
            rec.row(out.record)
            for e in out.events:
                rec.event(t, e)
        if last_phase is not None:
            phase_t[last_phase] = phase_t.get(last_phase, 0.0) + (t - last_t)
        last_phase, last_t = out.phase, t
        if core.phase.value in ("DONE", "HANDED_BACK", "FAILED", "STAND_DOWN"):
            break
    tds = [r.as_dict() for r in world.touchdowns]
    td_core = core.touchdown_summary() or {}
    report = {"scenario": scenario, "mode": "lockstep", "camera": camera, "landed": core.phase.value == "DONE" and bool(tds),
              "final_phase": core.phase.value, "attempts": core.mission.attempt, "sim_time_s": round(world.t_s, 2),
              "phases": {k: round(x, 2) for k, x in phase_t.items()}, "touchdown": None,
              "run_dir": str(rec.dir) if rec is not None else None,
              "loop": {"ticks": core.ticks, "overruns": 0, "late_max_ms": 0.0, "deadman_trips": 0,
                       "mpc_fallbacks": core.mpc_fallbacks}}
    if tds:
        td = tds[0]
        since = td_core.get("time_since_ready_s")
        report["touchdown"] = {"tilt_deg": td["deck_tilt_deg"], "sink_m_s": td["sink_speed_m_s"], "offset_m": td["offset_m"],
                               "time_since_ready_s": since if since is not None and math.isfinite(since) else None,
                               "success": td["success"]}
    if rec is not None:
        rec.write_summary(report)
        rec.close()
    return report


# ---------------------------------------------------------------------------------------------------- SITL process


class SitlProcess:
    """``companion-sitl run`` as a child process on OS-chosen loopback ports (``info`` = its ready line)."""

    def __init__(self, scenario: str, workdir: Path, seed: int | None = None, ready_timeout_s: float = 30.0,
                 extra: list[str] | None = None):
        self.calibration_file = str(workdir / "sitl-camera.yaml")
        cmd = [sys.executable, "-m", "sitl.cli", "run", "--scenario", scenario, "--mavlink", "udpin://127.0.0.1:0",
               "--gcs", "none", "--camera-port", "0", "--control-port", "0", "--calib-out", self.calibration_file]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        cmd += extra or []
        self.log_path = workdir / "sitl.log"
        self._log = open(self.log_path, "w", encoding="utf-8")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     cwd=str(Path(__file__).resolve().parents[2]))
        self.info: dict = {}
        self.done: dict | None = None
        t_end = time.monotonic() + ready_timeout_s
        line = ""
        while time.monotonic() < t_end:
            line = self.proc.stdout.readline()
            if not line:
                break
            if line.startswith("companion-sitl ready "):
                self.info = json.loads(line.split(" ", 2)[2])
                break
        if not self.info:
            self.stop()
            raise RuntimeError(f"SITL did not start (see {self.log_path}): {line.strip()}")
        self._reader = threading.Thread(target=self._read_rest, daemon=True)
        self._reader.start()

    def _read_rest(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("companion-sitl done "):
                self.done = json.loads(line.split(" ", 2)[2])

    @property
    def mavlink_port(self) -> int:
        return int(self.info["mavlink_local_ports"][0])

    def control(self, request: dict, timeout_s: float = 2.0) -> dict:
        """One request on the SITL's JSON control channel (event injection, params, state query)."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout_s)
            s.sendto(json.dumps(request).encode(), ("127.0.0.1", int(self.info["control_port"])))
            return json.loads(s.recv(1 << 20).decode())

    def state(self) -> dict:
        return self.control({"query": "state"})["state"]

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if hasattr(self, "_reader"):
            self._reader.join(2.0)
        self._log.close()


def daemon_config_for(base, sitl: SitlProcess, record_dir: str):
    """The daemon config for a SITL run: its MAVLink port, camera stream, calibration and pad layout."""
    from companion.schema.vision import TagSpec

    cam = sitl.info["camera"]
    tags = tuple(TagSpec(id=int(t[0]), size_m=float(t[1]), x_m=float(t[2]), y_m=float(t[3])) for t in cam["tags"])
    return dataclasses.replace(
        base,
        autopilot=dataclasses.replace(base.autopilot, connection_url=f"udpout://127.0.0.1:{sitl.mavlink_port}"),
        camera=dataclasses.replace(base.camera, source="sitl", sitl_host="127.0.0.1", sitl_port=int(sitl.info["camera_port"]),
                                   calibration_file=sitl.calibration_file, width_px=int(cam["width_px"]),
                                   height_px=int(cam["height_px"]), fps=float(cam["fps"]),
                                   extrinsic_translation_m=tuple(cam["extrinsic_translation_m"]),
                                   extrinsic_rpy_deg=tuple(cam["extrinsic_rpy_deg"])),
        vision=dataclasses.replace(base.vision, pad_tags=tags),
        recorder=dataclasses.replace(base.recorder, directory=record_dir),
        mission=dataclasses.replace(base.mission, autostart=True),
    )


def write_config(cfg, path: Path) -> None:
    import yaml

    path.write_text("# generated by companion sim\n" + yaml.safe_dump(to_plain(cfg), sort_keys=False), encoding="utf-8")


def start_daemon(config_path: Path, workdir: Path, name: str, extra: list[str] | None = None) -> subprocess.Popen:
    """``companion run`` as a child process (the real daemon); stderr → ``daemon.log`` in ``workdir``."""
    log = open(workdir / f"daemon-{name}.log", "w", encoding="utf-8")
    cmd = [sys.executable, "-m", "companion", "run", "--config", str(config_path), "--name", name] + (extra or [])
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, cwd=str(Path(__file__).resolve().parents[2]))
    p._companion_log = log  # closed by finish_daemon
    return p


def finish_daemon(p: subprocess.Popen, timeout_s: float) -> tuple[int, dict]:
    try:
        out, _ = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGTERM)
        try:
            out, _ = p.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
    p._companion_log.close()
    result: dict = {}
    for line in (out or "").splitlines():
        if line.startswith("companion run: {"):
            result = json.loads(line.split(": ", 1)[1])
    return p.returncode, result


# ---------------------------------------------------------------------------------------------------- the report


def landing_report(run_dir: Path, touchdowns: list[dict], scenario: str) -> dict:
    """Combine the SITL's touchdown record (ground truth) with the daemon's summary into the landing report."""
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    td_daemon = summary.get("touchdown") or {}
    landed = summary.get("final_phase") == "DONE" and bool(touchdowns)
    report: dict = {"scenario": scenario, "landed": landed, "run_dir": str(run_dir),
                    "final_phase": summary.get("final_phase"), "phases": summary.get("phase_durations_s", {}),
                    "attempts": summary.get("attempts"), "touchdown": None,
                    "loop": {k: summary.get(k) for k in ("ticks", "overruns", "late_max_ms", "step_ms_max",
                                                         "deadman_trips", "mpc_fallbacks")}}
    if touchdowns:
        td = touchdowns[0]
        since = td_daemon.get("time_since_ready_s")
        report["touchdown"] = {
            "tilt_deg": td["deck_tilt_deg"], "sink_m_s": td["sink_speed_m_s"], "offset_m": td["offset_m"],
            "time_since_ready_s": since if since is None or math.isfinite(since) else None,
            "success": td["success"], "vehicle_deck_angle_deg": td.get("vehicle_deck_angle_deg"),
            "detected_by_daemon": td_daemon.get("reason"),
        }
    return report


def format_report(r: dict) -> str:
    lines = [f"landing report — scenario {r['scenario']}: {'LANDED' if r['landed'] else 'NOT LANDED'} "
             f"(final phase {r['final_phase']}, attempts {r['attempts']})"]
    td = r.get("touchdown")
    if td:
        since = td["time_since_ready_s"]
        lines.append(f"  touchdown: deck tilt {td['tilt_deg']:.2f} deg ({'< 20 deg: success' if td['success'] else '>= 20 deg'}), "
                     f"sink {td['sink_m_s']:.2f} m/s, offset {td['offset_m']:.3f} m, "
                     f"{'%.1f s' % since if since is not None else 'n/a'} after the forecast was ready")
    phases = r.get("phases") or {}
    if phases:
        lines.append("  phases: " + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    loop = r.get("loop") or {}
    lines.append(f"  control loop: {loop.get('ticks')} ticks, {loop.get('overruns')} overruns, "
                 f"max late {loop.get('late_max_ms')} ms, deadman trips {loop.get('deadman_trips')}")
    lines.append(f"  record: {r['run_dir']}")
    return "\n".join(lines)


def campaign_stats(reports: list[dict]) -> dict:
    """Landing statistics of a campaign (DESIGN.md §7): success = landed with deck tilt < 20°; shares of touchdowns
    under 5/10/15/20°; medians of sink speed, offset and time since the forecast was ready."""
    import numpy as np

    tds = [r["touchdown"] for r in reports if r.get("landed") and r.get("touchdown")]
    tilt = np.array([t["tilt_deg"] for t in tds])
    n = len(reports)

    def med(key):
        v = [t[key] for t in tds if t.get(key) is not None]
        return round(float(np.median(v)), 3) if v else None

    return {"runs": n, "landed": len(tds), "success": int(np.sum(tilt < 20.0)) if len(tilt) else 0,
            "share_under_deg": {str(d): round(float(np.sum(tilt < d)) / n, 3) if n else 0.0 for d in (5, 10, 15, 20)},
            "tilt_deg": {"median": round(float(np.median(tilt)), 2) if len(tilt) else None,
                         "max": round(float(np.max(tilt)), 2) if len(tilt) else None},
            "sink_m_s_median": med("sink_m_s"), "offset_m_median": med("offset_m"),
            "time_since_ready_s_median": med("time_since_ready_s"),
            "attempts_mean": round(float(np.mean([r["attempts"] for r in reports])), 2) if reports else None}


def _campaign(base, args, record_dir: str) -> int:
    reports = []
    for seed in range(1, args.seeds + 1):
        r = run_lockstep(base, args.scenario, seed, args.duration_s, camera=not args.truth_deck)
        reports.append(r)
        td = r["touchdown"] or {}
        if not args.json:
            print(f"seed {seed}: {'landed' if r['landed'] else 'NOT landed'} ({r['final_phase']}, {r['attempts']} attempt(s))"
                  + (f", tilt {td['tilt_deg']:.2f} deg, sink {td['sink_m_s']:.2f} m/s, offset {td['offset_m']:.2f} m"
                     if td else ""), flush=True)
    stats = campaign_stats(reports)
    if args.json:
        print(json.dumps({"scenario": args.scenario, "mode": "lockstep", "camera": not args.truth_deck, **stats,
                          "runs_detail": reports}, indent=2))
    else:
        print(f"campaign {args.scenario} ({'camera' if not args.truth_deck else 'truth deck'}), {stats['runs']} runs: "
              f"{stats['landed']} landed, {stats['success']} under 20 deg; shares under 5/10/15/20 deg: "
              + "/".join(f"{v:.0%}" for v in stats["share_under_deg"].values())
              + f"; median tilt {stats['tilt_deg']['median']} deg, sink {stats['sink_m_s_median']} m/s, "
                f"offset {stats['offset_m_median']} m, {stats['time_since_ready_s_median']} s after ready")
    return 0 if stats["landed"] == stats["runs"] else 1


def main(args: argparse.Namespace) -> int:
    path = args.config or str(default_config_path())
    try:
        base = load_config(path)
    except ConfigError as exc:
        print(exc.report(path), file=sys.stderr)
        return 2
    from sitl.scenario import ScenarioError, load_scenario

    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"companion sim: {exc}", file=sys.stderr)
        return 2
    record_dir = args.record_dir or base.recorder.directory
    Path(record_dir).mkdir(parents=True, exist_ok=True)
    if getattr(args, "external", None):
        from companion.commands import sim_external

        return sim_external.main(args, base, record_dir)
    if args.lockstep and args.seeds > 0:
        return _campaign(base, args, record_dir)
    if args.lockstep:
        report = run_lockstep(base, args.scenario, args.seed, args.duration_s, camera=not args.truth_deck,
                              record_dir=record_dir)
        print(json.dumps(report, indent=2) if args.json else format_report(report))
        return 0 if report["landed"] else 1
    work = Path(tempfile.mkdtemp(prefix="sim-", dir=record_dir))
    sitl = SitlProcess(args.scenario, work, seed=args.seed)
    daemon = None
    try:
        cfg = daemon_config_for(base, sitl, record_dir)
        cfg_path = work / "daemon.yaml"
        write_config(cfg, cfg_path)
        name = f"sim-{args.scenario}"
        daemon = start_daemon(cfg_path, work, name)
        print(f"companion sim: SITL {args.scenario} on 127.0.0.1:{sitl.mavlink_port}, daemon pid {daemon.pid}; "
              f"logs in {work}", file=sys.stderr, flush=True)
        code, result = finish_daemon(daemon, args.timeout_s)
        try:
            touchdowns = sitl.state().get("touchdowns", [])
        except (OSError, ValueError, KeyError):
            touchdowns = []
    finally:
        if daemon is not None and daemon.poll() is None:  # interrupted: stop the daemon gracefully first
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(15)
            except subprocess.TimeoutExpired:
                daemon.kill()
        sitl.stop()
    if sitl.done and not touchdowns:
        touchdowns = sitl.done.get("touchdowns", [])
    if not result.get("run_dir"):
        print(f"companion sim: the daemon exited with code {code} without a run record (see {work})", file=sys.stderr)
        return 1
    run_dir = Path(result["run_dir"])
    report = landing_report(run_dir, touchdowns, args.scenario)
    report["daemon_exit_code"] = code
    (run_dir / "landing.json").write_text(json.dumps(report, indent=2) + "\n")
    if not args.no_plots:
        try:
            from companion.commands.report import make_plots

            report["plots"] = [str(p) for p in make_plots(run_dir)]
        except Exception as exc:
            print(f"companion sim: plots failed: {exc!r}", file=sys.stderr)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0 if report["landed"] else 1
