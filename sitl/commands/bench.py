"""`companion-sitl bench`: the SITL stub's two speed figures.

1. Lockstep speed-up without camera: a World flies a takeoff, then an offboard pattern fed at 20 Hz (as the fast
   campaign does) for ``--lockstep-s`` simulated seconds; prints simulated seconds per wall second and per CPU
   second of this process.
2. Real-time CPU share with the camera on: runs ``companion-sitl run --scenario S`` as a child process for
   ``--realtime-s`` seconds with a camera client reading every frame and a MAVLink companion client (heartbeat,
   arm, takeoff to 5 m, 20 Hz setpoints, all telemetry read); the child's CPU time comes from ``os.times()``
   (children's user + system time after it exits), divided by its wall time.

Both print one line each with the figures (and a JSON summary line at the end).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper-harsh", help="scenario (default paper-harsh)")
    parser.add_argument("--lockstep-s", type=float, default=300.0, help="simulated seconds for the lockstep run")
    parser.add_argument("--realtime-s", type=float, default=30.0, help="wall seconds for the real-time run")
    parser.add_argument("--skip-realtime", action="store_true", help="only the lockstep figure")
    parser.add_argument("--skip-lockstep", action="store_true", help="only the real-time figure")


def lockstep(scenario: str, sim_s: float) -> dict:
    from sitl.scenario import load_scenario
    from sitl.world import World

    w = World(load_scenario(scenario), seed=0)
    w0, c0 = time.perf_counter(), time.process_time()
    w.arm()
    w.takeoff(5.0)
    w.run_until(6.0)
    k = 0
    while w.t_s < sim_s:
        t = w.t_s
        w.send_velocity_ned((0.8 * math.cos(0.2 * t), 0.8 * math.sin(0.2 * t), 0.15 * math.sin(0.1 * t)), 0.1)
        if k == 25:
            w.set_mode("OFFBOARD")
        w.step(0.05)
        k += 1
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"sim_s": w.t_s, "wall_s": wall, "cpu_s": cpu, "speedup_wall": w.t_s / wall, "speedup_cpu": w.t_s / cpu,
            "mode": w.vehicle_state.mode}


def _camera_reader(port: int, stop: threading.Event, out: dict) -> None:
    from sitl.camera_server import read_frame

    s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    s.settimeout(2.0)
    n, first, last = 0, None, None
    try:
        while not stop.is_set():
            try:
                seq, t_cap, _ = read_frame(s)
            except (ConnectionError, socket.timeout, OSError):
                break
            n += 1
            first = t_cap if first is None else first
            last = t_cap
    finally:
        s.close()
    out.update(frames=n, span_s=(last - first) if n > 1 else 0.0)


def _mavlink_client(port: int, stop: threading.Event, out: dict) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.01)
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    addr = ("127.0.0.1", port)
    received = 0
    t0 = time.monotonic()
    next_sp, next_hb, step = t0, t0, 0
    while not stop.is_set():
        now = time.monotonic()
        if now >= next_hb:
            sock.sendto(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav), addr)
            next_hb += 1.0
        if now >= next_sp:
            sock.sendto(mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x05C7, 0, 0, 0, 0.0, 0.0, 0.0,
                                                                 0, 0, 0, 0, 0.0).pack(mav), addr)
            next_sp += 0.05
            step += 1
            if step == 5:
                sock.sendto(mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 5.0, 9).pack(mav), addr)
            if step == 10:
                sock.sendto(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav), addr)
            if step == 14:
                sock.sendto(mav.command_long_encode(1, 1, 22, 0, 0, 0, 0, float("nan"), float("nan"),
                                                    float("nan"), float("nan")).pack(mav), addr)
        try:
            data, _ = sock.recvfrom(65535)
            received += len(parser.parse_buffer(data) or [])
        except (socket.timeout, BlockingIOError):
            pass
        except OSError:
            break
    out.update(messages=received, seconds=time.monotonic() - t0)
    sock.close()


def realtime(scenario: str, seconds: float) -> dict:
    cmd = [sys.executable, "-m", "sitl.cli", "run", "--scenario", scenario, "--mavlink", "udpin://127.0.0.1:0",
           "--gcs", "none", "--camera-port", "0", "--duration-s", str(seconds)]
    before = os.times()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("companion-sitl ready "):
        proc.kill()
        raise RuntimeError(f"SITL did not start: {line!r}")
    info = json.loads(line[len("companion-sitl ready "):])
    t_ready = time.monotonic()
    stop = threading.Event()
    cam_out: dict = {}
    mav_out: dict = {}
    threads = [threading.Thread(target=_camera_reader, args=(info["camera_port"], stop, cam_out), daemon=True),
               threading.Thread(target=_mavlink_client, args=(info["mavlink_local_ports"][0], stop, mav_out), daemon=True)]
    for th in threads:
        th.start()
    done_line = ""
    for line in proc.stdout:
        if line.startswith("companion-sitl done "):
            done_line = line
    proc.wait()
    wall = time.monotonic() - t_ready
    stop.set()
    for th in threads:
        th.join(5.0)
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    done = json.loads(done_line[len("companion-sitl done "):]) if done_line else {}
    cam = info["camera"]
    return {"wall_s": wall, "child_cpu_s": cpu, "cpu_share_of_one_core": cpu / wall,
            "frames_received": cam_out.get("frames", 0),
            "fps_received": (cam_out.get("frames", 1) - 1) / cam_out["span_s"] if cam_out.get("span_s") else 0.0,
            "frames_rendered": done.get("frames_rendered"), "render_ms_mean": done.get("render_ms_mean"),
            "telemetry_msgs_per_s": mav_out.get("messages", 0) / max(1e-9, mav_out.get("seconds", 1.0)),
            "resolution": f"{cam['width_px']}x{cam['height_px']}@{cam['fps']:g}"}


def main(args: argparse.Namespace) -> int:
    from sitl.scenario import ScenarioError, load_scenario

    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"companion-sitl bench: {exc}", file=sys.stderr)
        return 2
    summary = {"scenario": args.scenario}
    if not args.skip_lockstep:
        ls = lockstep(args.scenario, args.lockstep_s)
        summary["lockstep"] = ls
        print(f"lockstep ({args.scenario}, no camera): {ls['sim_s']:.0f} s simulated in {ls['wall_s']:.2f} s wall "
              f"= {ls['speedup_wall']:.1f}x real time ({ls['speedup_cpu']:.1f}x per CPU second)", flush=True)
    if not args.skip_realtime:
        rt = realtime(args.scenario, args.realtime_s)
        summary["realtime"] = rt
        print(f"real time ({args.scenario}, camera {rt['resolution']} on, MAVLink client): child CPU "
              f"{rt['child_cpu_s']:.2f} s over {rt['wall_s']:.1f} s = {100 * rt['cpu_share_of_one_core']:.1f} % of one core; "
              f"{rt['frames_received']} frames received ({rt['fps_received']:.1f} fps), render "
              f"{rt['render_ms_mean']} ms/frame, {rt['telemetry_msgs_per_s']:.0f} telemetry msgs/s", flush=True)
    print("summary " + json.dumps(summary), flush=True)
    return 0
