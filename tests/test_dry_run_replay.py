"""`companion dry-run --video RUN_DIR` (= `--flight RUN_DIR`) over a recorded SITL flight gives the setpoints that flight sent, tick by tick.

The flight: `companion sim --lockstep` in paper-harsh (seed 1) with the rendered camera, recorded with every camera
frame (lossless): take-off gates, search, align, the wait for the forecast, the descent with J2 on, touchdown and
disarm (about 23 s of simulated time).  The dry-run replays the record through the same tick (TickRunner, mission, forecaster
driver, MPC-NE, safety filter) against the replay port.  The record keeps every input exactly (lossless frames,
frame and telemetry values in exact decimal form, tick times on the 1/rate grid) and both runs are deterministic,
so the setpoints agree to the record's printing precision (6 decimals: 1e-6 m/s, 1e-6 rad/s) — in practice every
column of the two records is identical — and the phases and actions exactly.  (With inputs perturbed at 1e-9, as
with telemetry printed to 10 digits, the warm-started NLopt solve takes other iteration counts and the descent
setpoints differ by up to 0.2 m/s: the replay is only as exact as its record.)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.recorder import read_events, read_ticks

ROOT = Path(__file__).resolve().parent.parent
#: The record prints setpoints with 6 decimals.
TOL = 1.5e-6


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    from companion.commands.sim import run_lockstep

    d = tmp_path_factory.mktemp("flight")
    report = run_lockstep(CompanionConfig(), "paper-harsh", seed=1, duration_s=40.0, camera=True, record_dir=str(d),
                          record_camera=True)
    return Path(report["run_dir"]), report


def test_dry_run_of_a_recorded_flight_gives_its_setpoints_tick_by_tick(flight, tmp_path):
    run_dir, report = flight
    out = tmp_path / "dry"
    # `--video RUN_DIR`: the recorder's camera recording of that flight (read as `--flight RUN_DIR`)
    p = subprocess.run([sys.executable, "-m", "companion", "dry-run", "--video", str(run_dir), "--output", str(out),
                        "--json"], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout)
    flown, replayed = read_ticks(run_dir), read_ticks(out)
    n = len(flown["t_s"])
    assert n == report["loop"]["ticks"] == len(replayed["t_s"]) == summary["ticks"]
    assert replayed["t_s"] == flown["t_s"]
    # The flight exercised the whole chain: MPC toward the pad, then the descent with J2 on.
    assert {"ALIGN", "WAIT", "LAND", "TOUCHDOWN", "DONE"} <= set(flown["phase"]) and report["landed"]
    assert np.nansum(np.asarray(flown["landing_j2"], float)) > 10
    assert replayed["phase"] == flown["phase"] and replayed["actions"] == flown["actions"]
    assert replayed["sp_sent"] == flown["sp_sent"]
    sent = np.asarray(flown["sp_sent"]) == 1
    for col in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s"):
        a, b = np.asarray(flown[col], float)[sent], np.asarray(replayed[col], float)[sent]
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
        assert np.max(np.abs(a - b)) <= TOL, (col, float(np.max(np.abs(a - b))))
    assert summary["setpoints"] == int(sent.sum())
    # The replay port acknowledged the mission's offboard request as PX4 did in flight.
    assert any("action start_offboard: accepted" in e for _, e in read_events(out))


def test_dry_run_refuses_a_directory_that_is_not_a_flight_record(tmp_path):
    p = subprocess.run([sys.executable, "-m", "companion", "dry-run", "--flight", str(tmp_path), "--output",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and "not a flight record" in p.stderr
