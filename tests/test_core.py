"""The per-tick core: state vector, inputs hygiene (stale, out-of-order, non-finite), the record row, forecast
staleness, and the same core landing in lockstep against the SITL world (real forecaster and MPC-NE)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.core import FORECAST_MAX_AGE_S, RECORD_COLUMNS, Core, CoreInputs, vehicle_state_vector
from companion.messages import DeckForecast, DeckPose, FlightControllerStatus, VehicleState, deck_tilt_rad
from test_mission_harness import OracleForecaster, PController
from sitl.sea import paper_harsh


def test_state_vector_layout_matches_paper_eq_13():
    yaw = 0.3
    v = VehicleState(0.0, (1.0, 2.0, -3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03),
                     (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), 0.05)
    x = vehicle_state_vector(v)
    assert x.shape == (12,)
    assert np.allclose(x, [1.0, 0.1, 0.01, 2.0, 0.2, 0.02, -3.0, 0.3, 0.03, yaw, 0.05, 0.0])


def _core(**kw):
    return Core(CompanionConfig(), OracleForecaster(paper_harsh(0), ready_after_n=5), PController(), autostart=True, **kw)


def _pose(t, roll=0.05, pitch=0.02, pos=(0.0, 0.0, 0.0)):
    return DeckPose(t, pos, roll, pitch, 0.0, deck_tilt_rad(roll, pitch))


def test_deck_poses_out_of_order_or_non_finite_are_not_fed_to_the_forecaster():
    core = _core()
    poses = (_pose(1.0), _pose(0.9), _pose(1.1, roll=float("nan")), _pose(1.2, pos=(float("inf"), 0.0, 0.0)), _pose(1.3))
    core.step(CoreInputs(None, None, poses), 1.35)
    assert core.forecaster.count == 2 and core.last_pose.t_s == 1.3


def test_record_row_has_every_column_and_no_nan_text():
    core = _core()
    v = VehicleState(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), fc_time_boot_ms=4242)
    fc = FlightControllerStatus(1.0, False, "POSCTL", 1, float("nan"))
    out = core.step(CoreInputs(v, fc, (_pose(0.98),)), 1.0)
    assert tuple(out.record) == RECORD_COLUMNS
    assert out.record["fc_time_boot_ms"] == 4242 and out.record["battery_fraction"] == ""
    assert not any(str(x) == "nan" for x in out.record.values())


def test_stale_vehicle_state_sends_no_mpc_setpoint():
    core = _core()
    core.mission.phase = core.mission.phase.__class__.ALIGN
    v = VehicleState(0.0, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))
    fc = FlightControllerStatus(2.0, True, "OFFBOARD", 2)
    out = core.step(CoreInputs(v, fc, (_pose(1.99),)), 2.0)
    assert any("stale" in e for e in out.events)
    assert out.setpoint is not None and out.setpoint.velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert core.controller.calls == 0


class _StaleForecaster(OracleForecaster):
    def forecast(self, t_s):
        return super().forecast(t_s - FORECAST_MAX_AGE_S - 0.1)


def test_a_stale_forecast_is_not_ready():
    core = Core(CompanionConfig(), _StaleForecaster(paper_harsh(0), ready_after_n=1), PController())
    out = core.step(CoreInputs(None, None, (_pose(1.0), _pose(1.03))), 1.05)
    assert core.forecaster.ready and out.record["forecast_ready"] == 0


class _LevelDeckForecaster(OracleForecaster):
    """Ready, and forecasts a level deck whatever the deck does (with a measured landing mode ``mode``)."""

    mode = ""
    trusted_horizon_s = 5.0

    def forecast(self, t_s):
        z = np.zeros(self.n)
        return DeckForecast(t_s, self.step_s, z, z, z, z, self.ready, "level", None, landing_mode=self.mode,
                            landing_mode_reason="measured", quality_measured=bool(self.mode), window_now=True,
                            window_precision=1.0, window_predicted=1000, trusted_horizon_s=self.trusted_horizon_s)


def test_mode_forecast_is_suspended_while_its_trusted_horizon_is_shorter_than_the_touchdown_horizon():
    """The latch holds mode forecast for its dwell after the figures changed; with the current trusted horizon
    shorter than forecast.touchdown_horizon_s J2 would not see the descent through its barrier (extreme seed 1,
    27°): the mission gets no mode until the trust is back."""
    cfg = CompanionConfig()
    fc = _LevelDeckForecaster(paper_harsh(0), ready_after_n=10**6)  # never ready: only the mode could land
    fc.mode = "forecast"
    core = Core(cfg, fc, PController())
    seen, events = [], []
    update = core.mission.update
    core.mission.update = lambda inp, t: (seen.append(inp), update(inp, t))[1]
    for k, trusted in enumerate([5.0] * 5 + [0.5] * 5 + [5.0] * 5, start=1):
        fc.trusted_horizon_s = trusted
        out = core.step(CoreInputs(None, None, (_pose(0.05 * k - 0.01, roll=0.0, pitch=0.0),)), 0.05 * k)
        events += out.events
    assert not core.track.tripped
    assert [i.landing_mode for i in seen] == ["forecast"] * 5 + [""] * 5 + ["forecast"] * 5
    assert any("landing mode suspended: forecast trusted to 0.5 s < touchdown horizon" in e for e in events)


@pytest.mark.parametrize("mode", ["forecast", "window", "tilt_agnostic"])
def test_off_track_suspends_the_modes_that_land_on_the_forecast_only(mode):
    """Off track, the mission gets no ``forecast`` or ``window`` mode and no window; ``tilt_agnostic`` (which
    does not use the forecast) stays."""
    cfg = CompanionConfig()
    fc = _LevelDeckForecaster(paper_harsh(0), ready_after_n=1)
    fc.mode = mode
    core = Core(cfg, fc, PController())
    seen = []
    update = core.mission.update
    core.mission.update = lambda inp, t: (seen.append(inp), update(inp, t))[1]
    for k in range(1, 21):
        core.step(CoreInputs(None, None, (_pose(0.05 * k - 0.01, roll=0.2, pitch=0.0),)), 0.05 * k)
    assert core.track.tripped
    assert seen[0].landing_mode == mode and seen[0].window_now
    last = seen[-1]
    assert not last.forecast_ready and not last.window_now
    assert last.landing_mode == ("tilt_agnostic" if mode == "tilt_agnostic" else "")


def test_a_ready_forecast_that_does_not_follow_the_deck_is_not_ready():
    """The forecaster says ready but forecasts a level deck while the deck is rolled 0.2 rad: once the poses
    are compared with forecasts issued forecast.track_lag_s before them, the core withdraws readiness (J2 off)
    with the event; when the deck is level again for track_recover_s, readiness comes back."""
    cfg = CompanionConfig()
    core = Core(cfg, _LevelDeckForecaster(paper_harsh(0), ready_after_n=1), PController())
    rows, events = [], []
    for k in range(1, 61):
        t = 0.05 * k
        out = core.step(CoreInputs(None, None, (_pose(t - 0.01, roll=0.2 if t <= 1.0 else 0.0, pitch=0.0),)), t)
        rows.append((t, out.record))
        events += [(t, e) for e in out.events]
    assert core.forecaster.ready
    off = [t for t, e in events if e.startswith("forecast off track")]
    assert len(off) == 1 and cfg.forecast.track_lag_s < off[0] <= cfg.forecast.track_lag_s + 0.15, events
    assert all(r["forecast_ready"] == 1 for t, r in rows if t < off[0])
    back = [t for t, e in events if e.startswith("forecast back on track")]
    assert len(back) == 1, events
    suspended = [r for t, r in rows if off[0] <= t < back[0]]
    assert suspended and all(r["forecast_ready"] == 0 and r["forecast_off_track"] == 1 for r in suspended)
    assert all(r["forecast_ready"] == 1 for t, r in rows if t >= back[0])
    assert back[0] - 1.0 >= cfg.forecast.track_recover_s - 0.05


def test_core_lands_in_lockstep_against_the_sitl_world(tmp_path):
    from companion.commands.sim import run_lockstep

    report = run_lockstep(CompanionConfig(), "paper-harsh", seed=0, duration_s=200.0, camera=False,
                          record_dir=str(tmp_path))
    assert report["landed"], report
    td = report["touchdown"]
    assert td["tilt_deg"] < 20.0 and td["offset_m"] < 0.6
    assert report["loop"]["mpc_fallbacks"] == 0


def test_paper_harsh_seed_182_is_caught_off_track_before_the_dive_commits(tmp_path):
    """The render campaign's one failure (20.4°): a forecast re-identified on a few seconds of data passed its
    held-back check and J2 dived into a predicted 0.03 rad while the deck's tilt rose to 0.33 rad.  The tracking
    guard suspends it before the dive reaches the committed height, and the landing is a safe one."""
    import csv
    import glob

    from companion.commands.sim import run_lockstep

    cfg = CompanionConfig()
    report = run_lockstep(cfg, "paper-harsh", seed=182, duration_s=120.0, camera=True, record_dir=str(tmp_path))
    assert report["landed"] and report["touchdown"]["tilt_deg"] < 10.0, report["touchdown"]
    # its readiness lapsed (off track) and came back: the clock of "within 50 s" runs from the first ready
    assert report["touchdown"]["time_since_first_ready_s"] > report["touchdown"]["time_since_ready_s"] >= 0.0
    (ticks,) = glob.glob(str(tmp_path / "*" / "ticks.csv"))
    with open(ticks, newline="") as f:
        rows = list(csv.DictReader(f))
    first_off = min(float(r["t_s"]) for r in rows if r["forecast_off_track"] == "1")
    first_below = min(float(r["t_s"]) for r in rows if r["phase"] == "LAND" and r["height_above_deck_m"] != ""
                      and float(r["height_above_deck_m"]) < cfg.mission.landing_committed_height_m)
    assert first_off < first_below
    # the report (and so the campaign's runs.csv) counts the trips: one per rising edge of forecast_off_track
    edges = sum(1 for a, b in zip(rows, rows[1:]) if a["forecast_off_track"] == "0" and b["forecast_off_track"] == "1")
    assert report["forecast_off_track_trips"] == edges + (rows[0]["forecast_off_track"] == "1") >= 1


def test_campaign_statistics():
    from companion.commands.sim import campaign_stats

    def r(landed, tilt, attempts=1):
        return {"landed": landed, "attempts": attempts,
                "touchdown": {"tilt_deg": tilt, "sink_m_s": 1.0, "offset_m": 0.2, "time_since_ready_s": 5.0}}

    s = campaign_stats([r(True, 3.0), r(True, 12.0, 2), r(False, 30.0), r(True, 25.0)])
    assert s["runs"] == 4 and s["landed"] == 3 and s["success"] == 2
    assert s["share_under_deg"] == {"5": 0.25, "10": 0.25, "15": 0.5, "20": 0.5}
    assert s["tilt_deg"]["median"] == 12.0 and s["attempts_mean"] == 1.25


def test_a_landing_tick_always_gives_mpc_ne_a_deck():
    """Without a deck MPC-NE holds above its waiting region; on a landing tick (a descent below the committed
    height, whatever the forecast) that would be a climb away from the deck.  Every landing mode, with a ready,
    an unready or no forecast, gets a deck; only ``hold`` and non-landing ticks get none."""
    import dataclasses as dc

    from companion.mission import MissionDecision, Phase

    from companion.messages import DeckForecast

    core = _core()

    n = 50
    fc_ready = DeckForecast(0.0, 0.02, np.full(n, 0.05), np.full(n, 0.02), np.full(n, 1e-4), np.full(n, 1e-4), True)
    fc_unready = dc.replace(fc_ready, ready=False)
    for how in ("", "forecast", "window", "tilt_agnostic", "committed"):
        d = MissionDecision(Phase.LAND, "mpc", (0.0, 0.0, 0.0), landing=True, landing_mode=how)
        for forecast in (fc_ready, fc_unready, None):
            deck = core._deck_for(d, forecast, bool(forecast is not None and forecast.ready), 0.0)
            assert deck is not None and deck.ready, (how, forecast)
            assert np.all(np.isfinite(deck.roll_rad)) and np.all(np.isfinite(deck.pitch_rad))
    assert core._deck_for(MissionDecision(Phase.LAND, "mpc", (0.0, 0.0, 0.0), landing=False,
                                          landing_mode="hold"), fc_ready, True, 0.0) is None
    assert core._deck_for(MissionDecision(Phase.WAIT, "mpc", (0.0, 0.0, 0.0)), fc_ready, True, 0.0) is None


def test_a_predicted_window_needs_the_evidence_the_window_mode_needs():
    """window_now counts only with a measured precision over at least forecast.window_min_predicted_s of
    predicted windows: 1.00 over one predicted window is no evidence."""
    import dataclasses as dc
    import math as m

    from companion.messages import DeckForecast

    core = _core()
    cfg = core.cfg.forecast
    need = max(1, m.ceil(cfg.window_min_predicted_s / cfg.quality_interval_s))
    n = 10
    base = DeckForecast(0.0, 0.1, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), True, window_now=True,
                        window_precision=1.0, window_predicted=need, quality_measured=True)
    assert core._window_now(base, True)
    assert not core._window_now(dc.replace(base, window_predicted=need - 1), True)
    assert not core._window_now(dc.replace(base, window_precision=cfg.window_min_precision - 0.01), True)
    assert not core._window_now(dc.replace(base, window_now=False), True)
