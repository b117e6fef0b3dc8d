"""`companion-sitl run`: the SITL stub in real time — PX4-like MAVLink vehicle, rolling deck and camera stream.

    companion-sitl run --scenario paper-harsh [--mavlink udpout://127.0.0.1:14540] [--gcs udpout://127.0.0.1:14550]
                       [--camera-port 5600] [--no-camera] [--seed 0] [--speed 1] [--calib-out cam.yaml]
                       [--control-port N] [--external udpin://0.0.0.0:14560] [--duration-s S]

Prints one line ``companion-sitl ready {json}`` (ports actually bound, camera intrinsics) when serving, and a
``companion-sitl done {json}`` line (touchdown records, one per contact) when it stops — on SIGINT, SIGTERM or
``--duration-s``.  Bad arguments exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from sitl.mavlink_px4 import parse_udp_url
from sitl.scenario import ScenarioError, available_scenarios, load_scenario


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True,
                        help=f"bundled scenario name or YAML path ({', '.join(available_scenarios())})")
    parser.add_argument("--mavlink", default="udpout://127.0.0.1:14540",
                        help="companion link (default udpout://127.0.0.1:14540, as PX4 SITL; MAVSDK listens with "
                             "udpin://0.0.0.0:14540); udpin://HOST:PORT makes the stub listen instead")
    parser.add_argument("--gcs", default="udpout://127.0.0.1:14550",
                        help="ground-station link (default udpout://127.0.0.1:14550; 'none' disables it)")
    parser.add_argument("--camera-port", type=int, default=5600, help="camera TCP port on 127.0.0.1 (0 = OS-chosen)")
    parser.add_argument("--no-camera", action="store_true", help="do not serve the camera")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    parser.add_argument("--speed", type=float, default=1.0, help="simulation speed relative to real time (default 1)")
    parser.add_argument("--calib-out", default=None, help="write the camera's OpenCV calibration YAML here")
    parser.add_argument("--control-port", type=int, default=None,
                        help="UDP JSON control channel on 127.0.0.1 (event injection, params, state query)")
    parser.add_argument("--external", default=None, metavar="URL",
                        help="external-autopilot mode: follow the vehicle pose from this MAVLink link "
                             "(e.g. PX4 SITL SIH); no PX4 emulation")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this much simulation time")


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario, seed=args.seed)
        for url in ([args.mavlink] + ([args.gcs] if args.gcs and args.gcs != "none" else [])
                    + ([args.external] if args.external else [])):
            parse_udp_url(url)
        if not args.speed > 0:
            raise ValueError("--speed must be > 0")
        if args.camera_port is not None and not 0 <= args.camera_port <= 65535:
            raise ValueError("--camera-port must be 0..65535")
    except (ScenarioError, ValueError) as exc:
        print(f"companion-sitl run: {exc}", file=sys.stderr)
        return 2
    from sitl.server import SitlServer

    try:
        srv = SitlServer(scenario, mavlink_url=args.mavlink, gcs_url=None if args.gcs == "none" else args.gcs,
                         camera_port=None if args.no_camera else args.camera_port, speed=args.speed,
                         external_url=args.external, control_port=args.control_port, duration_s=args.duration_s)
    except OSError as exc:
        print(f"companion-sitl run: cannot open a socket: {exc}", file=sys.stderr)
        return 2
    if args.calib_out:
        srv.world.camera().write_calibration(args.calib_out)
    info = srv.info()
    info["calibration_file"] = args.calib_out
    # SIGTERM (what a supervisor or `kill` sends; a background process of a non-interactive shell ignores SIGINT)
    # ends the serving loop like SIGINT: the done line is printed either way.
    signal.signal(signal.SIGTERM, lambda _sig, _frame: srv.request_stop())
    print("companion-sitl ready " + json.dumps(info), flush=True)
    try:
        srv.run()
    except KeyboardInterrupt:
        pass
    finally:
        srv.close()
    done = {"t_s": srv.world.t_s, "frames_rendered": srv.frames_rendered,
            "render_ms_mean": round(1e3 * srv.render_time_s / srv.frames_rendered, 3) if srv.frames_rendered else None,
            "camera_frames_sent": srv.camera_server.sent_frames if srv.camera_server else 0,
            "camera_frames_dropped": srv.camera_server.dropped_frames if srv.camera_server else 0,
            "touchdowns": [r.as_dict() for r in srv.world.touchdowns[:50]],
            "touchdowns_total": len(srv.world.touchdowns), "crashed": srv.world.crashed}
    print("companion-sitl done " + json.dumps(done), flush=True)
    return 0
