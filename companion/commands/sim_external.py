"""`companion sim --external URL`: the daemon against a real autopilot (PX4 SITL being the intended one), with the SITL
stub in external-autopilot mode providing the deck and the camera from that autopilot's pose.

Three parties on loopback:

- the external autopilot (e.g. PX4 SITL with SIH, ``make px4_sitl sihsim_quadx``): it flies the vehicle;
- ``companion-sitl run --external URL``: follows the vehicle pose from the autopilot's GCS stream (LOCAL_POSITION_NED +
  ATTITUDE), renders the camera at it over the scenario's rolling deck (placed at the autopilot's ground level: one gear
  height below z = 0 of its local frame, where a landed PX4 reports its body origin) and scores the touchdown;
- ``companion run``: the daemon, connected to the autopilot's offboard/API link (``--daemon-url``), with the camera
  stream, calibration and pad layout of the stub.

PX4 SITL's ports (as measured on PX4 main): the GCS link listens on 18570 and sends its stream to 14550 (the first
packet reaching 18570 decides where it goes until PX4 restarts); the offboard/API link listens on 14580 and sends to
14540.  Hence the defaults: ``--external udpin://0.0.0.0:14550`` (the stub listens where PX4 sends; or
``udpout://127.0.0.1:18570``: the stub's heartbeat tells PX4 where to send) and ``--daemon-url udpin://0.0.0.0:14540``.

The result is the same landing report as ``companion sim`` (the stub's touchdown record combined with the daemon's
flight record).  Plumbing tests play the autopilot with a second stub in normal mode whose GCS link sends to the port
the follower listens on (tests/test_sim_external.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_DAEMON_URL = "udpin://0.0.0.0:14540"


def configure(parser: argparse.ArgumentParser) -> None:
    """The ``--external`` options of ``companion sim``."""
    parser.add_argument("--external", default=None, metavar="URL",
                        help="fly a real autopilot: the SITL stub follows its pose from this MAVLink URL (PX4 SITL: "
                             "udpin://0.0.0.0:14550, or udpout://127.0.0.1:18570) and only provides deck and camera")
    parser.add_argument("--daemon-url", default=DEFAULT_DAEMON_URL, metavar="URL",
                        help=f"with --external: the daemon's autopilot link (default {DEFAULT_DAEMON_URL}, PX4 SITL's "
                             "offboard/API link)")


def run_external(base, scenario: str, external_url: str, daemon_url: str, record_dir: str, *, seed: int | None = None,
                 timeout_s: float = 420.0, plots: bool = True, log=None) -> tuple[int, dict | None]:
    """Start the stub in external mode and the daemon against ``daemon_url``; wait for the daemon to end its mission;
    return (exit code, landing report or None when the daemon left no run record)."""
    from companion.commands.sim import fly_realtime

    report = fly_realtime(base, scenario, record_dir, seed=seed, timeout_s=timeout_s, plots=plots, mode="external",
                          sitl_extra=["--external", external_url], daemon_url=daemon_url, log=log)
    if report is None:
        return 1, None
    report.update({"external_url": external_url, "daemon_url": daemon_url})
    (Path(report["run_dir"]) / "landing.json").write_text(json.dumps(report, indent=2) + "\n")
    return int(report.get("daemon_exit_code", 1)), report


def main(args: argparse.Namespace, base, record_dir: str) -> int:
    """``companion sim --external URL`` (called by :func:`companion.commands.sim.main`)."""
    from companion.commands.sim import format_report
    from sitl.mavlink_px4 import parse_udp_url

    try:
        parse_udp_url(args.external)
    except ValueError as exc:
        print(f"companion sim: --external: {exc}", file=sys.stderr)
        return 2
    _code, report = run_external(base, args.scenario, args.external, args.daemon_url, record_dir, seed=args.seed,
                                 timeout_s=args.timeout_s, plots=not args.no_plots)
    if report is None:
        return 1
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0 if report["landed"] else 1
