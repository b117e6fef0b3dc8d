"""`companion bench pipeline [--json]`: frame-to-setpoint latency and CPU share of the whole daemon pipeline.

Runs the real :class:`companion.orchestrator.Daemon` — vision worker threads (AprilTag detection, pad pose, NED at
the capture time), the threaded forecaster, MPC-NE at 20 Hz on absolute deadlines, the safety filter and the flight
recorder — against the in-process fake autopilot hovering above the pad, fed by a 1920×1080 camera at 30 fps.
The frames are rendered beforehand by the SITL renderer (a tilting deck seen from ~3 m, a few seconds of sea,
replayed in a loop with fresh capture times), so that the CPU figure is the daemon's, not the renderer's.

Figures:

- ``latency_ms`` — frame-to-setpoint latency of the processing path, per frame whose pose reached a setpoint:
  (capture → deck pose ready: detection, pose, geometry) + (control tick start → setpoint sent: forecast, MPC,
  safety, send).  This is what the computation costs; it excludes the sampling wait below.
- ``wait_ms`` — how long a ready pose waited for the next 20 Hz tick (uniform in [0, 50] ms by construction of a
  fixed-rate loop; not computation) and ``age_ms`` = capture → setpoint sent, everything included.
- ``cpu_fraction`` — process CPU time (user + system, all threads) / wall time, in units of one core.

Targets (issue 6): latency p99 ≤ 25 ms, cpu_fraction ≤ 0.4.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import tempfile
import threading
import time

import numpy as np


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration-s", type=float, default=30.0, help="measured run length (default 30)")
    parser.add_argument("--frames", type=int, default=60, help="distinct pre-rendered frames (default 60)")
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--json", action="store_true")


class MemoryCamera:
    """Replays pre-rendered frames at ``fps`` (real time), stamping each with its capture time (monotonic)."""

    def __init__(self, images, fps: float):
        from companion.adapters.camera import Frame

        self._Frame = Frame
        self.images = images
        self.period_s = 1.0 / fps
        self.seq = 0
        self._next = time.monotonic()
        self.exhausted = False
        self.capture_times: dict[int, float] = {}

    def read(self):
        now = time.monotonic()
        if now < self._next:
            time.sleep(self._next - now)
        t = time.monotonic()
        self._next += self.period_s
        if t - self._next > self.period_s:  # fell behind: skip ahead instead of bursting
            self._next = t + self.period_s
        img = self.images[self.seq % len(self.images)]
        f = self._Frame(t_capture_s=t, seq=self.seq, image=img)
        self.seq += 1
        return f

    def close(self) -> None:
        self.exhausted = True


def _render_frames(n: int, width: int, height: int, fps: float, cfg):
    """n frames of the pad (cfg.vision.pad_tags) on the paper-harsh deck seen from 3 m, fast render path."""
    from sitl.render import Tag, look_down_pose, render_pad
    from sitl.sea import paper_harsh

    fx = 0.8 * width
    K = np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1.0]])
    sea = paper_harsh(0)
    tags = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in cfg.vision.pad_tags]
    frames = []
    for i in range(n):
        m = sea.sample(np.array([i / fps]))
        R, t = look_down_pose(3.0, float(m.roll_rad[0]), float(m.pitch_rad[0]))
        frames.append(render_pad(K, None, (width, height), tags, R, t, seed=i))
    return K, frames


def main(args: argparse.Namespace) -> int:
    from companion.adapters.autopilot import FakeAutopilot
    from companion.adapters.calibration import write_opencv_calibration
    from companion.config import CompanionConfig
    from companion.orchestrator import Daemon, VisionDeckSource
    from companion.recorder import Recorder

    cfg = CompanionConfig()
    tmp = tempfile.mkdtemp(prefix="bench-pipeline-")
    K, images = _render_frames(args.frames, args.width, args.height, args.fps, cfg)
    calib = os.path.join(tmp, "camera.yaml")
    write_opencv_calibration(calib, K, np.zeros(5), args.width, args.height)
    cfg = dataclasses.replace(
        cfg, camera=dataclasses.replace(cfg.camera, width_px=args.width, height_px=args.height, fps=args.fps,
                                        calibration_file=calib, extrinsic_rpy_deg=(0.0, 0.0, 90.0)),
        mission=dataclasses.replace(cfg.mission, autostart=True),
        autopilot=dataclasses.replace(cfg.autopilot, rate_measure_s=0.1))
    fc = FakeAutopilot()
    camera = MemoryCamera(images, args.fps)
    rec = Recorder(tmp, "bench")

    lat_ms: list[float] = []
    wait_ms: list[float] = []
    age_ms: list[float] = []
    ready_at: dict[float, float] = {}
    lock = threading.Lock()

    class BenchDaemon(Daemon):
        def _on_pose(self, pose):
            with lock:
                ready_at[pose.t_s] = time.monotonic()
            super()._on_pose(pose)

        async def _tick(self, now, late_s):
            with lock:
                pending = dict(ready_at)
                ready_at.clear()
            t_start = time.monotonic()
            healthy = await super()._tick(now, late_s)
            t_sent = time.monotonic()
            if self.stats.setpoints_sent and pending:
                for t_cap, t_ready in pending.items():
                    lat_ms.append(((t_ready - t_cap) + (t_sent - t_start)) * 1e3)
                    wait_ms.append(max(0.0, t_start - t_ready) * 1e3)
                    age_ms.append((t_sent - t_cap) * 1e3)
            return healthy

    deck = VisionDeckSource(cfg, fc, None, camera=camera)
    daemon = BenchDaemon(cfg, fc, deck, rec, max_duration_s=args.duration_s + 3.0, log=lambda m: None)

    async def run():
        sim = asyncio.ensure_future(fc.run_realtime())
        task = asyncio.ensure_future(daemon.run())
        await asyncio.sleep(3.0)  # warm-up: connect, detector start, first forecasts
        with lock:
            lat_ms.clear(), wait_ms.clear(), age_ms.clear()
        c0, w0 = os.times(), time.monotonic()
        await asyncio.sleep(args.duration_s)
        c1, w1 = os.times(), time.monotonic()
        daemon.request_stop("bench finished")
        await task
        sim.cancel()
        return ((c1.user - c0.user) + (c1.system - c0.system)) / (w1 - w0)

    cpu = asyncio.run(run())

    def stats(v):
        a = np.asarray(v, dtype=float)
        if not a.size:
            return {"median": None, "p99": None, "n": 0}
        return {"median": round(float(np.median(a)), 2), "p99": round(float(np.percentile(a, 99)), 2), "n": int(a.size)}

    out = {"latency_ms": stats(lat_ms), "wait_ms": stats(wait_ms), "age_ms": stats(age_ms),
           "cpu_fraction": round(float(cpu), 3), "frames_in": deck.worker.stats.frames_in if deck.worker else 0,
           "frames_processed": deck.worker.stats.frames_processed if deck.worker else 0,
           "poses": deck.worker.stats.detections if deck.worker else 0, "ticks": daemon.stats.ticks,
           "overruns": daemon.stats.overruns, "resolution": f"{args.width}x{args.height}", "fps": args.fps,
           "control_rate_hz": cfg.mission.control_rate_hz, "duration_s": args.duration_s,
           "targets": {"latency_p99_ms": 25.0, "cpu_fraction": 0.4},
           "load_average_1min": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        l, w, a = out["latency_ms"], out["wait_ms"], out["age_ms"]
        print(f"pipeline at {out['resolution']} {args.fps:g} fps, {cfg.mission.control_rate_hz:g} Hz control, "
              f"{args.duration_s:g} s: {out['frames_in']} frames, {out['poses']} poses, {out['ticks']} ticks, "
              f"{out['overruns']} overruns")
        print(f"  frame-to-setpoint latency (processing): median {l['median']} ms, p99 {l['p99']} ms (n={l['n']})"
              f"   [target p99 <= 25 ms]")
        print(f"  wait for the 20 Hz tick: median {w['median']} ms, p99 {w['p99']} ms; "
              f"capture-to-setpoint age: median {a['median']} ms, p99 {a['p99']} ms")
        print(f"  CPU: {out['cpu_fraction']:.3f} of one core   [target <= 0.4]; machine load average "
              f"{out['load_average_1min']} on {out['cpu_count']} cores (figures are pessimistic when it is high)")
    return 0
