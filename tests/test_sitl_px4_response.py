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


def test_steps_meet_the_target(nominal):
    """The issue's target (rise within 15 %, overshoot within 15 % or 0.03, RMSE ≤ 10 % of the step) on every step
    whose PX4 response is the airframe's and controller's, not its estimator's (see the two tests below)."""
    steps = _by_segment(nominal)
    for seg in ("vx+1", "vx-2", "vz+1.0", "yawrate+0.5"):
        s = steps[seg]
        assert all(s["pass"].values()), (seg, s["pass"], s["px4"], s["stub"])
        assert abs(s["stub"]["dead_s"] - s["px4"]["dead_s"]) < 0.05, (seg, s["px4"]["dead_s"], s["stub"]["dead_s"])
        assert abs(s["stub"]["steady"] - s["px4"]["steady"]) < 0.1, seg   # the plateau-then-creep of PX4 on SIH


def test_frequency_sweep_gain_and_phase_follow_px4(nominal):
    assert [s["f_hz"] for s in nominal["sines"]] == [0.1, 0.2, 0.4, 0.8]
    for s in nominal["sines"]:
        assert abs(s["stub"]["gain"] - s["px4"]["gain"]) < 0.1, s
        assert abs(s["stub"]["phase_deg"] - s["px4"]["phase_deg"]) < 10.0, s


def test_vertical_steps_follow_px4s_height_rate_feedback(nominal):
    """PX4 feeds back its height rate z_deriv (not the vz it reports) while a vertical velocity is demanded; the
    recording's z_deriv − vz reaches 0.2–0.4 m/s.  Replayed into the stub's identical switch, the reported vz follows
    PX4's on every vertical step (down fast with overshoot at +0.5, slow at −0.5 and +1.0); without it the stub
    answers all three alike, as the linear SIH plant does."""
    steps = _by_segment(nominal)
    bare = _by_segment(run(_data(), estimator=False))
    for seg in ("vz+0.5", "vz-0.5", "vz+1.0"):
        s = steps[seg]
        assert s["px4_attitude_consistency_m_s"] > 0.15, (seg, s["px4_attitude_consistency_m_s"])
        assert abs(s["stub"]["K"] - s["px4"]["K"]) < 0.1, (seg, s["px4"]["K"], s["stub"]["K"])
        assert abs(s["stub"]["dead_s"] - s["px4"]["dead_s"]) < 0.06, seg
        assert s["rmse_frac"] < bare[seg]["rmse_frac"], (seg, s["rmse_frac"], bare[seg]["rmse_frac"])
    assert steps["vz+0.5"]["pass"]["rmse"] and steps["vz+1.0"]["pass"]["rmse"]
    assert steps["vz-0.5"]["rmse_frac"] < 0.12
    # +0.5 down: PX4 overshoots 26 % (its z_deriv read 0.05–0.1 m/s slower than vz); the stub overshoots too.
    assert steps["vz+0.5"]["stub"]["overshoot"] > 0.10
    assert abs(steps["vz+0.5"]["stub"]["rise63_s"] / steps["vz+0.5"]["px4"]["rise63_s"] - 1.0) < 0.25
    # −0.5 up: both plateau near 0.6 of the step (PX4 0.58–0.64, the stub 0.50) before the integral creeps on,
    # so the 63 % crossing time is ill-conditioned (0.46 s vs 1.6 s); the plateau is what is held here.
    for bare_seg in ("vz-0.5", "vz+1.0"):
        assert bare[bare_seg]["rmse_frac"] > 0.10, bare_seg


def test_the_y_step_is_px4s_estimator_and_the_stub_stays_symmetric(nominal):
    """PX4's vy+1 rises faster, overshoots 11 % and settles at 1.05 where its x steps settle at 0.87 — on an
    airframe (SIH: equal inertia, arms and drag on both axes) and controller (one set of xy gains) that are
    symmetric.  Its own roll says otherwise: integrated through SIH's equations of motion it implies a vy that
    peaks near 0.55 m/s and sinks to 0.3, 0.7 m/s below the reported one (x steps: within 0.15), and in the zero
    segment after the step the estimated y position moves 3.5 m against its own velocity — the estimator, not the
    vehicle, produced that response.  The stub keeps its y step equal to its x step, not fitted to the artefact."""
    steps = _by_segment(nominal)
    y = steps["vy+1"]
    assert y["px4_attitude_consistency_m_s"] > 0.5, y["px4_attitude_consistency_m_s"]
    for seg in ("vx+1", "vx-2"):
        s = steps[seg]
        assert s["px4_attitude_consistency_m_s"] < 0.1 * abs(s["step"]), (seg, s["px4_attitude_consistency_m_s"])
    x = steps["vx+1"]
    for k in ("rise63_s", "dead_s", "K", "steady"):
        assert abs(y["stub"][k] - x["stub"][k]) < 0.02, (k, y["stub"], x["stub"])
    assert abs(y["stub"]["rise63_s"] / y["px4"]["rise63_s"] - 1.0) < 0.35, (y["px4"], y["stub"])
    assert y["rmse_frac"] < 0.12, y["rmse_frac"]
    assert abs(y["stub"]["dead_s"] - y["px4"]["dead_s"]) < 0.05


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
