"""`companion sim [--scenario NAME] [--json]`: start the SITL stub and the daemon together, report the landing.

Two real processes on loopback: ``companion-sitl run`` (PX4-like MAVLink vehicle, sea, deck and camera stream; it
listens on OS-chosen ports and prints them) and ``companion run`` (the daemon, exactly what systemd starts, with a
config derived from ``--config`` pointing at those ports, the SITL's camera calibration and pad layout).  When the
daemon ends its mission the SITL's own touchdown record (ground truth: deck tilt, sink speed relative to the deck,
offset from the pad centre) is fetched over its control channel and combined with the daemon's flight record
(phases, time since the forecast was ready) into the landing report; plots go into the run directory
(``companion report RUN_DIR`` regenerates them).  The daemon reports its phase to ``companion sim`` as it would to
systemd (:class:`PhaseWatch`); once it is in a final phase that it does not leave on its own (a STAND_DOWN: nobody
sends the restart command in a simulation) it is stopped gracefully, instead of waiting out ``--timeout-s``.

``--lockstep`` runs the same tick (:class:`companion.runner.TickRunner`) against the SITL world in-process on the
simulation clock instead.  JSON (``--json``): the landing report of :func:`companion.runner.landing_report`, the same
shape for both (``{"landed": bool, "touchdown": {"tilt_deg", "sink_m_s", "offset_m", "time_since_ready_s", ...},
"phases": {phase: seconds}, "run_dir": ..., "loop": {...}}``).  ``--lockstep --seeds N``: the landing campaign
(:mod:`companion.campaign`; this module only parses and checks its options).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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
from companion.runner import format_report, landing_report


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
                        help="with --lockstep: a campaign over N seeds (companion.campaign: parallel runs, "
                             "statistics with Wilson intervals, run directory with summary.json/.md, runs.csv, plots)")
    parser.add_argument("--seed-from", type=int, default=1, help="campaign: first seed (default 1)")
    parser.add_argument("--jobs", type=int, default=0,
                        help="campaign: worker processes (default: the machine's cores); the figures do not depend on it")
    parser.add_argument("--controller", choices=("mpc_ne", "standard", "both"), default=None,
                        help="with --lockstep: MPC-NE, the paper's standard MPC baseline, or both (campaign only); "
                             "default: a campaign mpc_ne, one run the config's mpc.controller")
    parser.add_argument("--wind-m-s", type=float, nargs="+", default=None, metavar="W",
                        help="with --lockstep: override the scenario's mean wind (m/s, 0..12); several values = a "
                             "sweep (campaign only)")
    parser.add_argument("--camera", choices=("render", "pose-noise"), default="render",
                        help="with --lockstep: render the camera and run the detector, or draw deck poses from the "
                             "detector's fitted error model (companion.pose_noise; --truth-deck: the true deck + "
                             "0.005 rad); one run with a campaign's options flies that campaign's run of its seed")
    parser.add_argument("--pose-noise-fit", default=None, metavar="BENCH_JSON",
                        help="with --lockstep --camera pose-noise: fit the model to this `companion bench vision "
                             "--json` output (default: the bundled fit)")
    parser.add_argument("--output", default=None,
                        help="campaign: run directory (default <record-dir>/<UTC time>-campaign-<scenario>)")
    parser.add_argument("--faults", nargs="*", default=None, metavar="NAME",
                        help="the fault table (companion.faults): run the named faults (none named: all), score each "
                             "safe or not, write summary.json/summary.md in --output (with --seeds: into the "
                             "campaign's summary)")
    from companion.commands import sim_external

    sim_external.configure(parser)


# ---------------------------------------------------------------------------------------------------- lockstep


#: After the mission ends, the lockstep world runs on for at most this long (s) until the gear touches the deck.
LOCKSTEP_SETTLE_S = 3.0


class NoisyTruthDeck:
    """Deck poses from the simulated world's true deck (NED centre; roll/pitch + Gaussian noise ``noise_rad``, rad,
    from ``rng``) at the camera's frame times (``fps``), each stamped with the tick time ``t_s`` that delivers it:
    the lockstep loops' stand-in for the camera and detector (``deck_source(world, t_s)``)."""

    def __init__(self, rng, noise_rad: float, fps: float):
        self.rng, self.noise_rad, self.frame_period_s = rng, float(noise_rad), 1.0 / float(fps)
        self.next_frame_s = 0.0

    def __call__(self, world, t_s: float) -> list:
        from companion.messages import DeckPose, deck_tilt_rad

        poses = []
        while self.next_frame_s <= t_s:
            d = world.deck_state
            r = d.roll_rad + self.rng.normal(0.0, self.noise_rad)
            p = d.pitch_rad + self.rng.normal(0.0, self.noise_rad)
            poses.append(DeckPose(t_s, tuple(float(x) for x in d.centre_ned_m), r, p, 0.0, deck_tilt_rad(r, p)))
            self.next_frame_s += self.frame_period_s
        return poses


def camera_poses(vision, port, world, on_frame=None) -> list:
    """The deck poses of every frame the world's camera delivered since the last tick, analysed by the daemon's
    vision code (``vision``: :class:`companion.deck_frames.FrameAnalyser`, whose vehicle history first gets the
    port's current vehicle state).  ``on_frame(t_capture_s, seq, image)`` sees each frame before it is analysed."""
    from companion.adapters.camera import Frame

    vision.history.append(port.snapshot().vehicle)
    poses = []
    for t_cap, seq, img in world.camera_frames():
        if on_frame is not None:
            on_frame(t_cap, seq, img)
        _, deck, _ = vision.analyse(Frame(t_capture_s=t_cap, seq=seq, image=img))
        if deck is not None:
            poses.append(deck)
    return poses


def run_lockstep(base_cfg, scenario, seed: int | None = None, duration_s: float = 300.0,
                 camera: bool = True, record_dir: str | None = None, noise_rad: float = 0.005,
                 record_camera: bool = False, deck_source=None, on_tick=None) -> dict:
    """The daemon's tick (:class:`companion.runner.TickRunner`: real forecaster driven inline, real MPC, mission,
    safety filter) against :class:`sitl.world.World` through :class:`companion.adapters.sitl_world.WorldPort`, on
    the simulation clock: one tick every 1/control_rate_hz; deck poses from the rendered camera through the vision
    pipeline (``camera``; each frame analysed at the first tick after it is delivered, capture + latency) or from the
    true deck plus Gaussian noise (``noise_rad``).  With ``record_dir`` the run is recorded like a daemon run
    (ticks, events, telemetry of every tick, config, calibration; ``record_camera``: every frame, lossless, for
    ``companion dry-run --flight``).  ``deck_source(world, t_s) -> [DeckPose]`` (without ``camera``) replaces the
    true deck + noise (e.g. :class:`companion.pose_noise.PoseNoiseSource`).  ``on_tick(world, runner, result, t_s)``
    after every tick (fault injection: :mod:`companion.faults`).  ``scenario``: a bundled name, a YAML path or a loaded
    :class:`sitl.scenario.Scenario`; the run is named by :func:`scenario_label`.  Returns the landing report
    (:func:`companion.runner.landing_report`) with the world's ``crashed`` / ``ditched`` flags."""
    import numpy as np

    from companion.adapters.calibration import Calibration
    from companion.adapters.sitl_world import WorldPort
    from companion.core import Core
    from companion.forecast_driver import InlineForecaster
    from companion.pipeline.forecaster import make_forecaster
    from companion.runner import TickInputs, TickRunner, landing_report
    from sitl.world import World

    world = World(scenario, seed=seed)
    scenario = scenario_label(scenario)
    intr = world.camera().intrinsics()
    from companion.adapters.calibration import write_opencv_calibration

    rec = None
    scratch = None
    if record_dir:
        from companion.recorder import Recorder

        rec = Recorder(record_dir, f"lockstep-{scenario}")
        calibration_file = str(rec.dir / "camera.yaml")
    else:  # the daemon's config names the camera's calibration in every run (the mission sizes views with it)
        scratch = tempfile.TemporaryDirectory(prefix="lockstep-")
        calibration_file = str(Path(scratch.name) / "camera.yaml")
    write_opencv_calibration(calibration_file, _intrinsic_matrix(intr), np.zeros(5), intr["width_px"],
                             intr["height_px"])
    cfg = sitl_config(base_cfg, intr, calibration_file=calibration_file)
    if rec is not None:
        import yaml

        rec.write_config(yaml.safe_dump(to_plain(cfg), sort_keys=False))
        rec.write_meta({"scenario": scenario, "seed": world.seed, "mode": "lockstep", "camera": camera})
    core = Core.from_config(cfg, autostart=True, clock_for_solve=time.perf_counter,
                            forecaster=InlineForecaster(make_forecaster, cfg.forecast))
    port = WorldPort(world)
    runner = TickRunner(cfg, core, port, rec, record_telemetry=True, max_duration_s=None)
    if deck_source is None:
        deck_source = NoisyTruthDeck(np.random.default_rng(0 if seed is None else seed), noise_rad, intr["fps"])
    vision = None
    if camera:
        from companion.deck_frames import FrameAnalyser

        vision = FrameAnalyser(cfg, Calibration(_intrinsic_matrix(intr), np.zeros(5), intr["width_px"],
                                                intr["height_px"], "sitl"))
        world.enable_camera(True)
        if rec is not None and record_camera:
            rec.start_camera(lossless=True, block=True)
    period = 1.0 / cfg.mission.control_rate_hz
    k = 0
    while world.t_s < duration_s:
        k += 1
        world.step(k * period - world.t_s)
        # The tick time on the exact 1/rate grid (the world's clock accumulates float steps; 1e-6 s apart): the
        # recorded tick times then replay exactly (companion dry-run --flight).
        t = round(k * period, 6)
        if vision is not None:
            on_frame = (lambda t_cap, seq, img: rec.frame(seq, t_cap, img, t_received_s=t)) \
                if rec is not None and record_camera else None
            poses = camera_poses(vision, port, world, on_frame)
        else:
            poses = list(deck_source(world, t))
        result = runner.tick(TickInputs(t, tuple(poses)))
        if on_tick is not None:
            on_tick(world, runner, result, t)
        if runner.exit_reason(t, stand_down_final=True) is not None:
            break
    # The mission may confirm a touchdown (and disarm) a few centimetres above the deck: the world goes on until
    # the gear meets it (what the vehicle does after the daemon's last decision), so the report scores the contact.
    settle_end_s = world.t_s + LOCKSTEP_SETTLE_S
    while not world.touchdowns and not world.crashed and not world.ditched and world.t_s < settle_end_s:
        world.step(period)
    summary = runner.summary()
    report = landing_report(summary, [r.as_dict() for r in world.touchdowns], scenario, "lockstep",
                            str(rec.dir) if rec is not None else None)
    report["camera"] = camera
    report["crashed"], report["ditched"] = bool(world.crashed), bool(world.ditched)
    report["sim_time_s"] = round(world.t_s, 2)
    if rec is not None:
        rec.write_summary(summary)
        (rec.dir / "landing.json").write_text(json.dumps(report, indent=2) + "\n")
        rec.close()
    if scratch is not None:
        scratch.cleanup()
    return report


def scenario_label(scenario) -> str:
    """The name a scenario goes by in run directories and reports: a bundled name as is, a YAML path by its file
    stem (``some/dir/x.yaml`` → ``x``: no path separators in a run directory name), a loaded
    :class:`sitl.scenario.Scenario` by its ``name``."""
    if not isinstance(scenario, str):
        return str(scenario.name)
    p = Path(scenario)
    return p.stem if p.suffix in (".yaml", ".yml") else scenario


def _intrinsic_matrix(intr: dict):
    import numpy as np

    return np.array([[intr["fx_px"], 0.0, intr["cx_px"]], [0.0, intr["fy_px"], intr["cy_px"]], [0.0, 0.0, 1.0]])


def sitl_config(base, camera: dict, *, calibration_file: str | None = None, connection_url: str | None = None,
                camera_port: int | None = None, record_dir: str | None = None):
    """The one scenario → daemon-config patch: the SITL camera (``camera``: the stub's ``intrinsics()`` dict — size,
    fps, extrinsics, pad tags), its calibration file, and for a real-time run the MAVLink URL, the camera stream
    port and the record directory; the mission starts on its own (``autostart``)."""
    from companion.schema.vision import TagSpec

    tags = tuple(TagSpec(id=int(t[0]), size_m=float(t[1]), x_m=float(t[2]), y_m=float(t[3])) for t in camera["tags"])
    cam = dataclasses.replace(base.camera, width_px=int(camera["width_px"]), height_px=int(camera["height_px"]),
                              fps=float(camera["fps"]), extrinsic_translation_m=tuple(camera["extrinsic_translation_m"]),
                              extrinsic_rpy_deg=tuple(camera["extrinsic_rpy_deg"]))
    if calibration_file is not None:
        cam = dataclasses.replace(cam, calibration_file=calibration_file)
    if camera_port is not None:
        cam = dataclasses.replace(cam, source="sitl", sitl_host="127.0.0.1", sitl_port=int(camera_port))
    cfg = dataclasses.replace(base, camera=cam, vision=dataclasses.replace(base.vision, pad_tags=tags),
                              mission=dataclasses.replace(base.mission, autostart=True))
    if connection_url is not None:
        cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot, connection_url=connection_url))
    if record_dir is not None:
        cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, directory=record_dir))
    return cfg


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
    """The daemon config for a real-time SITL run (:func:`sitl_config` with the processes' ports)."""
    return sitl_config(base, sitl.info["camera"], calibration_file=sitl.calibration_file,
                       connection_url=f"udpout://127.0.0.1:{sitl.mavlink_port}", camera_port=int(sitl.info["camera_port"]),
                       record_dir=record_dir)


def write_config(cfg, path: Path) -> None:
    import yaml

    path.write_text("# generated by companion sim\n" + yaml.safe_dump(to_plain(cfg), sort_keys=False), encoding="utf-8")


class PhaseWatch:
    """The daemon's mission phase as it reports it to systemd (``STATUS=phase X`` datagrams of
    :class:`companion.adapters.systemd_notify.Notifier`): an AF_UNIX datagram socket in the Linux abstract
    namespace, handed to the daemon as ``$NOTIFY_SOCKET`` (:meth:`env`).  ``phase`` is the latest phase reported,
    ``phase_since`` the monotonic time it was first reported."""

    def __init__(self):
        import secrets

        self.address = f"@companion-sim-{os.getpid()}-{secrets.token_hex(6)}"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(b"\0" + self.address[1:].encode())
        self._sock.settimeout(0.2)
        self.phase: str | None = None
        self.phase_since: float | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def env(self) -> dict[str, str]:
        return {**os.environ, "NOTIFY_SOCKET": self.address}

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._sock.recv(4096).decode("utf-8", "replace")
            except socket.timeout:
                continue
            except OSError:
                return
            for line in data.splitlines():
                if line.startswith("STATUS=phase "):
                    phase = line.split(" ", 1)[1].strip()
                    if phase != self.phase:
                        self.phase, self.phase_since = phase, time.monotonic()

    def final_for(self) -> float:
        """How long (s) the daemon has been in a final phase (DONE, HANDED_BACK, FAILED, STAND_DOWN: in ``companion
        sim`` nobody sends the command that restarts a stood-down mission), 0 when it is not in one."""
        if self.phase in FINAL_PHASES and self.phase_since is not None:
            return time.monotonic() - self.phase_since
        return 0.0

    def close(self) -> None:
        self._closed.set()
        self._thread.join(1.0)
        self._sock.close()


FINAL_PHASES = ("DONE", "HANDED_BACK", "FAILED", "STAND_DOWN")


def start_daemon(config_path: Path, workdir: Path, name: str, extra: list[str] | None = None,
                 env: dict[str, str] | None = None) -> subprocess.Popen:
    """``companion run`` as a child process (the real daemon); stderr → ``daemon.log`` in ``workdir``."""
    log = open(workdir / f"daemon-{name}.log", "w", encoding="utf-8")
    cmd = [sys.executable, "-m", "companion", "run", "--config", str(config_path), "--name", name] + (extra or [])
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, cwd=str(Path(__file__).resolve().parents[2]),
                         env=env)
    p._companion_log = log  # closed by finish_daemon
    return p


def finish_daemon(p: subprocess.Popen, timeout_s: float, watch: PhaseWatch | None = None,
                  final_grace_s: float = 5.0) -> tuple[int, dict]:
    """Wait for the daemon to end and return (exit code, its result line).  It is stopped (SIGTERM: a graceful
    stop that writes the flight record's summary) after ``timeout_s``, or, with ``watch``, once it has reported a
    final phase (:meth:`PhaseWatch.final_for`) for ``final_grace_s`` without exiting (the daemon ends on its own in
    DONE, HANDED_BACK and FAILED; it waits for an operator in STAND_DOWN)."""
    t_end = time.monotonic() + timeout_s
    out = None
    while True:
        try:
            out, _ = p.communicate(timeout=0.5 if watch is not None else max(0.0, t_end - time.monotonic()))
            break
        except subprocess.TimeoutExpired:
            over = time.monotonic() >= t_end
            if not over and not (watch is not None and watch.final_for() >= final_grace_s):
                continue
            print("companion sim: stopping the daemon ("
                  + ("timeout" if over else f"mission ended in {watch.phase}") + ")", file=sys.stderr, flush=True)
            break
    if out is None:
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


def campaign_stats(reports: list[dict]) -> dict:
    """Landing statistics of a campaign (DESIGN.md §7): success = landed with deck tilt < 20°; shares of touchdowns
    under 5/10/15/20°; medians of sink speed, offset and time since the forecast was ready (since the start of the
    ready streak the touchdown came in, and since the forecast was first ready)."""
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
            "time_since_first_ready_s_median": med("time_since_first_ready_s"),
            "attempts_mean": round(float(np.mean([r["attempts"] for r in reports])), 2) if reports else None}


def campaign_args_problem(args: argparse.Namespace, single: bool = False) -> str | None:
    """What is wrong with the campaign options (``single``: those of one lockstep run) — exit 2 before anything
    runs — or None."""
    if single:
        if args.controller == "both":
            return "--controller both needs --seeds N (one run flies one controller)"
        if args.wind_m_s and len(args.wind_m_s) > 1:
            return "several --wind-m-s values need --seeds N (one run flies one wind)"
    elif not args.lockstep:
        return "--seeds needs --lockstep (a campaign runs in lockstep)"
    if args.jobs < 0:
        return f"--jobs must be >= 1 (got {args.jobs})"
    if args.truth_deck and args.camera != "render":
        return "--truth-deck and --camera pose-noise exclude each other"
    if args.pose_noise_fit and not Path(args.pose_noise_fit).is_file():
        return f"--pose-noise-fit {args.pose_noise_fit}: no such file"
    for w in args.wind_m_s or ():
        if not 0.0 <= w <= 12.0:
            return f"--wind-m-s {w:g}: mean wind must be within 0..12 m/s (the scenario schema's range)"
    return None


def fly_realtime(base, scenario: str, record_dir: str, *, seed: int | None = None, timeout_s: float = 420.0,
                 plots: bool = True, mode: str = "realtime", sitl_extra: list[str] | None = None,
                 daemon_url: str | None = None, log=None) -> dict | None:
    """The stub (``companion-sitl run``, with ``sitl_extra`` arguments) and the daemon as two processes on loopback,
    until the daemon ends its mission; returns the landing report (:func:`companion.runner.landing_report`, written
    to the run directory as ``landing.json``) or None when the daemon left no run record.  ``daemon_url`` replaces
    the daemon's autopilot link (``--external``: the daemon flies the real autopilot, the stub only follows it)."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    work = Path(tempfile.mkdtemp(prefix=f"sim-{mode}-", dir=record_dir))
    sitl = SitlProcess(scenario, work, seed=seed, extra=sitl_extra)
    daemon = watch = None
    touchdowns: list[dict] = []
    code, result = 1, {}
    try:
        cfg = daemon_config_for(base, sitl, record_dir)
        if daemon_url:
            cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot, connection_url=daemon_url))
        cfg_path = work / "daemon.yaml"
        write_config(cfg, cfg_path)
        watch = PhaseWatch()
        daemon = start_daemon(cfg_path, work, f"sim-{mode}-{scenario_label(scenario)}", env=watch.env())
        log(f"companion sim: SITL {scenario} on 127.0.0.1:{sitl.mavlink_port}"
            + (f" ({' '.join(sitl_extra)})" if sitl_extra else "")
            + f", daemon pid {daemon.pid}" + (f" on {daemon_url}" if daemon_url else "") + f"; logs in {work}")
        code, result = finish_daemon(daemon, timeout_s, watch)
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
        if watch is not None:
            watch.close()
        sitl.stop()
    if sitl.done and not touchdowns:
        touchdowns = sitl.done.get("touchdowns", [])
    if not result.get("run_dir"):
        log(f"companion sim: the daemon exited with code {code} without a run record (see {work})")
        return None
    run_dir = Path(result["run_dir"])
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    report = landing_report(summary, touchdowns, scenario_label(scenario), mode, str(run_dir))
    report["daemon_exit_code"] = code
    if plots:
        try:
            from companion.commands.report import make_plots

            report["plots"] = [str(p) for p in make_plots(run_dir)]
        except Exception as exc:
            log(f"companion sim: plots failed: {exc!r}")
    (run_dir / "landing.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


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
    if Path(args.scenario).suffix in (".yaml", ".yml") and Path(args.scenario).is_file():
        args.scenario = str(Path(args.scenario).resolve())  # the SITL child and the workers run elsewhere
    record_dir = args.record_dir or base.recorder.directory
    Path(record_dir).mkdir(parents=True, exist_ok=True)
    if getattr(args, "external", None):
        from companion.commands import sim_external

        return sim_external.main(args, base, record_dir)
    if args.faults is not None and args.seeds <= 0:
        from companion import faults

        return faults.main(base, args, record_dir)
    if args.seeds > 0:
        problem = campaign_args_problem(args)
        if problem:
            print(f"companion sim: {problem}", file=sys.stderr)
            return 2
        from companion import campaign

        return campaign.main(base, args, record_dir)
    if args.lockstep:
        from companion import campaign

        problem = campaign_args_problem(args, single=True)
        spec = None
        if not problem:
            try:
                spec = campaign.single_spec(base, args)
            except ValueError as exc:
                problem = f"--pose-noise-fit: {exc}"
        if problem:
            print(f"companion sim: {problem}", file=sys.stderr)
            return 2
        report = campaign.lockstep_report(spec, record_dir=record_dir)
        print(json.dumps(report, indent=2) if args.json else format_report(report))
        return 0 if report["landed"] else 1
    report = fly_realtime(base, args.scenario, record_dir, seed=args.seed, timeout_s=args.timeout_s,
                          plots=not args.no_plots)
    if report is None:
        return 1
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0 if report["landed"] else 1
