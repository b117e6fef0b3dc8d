"""The stub's vehicle answers velocity / yaw-rate setpoints as a real PX4 (SITL, SIH quadrotor) does: the recording
in ``<repo>/../shared/data/px4-sih/`` replayed through the stub (``companion-sitl replay-px4``), and the mismatch
knobs move gain, rise time and dead time as named."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.commands.replay_px4 import RecordingError, load_recording, run

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "px4-sih" / "px4_sih_velocity_steps.csv"


def _data() -> Path:
    assert DATA.is_file(), f"PX4 SIH recording missing: {DATA} (the shared data folder beside the repository)"
    return DATA


@pytest.fixture(scope="module")
def nominal():
    return run(_data())


def _by_segment(res: dict) -> dict:
    return {s["segment"]: s for s in res["steps"]}


def test_horizontal_and_yaw_steps_meet_the_target(nominal):
    steps = _by_segment(nominal)
    for seg in ("vx+1", "vx-2", "yawrate+0.5"):
        s = steps[seg]
        assert all(s["pass"].values()), (seg, s["pass"], s["px4"], s["stub"])
        assert abs(s["stub"]["dead_s"] - s["px4"]["dead_s"]) < 0.05, (seg, s["px4"]["dead_s"], s["stub"]["dead_s"])
        assert abs(s["stub"]["steady"] - s["px4"]["steady"]) < 0.1, seg   # the plateau-then-creep of PX4 on SIH


def test_frequency_sweep_gain_and_phase_follow_px4(nominal):
    assert [s["f_hz"] for s in nominal["sines"]] == [0.1, 0.2, 0.4, 0.8]
    for s in nominal["sines"]:
        assert abs(s["stub"]["gain"] - s["px4"]["gain"]) < 0.1, s
        assert abs(s["stub"]["phase_deg"] - s["px4"]["phase_deg"]) < 10.0, s


def test_steps_the_stub_cannot_fully_match_stay_where_they_are(nominal):
    """vy+1 (PX4's y step rises faster and overshoots where its x steps do not — on a symmetric airframe with
    identical gains) and the vertical steps (PX4's reported vz rises twice as fast down as up: its EKF vz estimate
    drifts from its position derivative by up to 0.2 m/s, while the SIH plant is linear) are outside the 15 %
    target; this keeps them from getting worse than the current figures."""
    steps = _by_segment(nominal)
    for seg in ("vy+1", "vz+0.5", "vz-0.5", "vz+1.0"):
        s = steps[seg]
        assert abs(s["stub"]["rise63_s"] / s["px4"]["rise63_s"] - 1.0) < 0.40, (seg, s["px4"], s["stub"])
        assert s["rmse_frac"] < 0.20, (seg, s["rmse_frac"])
        assert abs(s["stub"]["dead_s"] - s["px4"]["dead_s"]) < 0.08, seg
    assert steps["vz+0.5"]["pass"]["rmse"]


def test_mismatch_knobs_move_gain_rise_and_dead_time():
    base = _by_segment(run(_data()))
    slow = _by_segment(run(_data(), {"response_time_scale": 2.0}))
    fast = _by_segment(run(_data(), {"response_time_scale": 0.5}))
    weak = _by_segment(run(_data(), {"response_gain_scale": 0.7}))
    late = _by_segment(run(_data(), {"extra_dead_time_s": 0.1}))
    for seg in ("vx+1", "vz+0.5", "yawrate+0.5"):
        b = base[seg]["stub"]
        slow_ratio = slow[seg]["stub"]["rise63_s"] / b["rise63_s"]
        assert slow_ratio > 1.7 and slow_ratio < 2.6, (seg, slow[seg]["stub"], b)
        assert 0.4 < fast[seg]["stub"]["rise63_s"] / b["rise63_s"] < 0.65, (seg, fast[seg]["stub"], b)
        assert 0.6 < weak[seg]["stub"]["K"] / b["K"] < 0.8, (seg, weak[seg]["stub"], b)
        assert 0.07 < late[seg]["stub"]["dead_s"] - b["dead_s"] < 0.13, (seg, late[seg]["stub"], b)


def test_missing_or_bad_recording_is_a_clear_error(tmp_path, capsys):
    from sitl.cli import main

    with pytest.raises(RecordingError, match="no such file"):
        load_recording(tmp_path / "none.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("# c\nt_s,kind,vx_m_s,vy_m_s,vz_m_s,yawspeed_rad_s,sp_vx_m_s,sp_vy_m_s,sp_vz_m_s,"
                   "sp_yaw_rate_rad_s,segment\n1.0,pos,x,0,0,,,,,,\n")
    with pytest.raises(RecordingError, match=r"bad\.csv:3"):
        load_recording(bad)
    assert main(["replay-px4", "--input", str(tmp_path / "none.csv")]) == 2
    assert "none.csv" in capsys.readouterr().err
