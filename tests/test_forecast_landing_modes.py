"""The forecast's measured landing mode wired into the mission, the core and MPC-NE (issue 14; docs/landing-modes.md):
the hysteresis on the mode, J2 over the trusted horizon only, and lockstep landings on the calm sea (true deck +
noise) with the mode the figures choose and with each mode forced through the configuration."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np

from companion.commands.sim import run_lockstep
from companion.config import CompanionConfig
from companion.pipeline.forecast_quality import LandingModeLatch
from companion.pipeline.mpc import DeckTilt, MpcNe
from companion.schema.mpc import MpcConfig


def test_mode_latch_adopts_the_first_mode_and_a_change_only_after_the_dwell():
    latch = LandingModeLatch(2.0)
    assert latch.update(0.0, "", "not measured") == ("", "not measured")
    assert latch.update(1.0, "window", "w")[0] == "window"  # the first measured mode at once
    # chatter shorter than the dwell never changes the mode
    for k in range(30):
        t = 1.1 + 0.1 * k
        assert latch.update(t, "forecast" if k % 5 < 4 else "window", "x")[0] == "window"
    # a change held for the dwell is adopted
    seen = [latch.update(5.0 + 0.1 * k, "tilt_agnostic", "t")[0] for k in range(25)]
    assert seen[:19] == ["window"] * 19 and seen[-1] == "tilt_agnostic"
    assert latch.reason == "t"
    assert latch.update(8.0, "", "stale")[0] == ""  # no measured forecast resets


def test_j2_counts_only_the_steps_within_the_trusted_horizon():
    cfg = MpcConfig()
    mpc = MpcNe(cfg)
    n = cfg.prediction_steps + 1
    tilt = np.full(n, 0.2)
    full = mpc._tilt_weight(DeckTilt(cfg.step_s, tilt, tilt))
    half = mpc._tilt_weight(DeckTilt(cfg.step_s, tilt, tilt, trusted_horizon_s=0.5))
    off = mpc._tilt_weight(DeckTilt(cfg.step_s, tilt, tilt, trusted_horizon_s=0.0))
    times = cfg.step_s * np.arange(1, cfg.prediction_steps + 1)
    assert np.allclose(full, cfg.alpha_landing * 0.08)
    assert np.allclose(half[times <= 0.5 + 1e-9], full[times <= 0.5 + 1e-9]) and np.all(half[times > 0.5 + 1e-9] == 0)
    assert np.all(off == 0.0)


def _cfg(forecast=None, mission=None) -> CompanionConfig:
    c = CompanionConfig()
    return dataclasses.replace(c, forecast=dataclasses.replace(c.forecast, **(forecast or {})),
                               mission=dataclasses.replace(c.mission, **(mission or {})))


#: the forecast never trusted and its windows never enough: the figures choose the configured fallback
USELESS = dict(trust_nrmse=1e-9, window_min_precision=1.0, window_min_predicted_s=1e6)


def _fly(tmp_path, cfg, duration_s=80.0):
    report = run_lockstep(cfg, "calm", duration_s=duration_s, camera=False, record_dir=str(tmp_path))
    run = report["run_dir"]
    with open(f"{run}/ticks.csv") as fh:
        ticks = list(csv.DictReader(fh))
    with open(f"{run}/events.log") as fh:
        events = fh.read()
    return report, ticks, events


def test_calm_true_deck_lands_in_window_mode(tmp_path):
    """The calm deck (tilt under 5 deg) is a window all the time: the forecast is never "ready" (its relative
    error at 1 s is large, the absolute tilt harmless) but its windows are right, so it lands."""
    report, ticks, events = _fly(tmp_path, CompanionConfig())
    assert report["landed"] and report["attempts"] == 1, report
    assert report["touchdown"]["tilt_deg"] < 5.0
    assert report["touchdown"]["offset_m"] < 0.3
    assert "landing mode window" in events
    assert report["phases"]["WAIT"] < 60.0


def test_forced_window_mode_holds_then_commits_in_a_predicted_window(tmp_path):
    cfg = _cfg(forecast=dict(trust_nrmse=1e-9, window_min_precision=0.01, window_min_predicted_s=0.0))
    report, ticks, events = _fly(tmp_path, cfg)
    assert report["landed"] and report["touchdown"]["tilt_deg"] < 8.0, report
    land = [r for r in ticks if r["phase"] == "LAND"]
    hows = [r["landing_how"] for r in land]
    # held (J2 off, no descent) first, then the committed descent, never J2 with the untrusted forecast
    assert hows[0] == "hold" and "window" in hows
    first = hows.index("window")
    assert all(h == "window" for h in hows[first:])
    assert land[first]["forecast_window_now"] == "1"
    assert float(land[first]["height_above_deck_m"]) <= cfg.mission.window_commit_max_height_m + 1e-6
    assert "committing to the descent" in events and "forecast ready" not in events
    assert all(r["forecast_mode"] == "window" for r in land)


def test_forced_tilt_agnostic_lands_with_j2_off_within_the_envelope(tmp_path):
    report, ticks, events = _fly(tmp_path, _cfg(forecast=dict(USELESS, landing_fallback="tilt_agnostic")))
    assert report["landed"] and report["touchdown"]["tilt_deg"] < 8.0, report
    land = [r for r in ticks if r["phase"] == "LAND"]
    assert land and all(r["landing_how"] == "tilt_agnostic" for r in land if r["landing_j2"] == "1")
    assert "landing mode tilt_agnostic" in events and "J2 off, deck tilt at most" in events
    # WAIT lasted at least the envelope's window (the measured tilt had to cover it)
    assert report["phases"]["WAIT"] >= 0.5 * CompanionConfig().mission.tilt_agnostic_window_s


def test_tilt_agnostic_outside_its_envelope_waits_and_times_out_with_the_reason(tmp_path):
    cfg = _cfg(forecast=dict(USELESS, landing_fallback="tilt_agnostic"),
               mission=dict(tilt_agnostic_max_deck_tilt_deg=0.5, forecast_timeout_s=35.0))
    report, ticks, events = _fly(tmp_path, cfg)
    assert not report["landed"] and report["final_phase"] == "HANDED_BACK", report
    assert "LAND" not in report["phases"]
    assert "forecast not ready in time (landing mode tilt_agnostic" in events and "> 0.5 deg" in events


def test_forced_abort_climbs_and_hands_back_with_the_named_reason(tmp_path):
    cfg = _cfg(forecast=dict(USELESS, landing_fallback="abort"))
    report, ticks, events = _fly(tmp_path, cfg)
    assert not report["landed"] and report["final_phase"] == "HANDED_BACK", report
    assert "LAND" not in report["phases"] and report["attempts"] == 1
    assert "landing mode abort: no landing on this sea (forecast trusted to 0 s" in events
    assert "handing back: landing mode abort" in events
    # it climbed to the safe height before handing back
    heights = [float(r["height_above_deck_m"]) for r in ticks if r["phase"] == "ABORT" and r["height_above_deck_m"]]
    assert max(heights) >= cfg.mission.abort_height_m - cfg.mission.abort_height_tolerance_m - 0.05
    wait_s = report["phases"]["WAIT"]
    assert cfg.mission.landing_mode_abort_after_s <= wait_s < cfg.mission.landing_mode_abort_after_s + 5.0
    assert math.isfinite(wait_s)


def test_a_forecast_lapse_with_a_measured_mode_holds_in_land_instead_of_aborting():
    """Against the fake autopilot (tests/test_mission_harness.py): the forecast goes un-ready in LAND while its
    measured mode is tilt_agnostic outside the envelope — no "forecast lost confidence" abort; the vehicle holds at
    least lapse_hold_height_m above the deck until the landing window timeout."""
    from test_mission_harness import Harness, OracleForecaster, PController

    class ModeOracle(OracleForecaster):
        def forecast(self, t_s):
            return dataclasses.replace(super().forecast(t_s), landing_mode="tilt_agnostic", quality_measured=True,
                                       landing_mode_reason="test figures")

    cfg = _cfg(mission=dict(search_height_m=4.0, max_attempts=1, landing_window_timeout_s=30.0,
                            tilt_agnostic_max_deck_tilt_deg=0.5))
    h = Harness(cfg=cfg, controller=PController(window_rad=-1.0))
    h.forecaster = ModeOracle(h.sea, h.ready_after_n)
    h.core.forecaster = h.forecaster
    h.run(200.0, until_phase="LAND")
    lost_at = h.t_s + 1.0
    h.forecaster.lose_at_s = lost_at
    h.run(cfg.mission.forecast_loss_grace_s + 10.0)
    assert h.core.phase == "LAND", h.phases()
    assert not any("forecast lost confidence" in e for _, e in h.events)
    heights = [o.record["height_above_deck_m"] for t, o in h.outputs if t > lost_at + 3.0]
    assert min(heights) >= cfg.mission.lapse_hold_height_m - 0.3
    h.run(40.0)
    assert any("no landing window within 30 s" in e for _, e in h.events)
    assert h.phases()[-1] == "HANDED_BACK"


def test_landing_mode_config_rules():
    c = CompanionConfig()
    bad = dataclasses.replace(c.mission, window_hold_height_m=1.5, window_commit_max_height_m=1.2)
    assert "window_commit_max_height_m" in {k for k, _ in bad.validate()}
    assert "tilt_agnostic_max_deck_tilt_deg" in {
        k for k, _ in dataclasses.replace(c.mission, tilt_agnostic_max_deck_tilt_deg=95.0).validate()}
    assert "landing_mode_dwell_s" in {k for k, _ in dataclasses.replace(c.forecast, landing_mode_dwell_s=-1.0).validate()}
    assert c.mission.validate() == [] and c.forecast.validate() == []
