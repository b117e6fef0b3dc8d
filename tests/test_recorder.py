"""Flight record: layout, PlotJuggler-readable CSV, and crash safety (a kill -9 loses at most flush_interval_s)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

from companion.core import RECORD_COLUMNS
from companion.recorder import Recorder, read_events, read_ticks


def test_rows_events_and_summary(tmp_path):
    r = Recorder(tmp_path, "unit")
    for i in range(5):
        r.row({"t_s": round(i * 0.05, 3), "fc_time_boot_ms": 1000 + 50 * i, "phase": "ALIGN", "z_m": -3.0 + i * 0.1})
    r.event(0.1, "phase ALIGN -> WAIT: test")
    r.write_summary({"landed": True, "x": float("nan")})
    r.close()
    cols = read_ticks(r.dir)
    assert list(cols) == list(RECORD_COLUMNS)
    assert cols["t_s"] == [0.0, 0.05, 0.1, 0.15, 0.2] and cols["fc_time_boot_ms"][-1] == 1200.0
    assert cols["phase"] == ["ALIGN"] * 5
    assert read_events(r.dir) == [(0.1, "phase ALIGN -> WAIT: test")]
    assert '"x": null' in (r.dir / "summary.json").read_text()


def test_torn_last_line_is_skipped(tmp_path):
    r = Recorder(tmp_path, "torn")
    r.row({"t_s": 1.0, "phase": "LAND"})
    r.close()
    with open(r.dir / "ticks.csv", "a") as fh:
        fh.write("1.05,12,LA")
    assert read_ticks(r.dir)["t_s"] == [1.0]


def test_kill_9_loses_at_most_the_flush_interval(tmp_path):
    """A child writes a row every 10 ms and prints the time of each row it wrote; we SIGKILL it and check that every
    row older than flush_interval_s (+ one write period) before the kill is on disk."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {os.getcwd()!r})
        from companion.recorder import Recorder
        r = Recorder({str(tmp_path)!r}, "kill", flush_interval_s=0.1)
        print(r.dir, flush=True)
        i = 0
        while True:
            r.row({{"t_s": i * 0.01, "phase": "LAND"}})
            print(i, flush=True)
            i += 1
            time.sleep(0.01)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    run_dir = p.stdout.readline().strip()
    last = -1
    while last < 60:
        last = int(p.stdout.readline())
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    rest = p.stdout.read().split()
    written = int(rest[-1]) if rest else last
    on_disk = read_ticks(run_dir)["t_s"]
    # Rows reported written; at most 0.1 s (10 rows) plus scheduling slack may be missing; nothing is corrupt.
    assert len(on_disk) >= 50
    assert on_disk == [i * 0.01 for i in range(len(on_disk))]
    assert written - (len(on_disk) - 1) <= 10 + 5, (written, len(on_disk))


def test_camera_and_telemetry_recording_replays_in_dry_run(tmp_path):
    """Record frames of the rendered pad and the vehicle telemetry, then `companion dry-run` replays them: every
    recorded frame is processed and the pad is found in it."""
    import json
    import math

    import numpy as np

    from companion.adapters.calibration import write_opencv_calibration
    from companion.messages import VehicleState
    from sitl.render import Tag, look_down_pose, render_pad

    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    r = Recorder(tmp_path, "cam")
    r.start_camera()
    for i in range(6):
        t = 100.0 + i / 30
        R, tv = look_down_pose(2.0, 0.05 * math.sin(i), 0.0)
        r.telemetry(VehicleState(t - 0.01, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), fc_time_boot_ms=1000 + i))
        r.frame(i, t, render_pad(K, None, (640, 480), [Tag(0, 0.5)], R, tv, seed=i))
    r.telemetry(VehicleState(101.0, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0)))
    r.close()
    lines = (r.dir / "camera" / "frames.csv").read_text().splitlines()
    assert lines[0] == "seq,t_capture_s,file,t_received_s" and len(lines) == 7 and r.camera_dropped == 0
    # Zero-padded capture times: name order is time order (9.9 s sorts before 10.0 s).
    assert sorted(p.name for p in (r.dir / "camera").glob("*.jpg"))[0] == "00000100.000000.jpg"
    calib = tmp_path / "cam.yaml"
    write_opencv_calibration(calib, K, np.zeros(5), 640, 480)
    out = subprocess.run([sys.executable, "-m", "companion", "dry-run", "--video", str(r.dir / "camera"), "--calib",
                          str(calib), "--telemetry", str(r.dir / "telemetry.csv"), "--telemetry-offset-s", "0",
                          "--output", str(tmp_path / "dry"), "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout)
    assert summary["frames"] == 6 and summary["detected"] == 6, summary
