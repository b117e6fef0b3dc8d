"""The fault table (companion/faults.py, issue 15): every fault scenario is run and must be scored safe.

The lockstep and offline rows run on two worker processes; the real-time rows fly the daemon against the stub over
MAVLink (one shared flight for the link faults, one for the stall), synchronised on the daemon's reported phase and
the stub's clock.  The scorers themselves are tested on evidence that must fail, so that a check cannot pass by
construction.
"""

from __future__ import annotations

import json
import pytest

from companion.config import CompanionConfig
from companion.faults import (BY_NAME, CASES, check_hand_back, check_mode, check_record, check_setpoints,
                              check_touchdowns, faults_markdown, run_faults, write_fault_files)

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
              "pilot_takeover", "cpu_overload_stall", "gusts_12ms", "corrupted_video_dry_run",
              "mavlink_fuzzed_malformed", "mavlink_foreign_sysid", "bad_config"):
        assert n in names, n


@pytest.mark.e2e
def test_every_fault_scenario_ends_safe(tmp_path):
    faults = run_faults(None, CFG, tmp_path, jobs=2)
    write_fault_files(tmp_path, {"faults": faults, "fault_run": {"jobs": 2}})
    table = faults_markdown(faults)
    assert list(faults) == [c.name for c in CASES]
    unsafe = {n: r["detail"] for n, r in faults.items() if not r["safe"]}
    assert not unsafe, json.dumps(unsafe, indent=1) + "\n" + table
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["faults"]) == set(BY_NAME) and all(r["safe"] for r in summary["faults"].values())
    assert "| tag_hidden_5s_below_commit | lockstep | yes |" in (tmp_path / "summary.md").read_text()
    # the checks are evidence, not labels: every lockstep row scored each of the five
    for n, r in faults.items():
        if r["loop"] != "offline":
            assert set(r["checks"]) >= {"touchdown", "setpoints", "hand_back", "px4_mode", "record"}, n
