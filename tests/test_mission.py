"""Mission state machine against the fake autopilot, in lockstep (see test_mission_harness)."""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.config import CompanionConfig
from companion.mission import Mission, MissionInputs, Phase
from companion.messages import FlightControllerStatus, VehicleState
from test_mission_harness import Harness, PController


def _cfg(**mission):
    c = CompanionConfig()
    return dataclasses.replace(c, mission=dataclasses.replace(c.mission, **mission))


def test_complete_landing_goes_through_every_phase_and_disarms():
    h = Harness(cfg=_cfg(search_height_m=4.0, align_settle_s=3.0), hidden=((0.0, 4.0),), ready_after_n=400)
    out = h.run(200.0, until_phase="DONE")
    assert out is not None and out.phase == "DONE", h.phases()
    assert h.phases() == ["ARMING", "PRESTREAM", "ENGAGING", "SEARCH", "ALIGN", "WAIT", "LAND", "TOUCHDOWN", "DONE"]
    # SEARCH climbed until the tag came into view (hidden for the first 4 s).
    z_found = next(o.record["z_m"] for _, o in h.outputs if o.phase == "ALIGN")
    assert z_found < -1.0
    assert not h.fc.armed
    td = h.core.touchdown_summary()
    assert td is not None and td["offset_m"] < 0.3
    # Landed through a window: the true deck tilt at touchdown is small (the P-controller waits for < 0.12 rad).
    tilt = h.deck_pose(td["t_s"]).tilt_rad
    assert tilt < np.radians(10), np.degrees(tilt)
    # J2 (landing flag) was only on in LAND.
    for _, o in h.outputs:
        if o.record["landing_j2"] == 1:
            assert o.phase == "LAND"


def test_offboard_is_requested_only_after_a_second_of_setpoints():
    h = Harness()
    h.run(4.0)
    t_start = [t for t, a in h.fc.commands if a == "start_offboard"]
    t_first_sp = min(sp.t_s for sp in h.fc.sent)
    assert t_start and t_start[0] - t_first_sp >= 1.0
    assert h.fc.mode == "OFFBOARD"


def test_pilot_takeover_mid_descent_stands_down_in_the_same_tick_and_never_reengages():
    h = Harness(cfg=_cfg(search_height_m=4.0))
    h.run(200.0, until_phase="LAND")
    h.run(1.0)
    assert h.core.phase == Phase.LAND
    h.fc.pilot_takeover("POSCTL")
    t_takeover = h.t_s
    n_sent = len(h.fc.sent)
    h.run(0.06)  # at least one control tick
    # The first tick that saw POSCTL is STAND_DOWN and sent nothing.
    tick = next(o for t, o in h.outputs if t >= t_takeover and o.record["fc_mode"] == "POSCTL")
    assert tick.phase == "STAND_DOWN" and tick.setpoint is None and tick.actions == ()
    h.run(10.0)
    assert len(h.fc.sent) == n_sent, "setpoints were sent after standing down"
    assert "start_offboard" not in [a for t, a in h.fc.commands if t > tick.record["t_s"]]
    assert h.fc.mode == "POSCTL"
    # A new command re-engages.
    h.commands[h.t_s + 0.01] = "start"
    h.run(5.0)
    assert h.fc.mode == "OFFBOARD"


def test_px4_failsafe_leaving_offboard_also_stands_down():
    h = Harness(cfg=_cfg(search_height_m=4.0))
    h.run(200.0, until_phase="ALIGN")
    h.fc.pilot_takeover("HOLD")
    h.run(0.1)
    assert h.core.phase == Phase.STAND_DOWN


def test_tag_hidden_during_descent_climbs_and_reacquires():
    h = Harness(cfg=_cfg(search_height_m=4.0))
    h.run(200.0, until_phase="LAND")
    t0 = h.t_s
    # Hide the tag for 5 s while still well above the deck.
    h.hidden = ((t0, t0 + 5.0),)
    h.run(5.0)
    phases = h.phases()
    assert "REACQUIRE" in phases
    i = len(phases) - 1 - phases[::-1].index("REACQUIRE")
    # LAND tolerates landing_tag_loss_grace_s without the tag, then REACQUIRE climbs.
    z_lost = next(o.record["z_m"] for t, o in h.outputs if t >= t0 and o.phase == "REACQUIRE")
    t_lost = next(t for t, o in h.outputs if t >= t0 and o.phase == "REACQUIRE")
    assert t_lost - t0 >= h.cfg.mission.landing_tag_loss_grace_s
    assert h.fc.position_ned_m[2] < z_lost - 0.5, "did not climb while the tag was lost"
    # Re-acquired: the landing resumes where it was (LAND, the forecast is still ready) and completes.
    out = h.run(200.0, until_phase="DONE")
    assert any("tag re-acquired; resuming LAND" in e for _, e in h.events)
    assert out.phase == "DONE"
    assert h.phases()[i + 1] == "LAND"


def test_tag_lost_for_longer_than_the_timeout_searches_around_the_pad_then_hands_back():
    cfg = _cfg(search_height_m=4.0, search_timeout_s=20.0)
    h = Harness(cfg=cfg, ready_after_n=10**6)
    h.run(200.0, until_phase="WAIT")
    h.hidden = ((h.t_s, 1e9),)
    h.run(h.cfg.safety.tag_loss_timeout_s + 2.0)
    assert h.core.phase == Phase.SEARCH
    assert any("searching around its predicted position" in e for _, e in h.events)
    # The search pattern is centred on the pad (2, -1), not on the take-off point.
    t_search = h.t_s
    h.run(cfg.mission.search_timeout_s + 1.0)
    refs = np.array([(o.record["ref_x_m"], o.record["ref_y_m"]) for t, o in h.outputs if t >= t_search
                     and o.phase == "SEARCH"])
    assert abs(refs[0, 0] - 2.0) < 0.1 and abs(refs[0, 1] + 1.0) < 0.1
    assert np.max(np.hypot(refs[:, 0] - 2.0, refs[:, 1] + 1.0)) > 2.0, "no search pattern flown"
    assert h.core.phase == Phase.HANDED_BACK
    assert h.fc.mode == "HOLD"


def test_tag_lost_for_longer_than_the_timeout_hands_back_without_the_search_fallback():
    h = Harness(cfg=_cfg(search_height_m=4.0, reacquire_search=False), ready_after_n=10**6)
    h.run(200.0, until_phase="WAIT")
    h.hidden = ((h.t_s, 1e9),)
    h.run(h.cfg.safety.tag_loss_timeout_s + 2.0)
    assert h.core.phase == Phase.HANDED_BACK
    assert h.fc.mode == "HOLD"


def test_no_window_in_time_aborts_to_safe_height_and_retries_then_hands_back():
    cfg = _cfg(search_height_m=4.0, landing_window_timeout_s=8.0, max_attempts=2)
    # A controller that never finds a window (tilt threshold below zero).
    h = Harness(cfg=cfg, controller=PController(window_rad=-1.0))
    h.run(400.0, until_phase="HANDED_BACK")
    p = h.phases()
    assert p.count("LAND") == 2 and p.count("ABORT") == 2, p
    assert p[-1] == "HANDED_BACK"
    heights = [o.record["height_above_deck_m"] for _, o in h.outputs if o.phase == "ALIGN" and o.record["attempt"] == 2]
    assert heights and max(heights) >= cfg.mission.abort_height_m - 0.35


def test_forecast_losing_confidence_during_landing_aborts():
    h = Harness(cfg=_cfg(search_height_m=4.0, max_attempts=1), controller=PController(window_rad=-1.0))
    h.run(200.0, until_phase="LAND")
    h.forecaster.lose_at_s = h.t_s + 1.0
    h.run(10.0)
    assert "ABORT" in h.phases()
    assert any("forecast lost confidence" in e for _, e in h.events)
    # Without a forecast the vehicle never went down to the deck.
    heights = [o.record["height_above_deck_m"] for t, o in h.outputs
               if t > h.forecaster.lose_at_s and o.record["height_above_deck_m"] != ""]
    assert heights and min(heights) > 0.9
    # During the grace period it held its height (lapse_hold_height_m at least) instead of climbing back up.
    refs = [o.record["height_above_deck_m"] for t, o in h.outputs if o.phase == "LAND" and t > h.forecaster.lose_at_s]
    assert refs and max(refs) < h.cfg.mission.align_height_m - 0.5


def test_battery_below_reserve_hands_back_before_landing_and_critical_anytime():
    h = Harness(cfg=_cfg(search_height_m=4.0), ready_after_n=10**6)
    h.run(200.0, until_phase="WAIT")
    h.fc.battery_fraction = 0.2
    h.run(0.2)
    assert h.core.phase == Phase.HANDED_BACK
    assert any("reserve" in e for _, e in h.events)
    # Critical during LAND also hands back.
    h2 = Harness(cfg=_cfg(search_height_m=4.0), controller=PController(window_rad=-1.0))
    h2.run(200.0, until_phase="LAND")
    h2.fc.battery_fraction = 0.2
    h2.run(0.2)
    assert h2.core.phase == Phase.LAND, "reserve must not interrupt the final descent"
    h2.fc.battery_fraction = 0.05
    h2.run(0.2)
    assert h2.core.phase == Phase.HANDED_BACK


def test_deadman_tripped_stands_down():
    h = Harness(cfg=_cfg(search_height_m=4.0))
    h.run(200.0, until_phase="ALIGN")
    v = h.fc.vehicle.get().value
    s = h.fc.status.get().value
    from companion.core import CoreInputs
    out = h.core.step(CoreInputs(v, s, (), None, deadman_tripped=True), h.t_s + 0.05)
    assert out.phase == "STAND_DOWN" and out.setpoint is None


def test_mpc_nan_never_reaches_the_autopilot():
    h = Harness(cfg=_cfg(search_height_m=4.0), controller=PController(nan_after=5))
    h.run(60.0)
    assert h.fc.sent, "nothing sent"
    assert all(sp.is_finite() for sp in h.fc.sent)
    assert any(o.record["mpc_status"] == "exception" for _, o in h.outputs)


def test_arming_refused_fails_cleanly():
    h = Harness()
    h.fc.refuse_arm = True
    h.run(15.0)
    assert h.core.phase == Phase.FAILED
    assert all(a == "arm" for _, a in h.fc.commands)


def test_mission_without_vehicle_state_sends_nothing_before_engaging():
    m = Mission(CompanionConfig().mission, CompanionConfig().safety, autostart=True)
    d = m.update(MissionInputs(None, None, None, False, False), 0.0)
    assert d.mode == "none" and d.actions == ()


def test_landed_state_confirms_touchdown():
    cfg = CompanionConfig()
    m = Mission(cfg.mission, cfg.safety)
    m.phase = Phase.LAND
    m.phase_since_s = 0.0
    from companion.messages import DeckPose
    pad = DeckPose(1.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
    v = VehicleState(1.0, (0.0, 0.0, -0.5), (0.0, 0.0, 0.0))
    fc = FlightControllerStatus(1.0, True, "OFFBOARD", landed_state=1)
    m.offboard.expect_offboard()
    d = m.update(MissionInputs(v, fc, pad, True, True), 1.0)
    assert d.phase == Phase.TOUCHDOWN and "landed_state" in m.touchdown.reason


def test_autostart_never_grabs_a_vehicle_already_flying():
    cfg = CompanionConfig()
    m = Mission(cfg.mission, cfg.safety, autostart=True)
    v = VehicleState(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    flying = FlightControllerStatus(0.0, True, "HOLD", landed_state=2)
    for i in range(40):
        d = m.update(MissionInputs(v, flying, None, False, False), i * 0.05)
        assert d.mode == "none" and d.actions == ()
    assert m.phase == Phase.IDLE
    d = m.update(MissionInputs(v, flying, None, False, False, command="start"), 2.0)
    assert m.phase == Phase.PRESTREAM or d.phase in (Phase.ARMING, Phase.PRESTREAM)


def test_operator_abort_during_landing_climbs_to_safe_height_then_hands_back():
    cfg = _cfg(search_height_m=4.0)
    h = Harness(cfg=cfg, controller=PController(window_rad=-1.0))
    h.run(200.0, until_phase="LAND")
    h.commands[h.t_s + 0.01] = "abort"
    h.run(30.0, until_phase="HANDED_BACK")
    p = h.phases()
    assert p[-3:] == ["LAND", "ABORT", "HANDED_BACK"], p
    heights = [o.record["height_above_deck_m"] for _, o in h.outputs if o.phase == "ABORT"]
    assert max(heights) >= cfg.mission.abort_height_m - 0.35
    assert h.fc.mode == "HOLD"


def test_a_descent_committed_with_j2_keeps_j2_to_the_deck_when_the_forecast_lapses():
    """Below the blind height the descent is committed; if J2 timed it, J2 stays on to touchdown even when the
    forecast stops being ready and the camera loses the tag (both happen this close to the deck)."""
    h = Harness(cfg=_cfg(search_height_m=4.0, align_settle_s=3.0), ready_after_n=400)
    h.run(200.0, until_phase="LAND")
    committed_t = None
    for _ in range(4000):
        h.run(0.05)
        last = h.outputs[-1][1]
        height = last.record["height_above_deck_m"]
        if committed_t is None and last.phase == "LAND" and height != "" and height < 0.7:
            committed_t = h.t_s
            h.forecaster.lose_at_s = h.t_s - 1.0  # not ready from now on
            h.hidden = ((h.t_s, h.t_s + 100.0),)  # and the tag out of view
        if last.phase in ("TOUCHDOWN", "DONE"):
            break
    assert committed_t is not None, h.phases()
    assert "TOUCHDOWN" in h.phases(), h.phases()
    after = [o for t, o in h.outputs if t > committed_t and o.phase == "LAND"]
    assert after, "touched down on the very tick of commitment"
    assert not any(o.record["forecast_ready"] for o in after[1:])  # the lapse did happen
    assert all(o.record["landing_j2"] == 1 for o in after)
    # the committed descent holds MPC-NE's landing gate open; above the committed height it did not
    cfg = h.cfg.mission
    assert all(o.record["landing_committed"] == 1 for o in after)
    above = [o for t, o in h.outputs if o.phase == "LAND" and o.record["height_above_deck_m"] != ""
             and o.record["height_above_deck_m"] > cfg.landing_committed_height_m + 0.05]
    assert above and all(o.record["landing_committed"] == 0 for o in above)


def test_a_tag_lost_during_abort_resumes_the_abort_so_the_retry_is_counted():
    cfg = _cfg(search_height_m=4.0, landing_window_timeout_s=6.0, max_attempts=2)
    h = Harness(cfg=cfg, controller=PController(window_rad=-1.0))
    h.run(200.0, until_phase="ABORT")
    assert h.core.mission.attempt == 1
    h.hidden = ((h.t_s, h.t_s + 1.5),)
    h.run(60.0, until_phase="ALIGN")
    phases = h.phases()
    assert phases[-4:] == ["ABORT", "REACQUIRE", "ABORT", "ALIGN"], phases
    assert h.core.mission.attempt == 2
    assert any("tag re-acquired; resuming ABORT" in e for _, e in h.events)


def _land_ticks(vz_m_s, t0=1.0, seconds=2.0, fresh=False, deck_vz_m_s=None, **mission):
    """A mission in LAND 5 cm (gear) above a deck at NED z 0 whose pose is stale (seen at t 0) or fresh: the
    vehicle moves at ``vz_m_s`` (down positive), the deck height stays the last estimate.  Returns the decisions."""
    from companion.messages import DeckPose

    cfg = _cfg(**mission)
    m = Mission(cfg.mission, cfg.safety)
    m.phase, m.phase_since_s = Phase.LAND, 0.0
    m.offboard.expect_offboard()
    out = []
    z0 = -(cfg.mission.gear_height_m + 0.05)
    # the tag last seen at t 0, 0.5 m above the deck
    m.update(MissionInputs(VehicleState(0.0, (0.0, 0.0, z0 - 0.45), (0.0, 0.0, 0.0)),
                           FlightControllerStatus(0.0, True, "OFFBOARD", landed_state=2),
                           DeckPose(0.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0), True, True, deck_z_ned_m=0.0), 0.0)
    for k in range(int(seconds * 20) + 1):
        t = t0 + 0.05 * k
        pad = DeckPose(t if fresh else 0.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        v = VehicleState(t, (0.0, 0.0, z0 + vz_m_s * (t - t0)), (0.0, 0.0, vz_m_s))
        fc = FlightControllerStatus(t, True, "OFFBOARD", landed_state=2)
        d = m.update(MissionInputs(v, fc, pad, fresh, True, deck_z_ned_m=0.0, deck_vz_ned_m_s=deck_vz_m_s), t)
        out.append((t, d))
        if d.phase != Phase.LAND:
            break
    return m, out


def test_at_the_deck_the_vehicle_presses_down_and_a_deck_moving_down_under_it_is_confirmed_blind():
    """The tag is out of view at the deck and the deck height is the last estimate; the deck moves down at
    0.2 m/s with the vehicle standing on it (so |vz| never settles and the estimated height goes negative).  The
    mission presses down (never climbs off) and confirms the contact once the vehicle has been held up, sinking
    slower than the press by more than the margin, for touchdown_blind_confirm_s."""
    cfg = CompanionConfig().mission
    assert 0.2 < cfg.touchdown_contact_press_m_s - cfg.touchdown_blocked_margin_m_s
    m, out = _land_ticks(0.2)
    pressing = [d for _, d in out if d.phase == Phase.LAND]
    assert pressing and all(d.mode == "mpc" and d.vertical_velocity_m_s == cfg.touchdown_contact_press_m_s
                            for d in pressing)
    assert any("gear at the deck" in e for e in pressing[0].events)
    t_td, last = out[-1]
    assert last.phase == Phase.TOUCHDOWN and m.touchdown.reason == "pressing, held up by the deck"
    assert cfg.touchdown_blind_confirm_s <= t_td - out[0][0] <= cfg.touchdown_blind_confirm_s + 0.1


def test_pressing_in_free_air_is_not_a_touchdown():
    """A stale deck estimate says "at the deck" while the vehicle is still in the air: it sinks at the press,
    which is not a contact, and keeps pressing down."""
    cfg = CompanionConfig().mission
    m, out = _land_ticks(cfg.touchdown_contact_press_m_s - 0.05, seconds=3.0)
    assert m.touchdown is None and all(d.phase == Phase.LAND for _, d in out)
    assert all(d.vertical_velocity_m_s == cfg.touchdown_contact_press_m_s for _, d in out)


def test_with_a_fresh_deck_pose_the_arrested_descent_is_measured_relative_to_the_deck():
    """Standing on a deck that moves down at 0.3 m/s with the tag in view: the sink relative to the deck (its
    heave track's velocity) is 0, a contact; the same sink against no deck velocity is a descent."""
    m, out = _land_ticks(0.3, fresh=True, deck_vz_m_s=0.3)
    assert out[-1][1].phase == Phase.TOUCHDOWN and m.touchdown.reason == "height above deck"
    m, out = _land_ticks(0.3, fresh=True, deck_vz_m_s=None, seconds=1.0)
    assert m.touchdown is None


def test_a_window_descent_is_released_above_the_committed_height_when_the_measured_mode_is_gone():
    """Window mode, 1.1 m above the deck (below window_commit_max_height_m): a predicted window commits the
    descent; when the landing mode disappears (the core's tracking guard: forecast off track) the descent is
    released above the committed height (a hold, not a window descent), but not below it."""
    from companion.messages import DeckPose

    cfg = _cfg()
    mc = cfg.mission

    def decide(m, t, height_m, mode, window_now):
        v = VehicleState(t, (0.0, 0.0, -(mc.gear_height_m + height_m)), (0.0, 0.0, 0.0))
        fc = FlightControllerStatus(t, True, "OFFBOARD", landed_state=2)
        pad = DeckPose(t, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        return m.update(MissionInputs(v, fc, pad, True, False, deck_z_ned_m=0.0, landing_mode=mode,
                                      landing_mode_reason="forecast off track" if not mode else "measured",
                                      window_now=window_now, trusted_horizon_s=0.5), t)

    # a window-mode hold that sagged below the committed height is no descent: with the mode gone it holds on
    # (climbs to the lapse height) instead of finishing a "committed" descent (extreme seed 9, 20.9°)
    m = Mission(mc, cfg.safety)
    m.phase, m.phase_since_s = Phase.LAND, 0.0
    m.offboard.expect_offboard()
    d = decide(m, 1.0, 0.7, "window", False)
    assert d.landing_mode == "hold" and not d.landing and not d.committed
    d = decide(m, 1.05, 0.7, "", False)
    assert not d.landing and not d.committed and d.reference_ned_m[2] < -(mc.gear_height_m + 0.7), d

    for height, released in ((1.1, True), (0.5, False)):
        m = Mission(mc, cfg.safety)
        m.phase, m.phase_since_s = Phase.LAND, 0.0
        m.offboard.expect_offboard()
        d = decide(m, 1.0, 1.1, "window", True)
        assert d.landing_mode == "window" and any("committing to the descent" in e for e in d.events), d
        d = decide(m, 1.05, height, "", False)
        assert d.phase == Phase.LAND
        if released:
            assert d.landing_mode != "window" and not d.committed
            assert any("window descent released" in e for e in d.events), d.events
        else:
            assert d.landing and d.committed and not any("released" in e for e in d.events)


def test_a_ready_forecast_keeps_j2_on_however_long_land_lasts_and_only_an_unready_one_falls_back_to_windows():
    """Mode forecast (or window) 40 s into LAND, past j2_window_fallback_after_s: with a ready forecast the landing
    is the paper's (J2 with the ready forecast), not a hold for predicted windows (which kept 13 of 200
    pose-noise paper-harsh landings waiting 37-113 s); without readiness mode forecast falls back to the window
    hold after the fallback time and runs J2 over its trusted horizon before it."""
    from companion.messages import DeckPose

    cfg = _cfg()
    mc = cfg.mission
    assert mc.j2_window_fallback_after_s < 40.0

    def decide(t_in_land, mode, ready):
        m = Mission(mc, cfg.safety)
        m.phase, m.phase_since_s, m.phase_log = Phase.LAND, 0.0, [(0.0, Phase.LAND.value)]  # LAND since t = 0
        m.offboard.expect_offboard()
        t = float(t_in_land)
        v = VehicleState(t, (0.0, 0.0, -(mc.gear_height_m + 1.1)), (0.0, 0.0, 0.0))
        fc = FlightControllerStatus(t, True, "OFFBOARD", landed_state=2)
        pad = DeckPose(t, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        return m.update(MissionInputs(v, fc, pad, True, ready, deck_z_ned_m=0.0, landing_mode=mode,
                                      landing_mode_reason="measured", window_now=False, trusted_horizon_s=1.3), t)

    for mode in ("forecast", "window"):
        d = decide(40.0, mode, True)
        assert d.landing and d.landing_mode == "", (mode, d)          # J2 with the ready forecast
    d = decide(40.0, "forecast", False)
    assert not d.landing and d.landing_mode == "hold", d                 # unready: predicted windows now
    d = decide(10.0, "forecast", False)
    assert d.landing and d.landing_mode == "forecast", d                 # unready: J2 over the trusted horizon first
