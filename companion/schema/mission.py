"""Mission state machine settings (DESIGN.md §5; paper §III intro and "Landing approach")."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MissionConfig:
    """Heights, tolerances and timeouts of climb & search, align, wait (collect deck motion), land, touchdown.

    ``autostart``: start the mission as soon as the preflight audit passes (otherwise wait for the operator's start
    command, SIGUSR2).  Heights named ``*_height_m`` are above the pad (metres, up positive) except ``search_height_m``, which is
    above the point where the mission started.  ``gear_height_m``: the landing gear's depth below the point whose
    position the FC reports (body origin); heights above the deck are of the gear.  ``lapse_hold_height_m``: while the
    forecast is not ready during LAND (up to ``forecast_loss_grace_s``, then abort) the vehicle holds the height it
    had, but at least this much (above the MPC's waiting region h_d).  Speeds in m/s, durations in s.

    ``arm_timeout_s`` / ``engage_timeout_s``: how long ARMING waits for the vehicle to arm and ENGAGING for PX4 to
    enter OFFBOARD; ``action_retry_s``: an unanswered arm / start-offboard / disarm request is repeated this often.
    ``align_height_tolerance_m``: ALIGN counts as settled within this height error of align_height_m.
    ``landing_committed_height_m``: below this gear height above the deck during LAND the descent is committed (the
    camera may lose the tag this close and the forecast may lapse; the landing continues on the last pad pose).
    ``landing_aim_below_deck_m``: the LAND reference lies this far below the gear-contact plane, so the descent ends
    in contact, not in a hover.  ``heave_fit_window_s`` / ``heave_extrapolation_max_s``: the deck's heave (pad NED z)
    is fitted with a parabola over the poses of the last heave_fit_window_s (:mod:`companion.pipeline.heave`) and
    extrapolated at most heave_extrapolation_max_s past the newest pose; in LAND it gives the deck height and, to the
    MPC, the deck's motion over the horizon (0 = off: the last pose's z, a deck held still).
    ``landing_xy_gate_close_ratio``: in LAND the x/y gate (J2 only with a small x/y
    error) closes above this multiple of landing_xy_tolerance_m and re-opens below 1×.
    ``reacquire_resume_tolerance_ratio``: a re-acquired tag resumes WAIT/LAND directly if the vehicle is within this
    multiple of the landing x/y and speed tolerances, else ALIGN first.  ``abort_height_tolerance_m``: ABORT is at
    its safe height within this much of abort_height_m.  ``touchdown_low_thrust_fraction`` /
    ``touchdown_low_thrust_height_m``: thrust below this fraction of the maximum while at most this gear height above
    the deck also confirms contact.  ``touchdown_confirm_max_sink_m_s``: with a fresh deck pose the height criterion
    counts only while the vehicle sinks no faster than this relative to the deck (the heave track's deck velocity;
    contact arrests the descent).  Contact press: in LAND below landing_committed_height_m, once the estimated gear
    height is at most touchdown_height_m, the vertical setpoint becomes ``touchdown_contact_press_m_s`` downward (no
    climb: near the deck the tag is out of view and a stale deck height must not lift a vehicle off a deck that
    moved down under it); contact is then also confirmed once the vehicle has sunk more than
    ``touchdown_blocked_margin_m_s`` slower than that press for ``touchdown_blind_confirm_s`` without a break
    (something holds it up: the deck; in free air the velocity loop reaches the press well within that time).

    SEARCH (and the REACQUIRE fallback) holds a position against the wind with the MPC: it climbs at
    ``search_climb_rate_m_s`` over the search centre (the last known pad position, else the take-off point), then
    flies an expanding square around it at ``search_speed_m_s`` whose leg spacing is the camera's ground footprint at
    search_height_m (from the camera intrinsics) reduced by ``search_leg_overlap_ratio``, out to ``search_radius_m``
    from the centre, then again from the centre.  The pattern starts once within ``search_height_tolerance_m`` of the
    search height; its reference only advances while the vehicle is within ``search_track_tolerance_m`` of it (in a
    gust the reference waits for the vehicle).  ``reacquire_search``: a tag not re-acquired within the safety
    tag_loss_timeout_s is searched for around its predicted position (up to search_timeout_s more) instead of handing
    back at once.  The pad's horizontal velocity is estimated from successive poses (first-order filter,
    ``pad_velocity_tau_s``) and its position extrapolated over at most ``pad_extrapolation_max_s`` while the tag is
    out of view.  ``view_margin_m``: the pad centre counts as in view when it is at least this far inside the camera
    footprint; in LAND, with the x/y gate closed, the vehicle holds at least the height whose footprint keeps the pad
    in view at the current x/y error (between lapse_hold_height_m and align_height_m).  A vehicle leaning into the
    wind looks downwind: in ALIGN, WAIT, REACQUIRE, ABORT and the LAND holds the reference moves (upwind) just
    enough that the pad stays within ``view_keep_ratio`` of the footprint radius from the centre of the view (the
    view direction low-passed with ``view_shift_tau_s``); SEARCH centres the view on its pattern point.
    In LAND the viewing offset tapers linearly to zero between lapse_hold_height_m and landing_committed_height_m
    (the dive ends over the pad centre).  ``landing_tag_loss_grace_s``: in LAND the tag may be out of view this long (the landing continues on the last pad
    pose and the forecast) before REACQUIRE.  The wind envelope: a vehicle whose tilt (low-passed, view_shift_tau_s)
    stays at least ``wind_hold_tilt_max_deg`` (just under PX4's MPC_TILTMAX_AIR) for ``wind_hold_saturated_s`` while
    more than ``wind_hold_drift_m`` off the pad (or the take-off point) cannot hold against the wind: hand back.

    Identifying the airframe (``companion identify``): with ``identify_steps`` the mission, once aligned the first
    time, climbs to ``identify_height_m`` above the deck and flies the step sequence of
    :mod:`companion.pipeline.step_sequence` in phase IDENTIFY: after ``identify_lead_in_s`` at zero, per axis a step
    and its opposite (x and y at ``identify_horizontal_m_s``, z at ``identify_vertical_m_s``, heading at
    ``identify_yaw_rate_rad_s``), each held ``identify_hold_s`` and followed by as long at zero.  Guards: no
    descending step below ``identify_min_height_m`` above the deck, no horizontal step further out once
    ``identify_max_excursion_m`` from where the steps started (keep it inside the safety box).  Then it re-aligns
    and lands as usual; ``companion identify --input RUN_DIR`` fits the IDENTIFY segment of the record.

    Landing modes (the forecast's measured quality, ``forecast.landing_fallback``; docs/landing-modes.md):
    ``window_hold_height_m`` / ``window_commit_max_height_m``: in window mode LAND hovers this gear height above
    the deck (J2 off) and commits to the descent when the forecast predicts a window at the touchdown time, only
    from at most the commit height (the descent from there takes about forecast.touchdown_horizon_s, within
    forecast.window_halfwidth_s).  ``tilt_agnostic_max_deck_tilt_deg`` / ``tilt_agnostic_window_s``: the
    tilt-agnostic landing (J2 off) happens only while the deck's measured tilt stayed at most this over the last
    this many seconds (its envelope; outside it the mission keeps waiting and times out with the reason).
    ``landing_mode_abort_after_s``: the mode ``abort`` ends the landing (ABORT: climb to abort_height_m, then
    hand back, with the mode's reason) once WAIT has lasted this long.  ``j2_window_fallback_after_s``: in mode
    ``forecast`` without readiness LAND gives J2 this long to find its window, then holds at window_hold_height_m and
    commits through predicted windows (J2 off) — a ready forecast keeps J2 on (the paper's landing) in any mode.
    """

    autostart: bool = False
    control_rate_hz: float = 20.0
    offboard_prestream_s: float = 1.2
    search_height_m: float = 8.0
    search_climb_rate_m_s: float = 1.0
    search_timeout_s: float = 60.0
    align_height_m: float = 3.0
    align_tolerance_m: float = 0.5
    align_speed_tolerance_m_s: float = 0.5
    align_settle_s: float = 1.0
    align_timeout_s: float = 60.0
    forecast_timeout_s: float = 240.0
    landing_xy_tolerance_m: float = 0.5
    landing_speed_tolerance_m_s: float = 0.5
    landing_window_timeout_s: float = 90.0
    forecast_loss_grace_s: float = 8.0
    lapse_hold_height_m: float = 1.5
    touchdown_height_m: float = 0.12
    touchdown_confirm_s: float = 0.5
    touchdown_press_m_s: float = 0.5
    gear_height_m: float = 0.15
    disarm_after_touchdown: bool = True
    max_attempts: int = 4
    abort_height_m: float = 5.0
    abort_climb_rate_m_s: float = 1.0
    deck_pose_max_age_s: float = 0.4
    reference_filter_tau_s: float = 0.5
    arm_timeout_s: float = 10.0
    engage_timeout_s: float = 5.0
    action_retry_s: float = 1.0
    align_height_tolerance_m: float = 0.5
    landing_committed_height_m: float = 0.8
    landing_aim_below_deck_m: float = 0.1
    heave_fit_window_s: float = 1.5
    heave_extrapolation_max_s: float = 1.5
    landing_xy_gate_close_ratio: float = 1.6
    reacquire_resume_tolerance_ratio: float = 2.0
    abort_height_tolerance_m: float = 0.3
    touchdown_low_thrust_fraction: float = 0.1
    touchdown_low_thrust_height_m: float = 0.24
    touchdown_confirm_max_sink_m_s: float = 0.2
    touchdown_blind_confirm_s: float = 1.0
    touchdown_contact_press_m_s: float = 0.45
    touchdown_blocked_margin_m_s: float = 0.2
    search_speed_m_s: float = 1.5
    search_leg_overlap_ratio: float = 0.3
    search_radius_m: float = 10.0
    search_height_tolerance_m: float = 1.0
    search_track_tolerance_m: float = 2.0
    reacquire_search: bool = True
    pad_velocity_tau_s: float = 2.0
    pad_extrapolation_max_s: float = 5.0
    view_margin_m: float = 0.2
    view_keep_ratio: float = 0.7
    view_shift_tau_s: float = 2.0
    landing_tag_loss_grace_s: float = 2.0
    wind_hold_tilt_max_deg: float = 40.0
    wind_hold_saturated_s: float = 4.0
    wind_hold_drift_m: float = 4.0
    identify_steps: bool = False
    identify_height_m: float = 8.0
    identify_min_height_m: float = 4.0
    identify_max_excursion_m: float = 8.0
    identify_horizontal_m_s: float = 1.0
    identify_vertical_m_s: float = 0.5
    identify_yaw_rate_rad_s: float = 0.5
    identify_hold_s: float = 5.0
    identify_lead_in_s: float = 3.0
    window_hold_height_m: float = 1.0
    window_commit_max_height_m: float = 1.2
    tilt_agnostic_max_deck_tilt_deg: float = 8.0
    tilt_agnostic_window_s: float = 20.0
    landing_mode_abort_after_s: float = 30.0
    j2_window_fallback_after_s: float = 30.0

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        positive = (
            "control_rate_hz", "offboard_prestream_s", "search_height_m", "search_climb_rate_m_s", "search_timeout_s",
            "align_height_m", "align_tolerance_m", "align_speed_tolerance_m_s", "align_timeout_s",
            "forecast_timeout_s", "landing_xy_tolerance_m", "landing_speed_tolerance_m_s",
            "landing_window_timeout_s", "touchdown_height_m", "abort_height_m", "abort_climb_rate_m_s",
            "deck_pose_max_age_s", "arm_timeout_s", "engage_timeout_s", "action_retry_s", "align_height_tolerance_m",
            "landing_committed_height_m", "abort_height_tolerance_m", "search_speed_m_s", "search_radius_m",
            "search_height_tolerance_m", "search_track_tolerance_m", "pad_velocity_tau_s",
            "identify_height_m", "identify_min_height_m", "identify_max_excursion_m", "identify_horizontal_m_s",
            "identify_vertical_m_s", "identify_yaw_rate_rad_s", "identify_hold_s",
            "window_hold_height_m", "window_commit_max_height_m", "tilt_agnostic_window_s",
            "touchdown_contact_press_m_s",
        )
        for key in positive:
            if getattr(self, key) <= 0:
                problems.append((key, "must be > 0"))
        for key in ("align_settle_s", "forecast_loss_grace_s", "touchdown_confirm_s", "touchdown_press_m_s",
                    "gear_height_m", "reference_filter_tau_s", "landing_aim_below_deck_m",
                    "touchdown_low_thrust_fraction", "touchdown_low_thrust_height_m", "pad_extrapolation_max_s",
                    "touchdown_confirm_max_sink_m_s", "touchdown_blind_confirm_s", "touchdown_blocked_margin_m_s",
                    "view_shift_tau_s", "landing_tag_loss_grace_s", "heave_fit_window_s", "heave_extrapolation_max_s",
                    "wind_hold_saturated_s", "wind_hold_drift_m",
                    "view_margin_m", "landing_mode_abort_after_s",
                    "j2_window_fallback_after_s"):
            if getattr(self, key) < 0:
                problems.append((key, "must be >= 0"))
        if self.touchdown_blocked_margin_m_s >= self.touchdown_contact_press_m_s:
            problems.append(("touchdown_blocked_margin_m_s",
                             f"must be < touchdown_contact_press_m_s ({self.touchdown_contact_press_m_s})"))
        if self.landing_xy_gate_close_ratio < 1.0:
            problems.append(("landing_xy_gate_close_ratio", "must be >= 1 (the gate re-opens below 1x the tolerance)"))
        if self.reacquire_resume_tolerance_ratio <= 0:
            problems.append(("reacquire_resume_tolerance_ratio", "must be > 0"))
        if self.window_commit_max_height_m < self.window_hold_height_m:
            problems.append(("window_commit_max_height_m",
                             f"must be >= window_hold_height_m ({self.window_hold_height_m}): commits start from the hold"))
        if not 0 < self.tilt_agnostic_max_deck_tilt_deg < 90:
            problems.append(("tilt_agnostic_max_deck_tilt_deg", "must be in (0, 90)"))
        if not 0 < self.wind_hold_tilt_max_deg < 90:
            problems.append(("wind_hold_tilt_max_deg", "must be in (0, 90)"))
        if not 0 <= self.view_keep_ratio <= 1:
            problems.append(("view_keep_ratio", "must be in [0, 1]"))
        if not 0 <= self.search_leg_overlap_ratio < 1:
            problems.append(("search_leg_overlap_ratio", "must be in [0, 1)"))
        if self.max_attempts < 1:
            problems.append(("max_attempts", "must be >= 1"))
        if self.offboard_prestream_s < 1.0 and self.offboard_prestream_s > 0:
            problems.append(("offboard_prestream_s", "PX4 needs setpoints for about 1 s before OFFBOARD: must be >= 1.0"))
        if not 0 < self.lapse_hold_height_m <= self.align_height_m:
            problems.append(("lapse_hold_height_m", f"must be in (0, align_height_m = {self.align_height_m}]"))
        if self.identify_min_height_m + 2.0 * self.identify_vertical_m_s * self.identify_hold_s > self.identify_height_m \
                and self.identify_steps:
            problems.append(("identify_height_m", "must leave room for the descending step: at least "
                             "identify_min_height_m + identify_vertical_m_s * identify_hold_s (twice, for margin)"))
        for key, limit in (("identify_horizontal_m_s", 2.0), ("identify_vertical_m_s", 1.0),
                           ("identify_yaw_rate_rad_s", 1.0)):
            if getattr(self, key) > limit:
                problems.append((key, f"identification steps are limited to {limit:g} (the step sequence's limit)"))
        if self.identify_lead_in_s < 0:
            problems.append(("identify_lead_in_s", "must be >= 0"))
        if self.abort_height_m < self.align_height_m:
            problems.append(("abort_height_m", f"must be >= align_height_m ({self.align_height_m})"))
        return problems
