"""`companion run --config FILE`: the landing daemon (what systemd starts).

Exit codes: 0 the mission ended (landed, handed back or stood down) or a graceful stop; 1 runtime failure (no
autopilot, lost link...); 2 bad input (config, calibration) — reported before the vehicle is touched; 3 the
preflight parameter audit refused the mission.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from companion.config import ConfigError, default_config_path, load_config, to_plain


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="YAML config file (default: the shipped config/companion.yaml)")
    parser.add_argument("--autostart", action="store_true",
                        help="start the mission once the preflight audit passes (default: mission.autostart, else "
                             "wait for the operator's start command: SIGUSR2)")
    parser.add_argument("--record-dir", default=None, help="override recorder.directory")
    parser.add_argument("--name", default="run", help="suffix of the run directory name (default run)")
    parser.add_argument("--max-duration-s", type=float, default=None, help="stop (gracefully) after this long")
    parser.add_argument("--allow-fault-injection", action="store_true",
                        help="testing only: SIGUSR1 stalls the control loop (to exercise the deadman)")
    parser.add_argument("--fault-stall-s", type=float, default=3.0, help="length of an injected stall (default 3)")


def _fail_bad_input(msg: str) -> int:
    print(f"companion run: {msg}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    import yaml

    path = args.config or str(default_config_path())
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(exc.report(path), file=sys.stderr)
        return 2
    if args.record_dir:
        cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, directory=args.record_dir))
    if args.max_duration_s is not None and not args.max_duration_s > 0:
        return _fail_bad_input("--max-duration-s must be > 0")
    # Everything that can be checked without the vehicle is checked before touching it.
    if cfg.camera.calibration_file and not os.path.exists(cfg.camera.calibration_file):
        return _fail_bad_input(f"camera.calibration_file {cfg.camera.calibration_file!r} does not exist")
    try:
        from companion.adapters.calibration import CalibrationError, load_calibration

        if cfg.camera.calibration_file:
            load_calibration(cfg.camera.calibration_file)
    except CalibrationError as exc:
        return _fail_bad_input(str(exc))

    from companion.adapters.autopilot import MavsdkAutopilot
    from companion.adapters.systemd_notify import Notifier
    from companion.orchestrator import Daemon, VisionDeckSource, run_daemon
    from companion.recorder import Recorder

    try:
        rec = Recorder(cfg.recorder.directory, args.name, cfg.recorder.flush_interval_s)
    except OSError as exc:
        return _fail_bad_input(f"cannot create the run directory under {cfg.recorder.directory!r}: {exc}")
    rec.write_config(yaml.safe_dump(to_plain(cfg), sort_keys=False))
    rec.write_meta({"argv": sys.argv, "config_file": path, "pid": os.getpid(), "monotonic_at_start_s": time.monotonic(),
                    "unix_time_at_start_s": time.time()})
    print(f"companion run: recording to {rec.dir}", file=sys.stderr, flush=True)
    daemon = None
    ap = MavsdkAutopilot(cfg.autopilot, on_event=lambda m: daemon.event(m) if daemon else print(m, file=sys.stderr))
    try:
        deck = VisionDeckSource(cfg, ap, rec, log=lambda m: daemon.event(m) if daemon else None)
    except Exception as exc:
        rec.event(time.monotonic(), f"camera/vision setup failed: {exc}")
        rec.close()
        return _fail_bad_input(f"camera/vision setup failed: {exc}")
    daemon = Daemon(cfg, ap, deck, rec, Notifier(), autostart=args.autostart,
                    allow_fault_injection=args.allow_fault_injection, fault_stall_s=args.fault_stall_s,
                    max_duration_s=args.max_duration_s)
    code = run_daemon(daemon)
    print("companion run: " + json.dumps({"exit_code": code, "run_dir": str(rec.dir), **{
        k: daemon.summary()[k] for k in ("final_phase", "ticks", "overruns", "exit_reason")}}), flush=True)
    return code
