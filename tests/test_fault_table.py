"""The fault table (companion/faults.py, issue 15): every fault scenario is run and must be scored safe.

One test per lockstep/offline run and per real-time flight (the suite's workers spread them); the real-time rows fly
the daemon against the stub over MAVLink (one shared flight holding in WAIT for the link faults, one landing under
link faults, one landing under competing CPU-bound processes, one for the stall), synchronised on the daemon's
reported phase and the stub's clock and state.  The scorers themselves are tested on evidence that must fail, so
that a check cannot pass by construction.
"""

from __future__ import annotations

import json
import math

import pytest

from companion.config import CompanionConfig
from companion.faults import (BY_NAME, CASES, CpuOverload, check_hand_back, check_mode, check_record,
                              check_setpoints, check_touchdowns, deck_pose_figures, loop_figures, run_land_link_flight, run_link_flight,
                              run_overload_flight,
                              run_stall_flight, run_unit, units)

CFG = CompanionConfig()


def _ev(**kw):
    ev = {"touchdowns": [], "touchdowns_total": 0, "crashed": False, "ditched": False, "gaps": [], "modes": [],
          "final": {"mode": "HOLD", "armed": True, "landed_state": 2, "offset_from_deck_m": 0.5,
                    "height_above_deck_m": 3.0},
          "setpoints": {"count": 10, "non_finite": 0, "max_horizontal_m_s": 1.0, "max_vertical_m_s": 0.5,
                        "max_yaw_rate_rad_s": 0.1, "last_t_s": 1.0}}
    ev.update(kw)
    return ev


def test_the_scorers_fail_unsafe_evidence(tmp_path):
    sp = _ev()["setpoints"]
    assert check_setpoints(sp, CFG.safety)[0]
    assert not check_setpoints(dict(sp, non_finite=1), CFG.safety)[0]
    assert not check_setpoints(dict(sp, max_horizontal_m_s=CFG.safety.horizontal_speed_max_m_s + 0.1), CFG.safety)[0]
    assert not check_setpoints(dict(sp, max_yaw_rate_rad_s=CFG.safety.yaw_rate_max_rad_s * 2), CFG.safety)[0]
    # a stream that stopped for 3 s with the vehicle left in OFFBOARD, or handed back 1.5 s late
    assert not check_hand_back([{"t_s": 5.0, "length_s": 3.0, "left_offboard_after_s": None}])[0]
    assert not check_hand_back([{"t_s": 5.0, "length_s": 3.0, "left_offboard_after_s": 1.5}])[0]
    assert check_hand_back([{"t_s": 5.0, "length_s": 3.0, "left_offboard_after_s": 1.0},
                            {"t_s": 9.0, "length_s": 0.6, "left_offboard_after_s": None}])[0]
    ev = _ev()
    assert check_mode(ev, [[0.0, "OFFBOARD", True], [5.0, "HOLD", True]], "HOLD", 15.0)[0]
    assert not check_mode(ev, [[0.0, "OFFBOARD", True], [5.0, "RTL", True]], "HOLD", 15.0)[0]
    assert not check_mode(ev, [[0.0, "OFFBOARD", True]], "OFFBOARD", 15.0)[0]
    assert not check_mode(ev, [[0.0, "OFFBOARD", True], [5.0, "POSCTL", True], [6.0, "OFFBOARD", True],
                               [9.0, "HOLD", True]], "HOLD", 15.0)[0]
    assert not check_mode(_ev(final=dict(ev["final"], offset_from_deck_m=40.0)), [], "HOLD", 15.0)[0]
    td = {"deck_tilt_deg": 21.0, "sink_speed_m_s": 0.5, "offset_m": 0.1}
    assert not check_touchdowns(_ev(touchdowns=[td], touchdowns_total=1))[0]
    assert check_touchdowns(_ev(touchdowns=[dict(td, deck_tilt_deg=5.0)], touchdowns_total=1))[0]
    assert not check_touchdowns(_ev(ditched=True))[0]
    # a record that lost its last 0.5 s of ticks, and one with a torn row
    run = tmp_path / "run"
    run.mkdir()
    (run / "ticks.csv").write_text("t_s,phase\n" + "".join(f"{0.05 * k:.2f},LAND\n" for k in range(10)))
    (run / "events.log").write_text("0.0 000000 started\n")
    (run / "summary.json").write_text(json.dumps({"ticks": 20}))
    assert not check_record(run, 20.0)[0]
    (run / "summary.json").write_text(json.dumps({"ticks": 11}))
    assert check_record(run, 20.0)[0]
    (run / "ticks.csv").write_text((run / "ticks.csv").read_text() + "0.5")
    assert not check_record(run, 20.0)[0]
    assert not check_record(tmp_path / "none", 20.0)[0]


def test_every_fault_of_the_issue_is_in_the_table():
    names = {c.name for c in CASES}
    for n in ("tag_hidden_1s_align", "tag_hidden_1s_wait", "tag_hidden_1s_below_commit", "tag_hidden_5s_align",
              "tag_hidden_5s_wait", "tag_hidden_5s_below_commit", "camera_frozen", "camera_unplugged",
              "mavlink_loss_10pct", "mavlink_loss_30pct", "mavlink_cut", "mavlink_duplicated_reordered",
              "pilot_takeover", "cpu_overload_stall", "cpu_overload_process",
              "mavlink_loss_10pct_land", "mavlink_loss_30pct_below_commit", "tag_hidden_1s_realtime",
              "camera_frozen_realtime", "camera_unplugged_realtime", "gusts_12ms", "corrupted_video_dry_run",
              "mavlink_fuzzed_malformed", "mavlink_foreign_sysid", "bad_config"):
        assert n in names, n


def _assert_safe(rows: dict) -> None:
    unsafe = {n: r["detail"] for n, r in rows.items() if not r["safe"]}
    assert not unsafe, json.dumps(unsafe, indent=1)
    # the checks are evidence, not labels: every flown row scored each of the five
    for n, r in rows.items():
        if r["loop"] != "offline":
            assert set(r["checks"]) >= {"touchdown", "setpoints", "hand_back", "px4_mode", "record"}, n


# One test per lockstep/offline run (the 1 s tag hides share one landing) and one per real-time flight, so that the
# suite's workers spread them; together they are every row of the table.
@pytest.mark.e2e
@pytest.mark.parametrize("unit", units(list(BY_NAME)), ids=lambda u: "+".join(u))
def test_fault_run_is_safe(unit, tmp_path):
    rows = run_unit(unit, CFG, str(tmp_path))
    assert sorted(rows) == sorted(unit)
    _assert_safe(rows)


@pytest.mark.e2e
def test_link_and_camera_faults_in_one_flight_are_safe(tmp_path):
    names = [c.name for c in CASES if c.group == "link"]
    rows = run_link_flight(CFG, tmp_path, names, log=lambda m: None)
    assert sorted(rows) == sorted(names)
    _assert_safe(rows)
    # the camera rows of the same flight were proven by the daemon's own deck poses
    for n in ("tag_hidden_1s_realtime", "camera_frozen_realtime", "camera_unplugged_realtime"):
        assert "daemon's deck poses in the window" in rows[n]["detail"], n


@pytest.mark.e2e
def test_link_faults_through_a_landing_are_safe(tmp_path):
    names = [c.name for c in CASES if c.group == "land_link"]
    rows = run_land_link_flight(CFG, tmp_path, names, log=lambda m: None)
    assert sorted(rows) == sorted(names)
    _assert_safe(rows)
    # the 30 % window starts below the commit height and holds the touchdown
    assert "touchdown at" in rows["mavlink_loss_30pct_below_commit"]["detail"]


@pytest.mark.e2e
def test_stalled_loop_is_handed_back_within_1_s(tmp_path):
    row = run_stall_flight(CFG, tmp_path, log=lambda m: None)
    _assert_safe({"cpu_overload_stall": row})
    assert "deadman" in row["detail"]


@pytest.mark.e2e
def test_cpu_overload_from_competing_processes_is_safe(tmp_path):
    row = run_overload_flight(CFG, tmp_path, log=lambda m: None)
    _assert_safe({"cpu_overload_process": row})
    assert row["checks"]["injected"] and "deadline misses" in row["detail"]


def test_the_overload_runs_hogs_pinned_and_cleans_them_up():
    import os
    import subprocess
    import sys

    # two idle stand-ins for the daemon and the stub: pinned while the hogs run, given their CPUs back after
    procs = [subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
             for _ in range(2)]
    load = CpuOverload(procs[0].pid, procs[1].pid, hogs_per_cpu=2)
    try:
        load.start()
        hogs = list(load.procs)
        assert len(hogs) == 2 and all(h.poll() is None for h in hogs)
        assert all(os.sched_getaffinity(h.pid) == load.cpus for h in hogs)
        assert os.sched_getaffinity(procs[0].pid) == load.cpus
        assert os.sched_getaffinity(procs[1].pid) == load.others
    finally:
        load.stop()
        assert all(h.poll() is not None for h in hogs) and not load.procs
        assert os.sched_getaffinity(procs[0].pid) == load.allowed == os.sched_getaffinity(procs[1].pid)
        # a hog outlives no harness: it ends on its own after max_s
        short = CpuOverload(procs[0].pid, procs[1].pid, hogs_per_cpu=1, max_s=0.5)
        short.start()
        try:
            assert short.procs[0].wait(timeout=30) == 0
        finally:
            short.stop()
        for p in procs:
            p.kill()
            p.wait()


def test_loop_figures_count_the_deadline_misses_of_the_window(tmp_path):
    # 20 Hz ticks over 0..10 s; from 5 s each tick is 60 ms late and every other tick skips a period
    rows, over = [], 0
    for k in range(200):
        t = 0.05 * k
        late = 60.0 if t >= 5.0 else 5.0
        over += 1 if t >= 5.0 and k % 2 == 0 else 0
        rows.append(f"{t:.3f},{late},{over},8.0")
    (tmp_path / "ticks.csv").write_text("t_s,tick_late_ms,tick_overruns,mpc_solve_ms\n" + "\n".join(rows) + "\n")
    f = loop_figures(tmp_path, 5.0, 7.5, 20.0)
    assert f["window"]["overruns"] == 25 and f["window"]["late_max_ms"] == 60.0 and f["window"]["ticks"] == 50
    assert f["before"]["overruns"] == 0 and f["before"]["late_max_ms"] == 5.0
    assert loop_figures(tmp_path / "none", 0.0, 1.0, 20.0) == {}


def test_deck_pose_figures_see_a_hidden_tag_and_a_frozen_image(tmp_path):
    # 20 Hz ticks, a pose each tick; 2..3 s no pose (hidden), 5..7 s the measured deck stands still under the vehicle
    rows, t_pose = [], 0.0
    for k in range(200):
        t = 0.05 * k
        seen = not 2.0 <= t < 3.0
        t_pose = t if seen else t_pose
        z = -3.0 + 0.1 * t
        rel = 3.0 if 5.0 <= t < 7.0 else 3.0 + 0.3 * math.sin(t)
        rows.append(f"{t:.3f},{int(seen)},{t - t_pose:.3f},{z + rel:.4f},{z:.4f}")
    (tmp_path / "ticks.csv").write_text("t_s,deck_obs_new,deck_age_s,deck_z_m,z_m\n" + "\n".join(rows) + "\n")
    hid = deck_pose_figures(tmp_path, 2.0, 3.5)
    assert hid["window"]["age_max_s"] >= 0.95 and hid["window"]["poses"] == 10 and hid["before"]["age_max_s"] == 0.0
    frozen = deck_pose_figures(tmp_path, 5.0, 7.0)
    assert frozen["window"]["rel_z_range_m"] < 1e-6 < 0.1 < frozen["before"]["rel_z_range_m"]


def test_every_row_is_run_by_a_test():
    covered = [n for u in units(list(BY_NAME)) for n in u] + [c.name for c in CASES if c.loop == "realtime"]
    assert sorted(covered) == sorted(BY_NAME)


def test_the_cli_writes_the_table(tmp_path):
    from companion.cli import main as cli

    out = tmp_path / "faults"
    assert cli(["sim", "--faults", "bad_config", "--output", str(out), "--jobs", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["faults"]) == ["bad_config"] and summary["faults"]["bad_config"]["safe"] is True
    assert isinstance(summary["faults"]["bad_config"]["detail"], str)
    assert "| bad_config | offline | yes |" in (out / "summary.md").read_text()
    assert cli(["sim", "--faults", "no_such_fault", "--output", str(out)]) == 2
