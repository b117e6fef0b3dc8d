"""The landing mission: a finite-state automaton (paper §III intro and "Landing approach"; DESIGN.md §5).

    IDLE ──start──▶ ARMING ──armed──▶ PRESTREAM (zero velocity ≥ 1 s) ──start_offboard──▶ ENGAGING ──OFFBOARD──▶
    SEARCH (climb over the take-off point holding it against the wind, then an expanding square sized by the camera
    footprint, until the tag is seen) ──▶ ALIGN (hover align_height_m above the pad) ──settled──▶
    WAIT (collect deck motion until the forecast is ready) ──ready & x/y settled──▶ LAND (J2 on: the MPC holds
    in the waiting region and descends through a near-zero-tilt window) ──contact──▶ TOUCHDOWN (press, disarm)
    ──disarmed──▶ DONE

    LAND ──no window in time / forecast lost──▶ ABORT (climb to abort_height_m above the pad) ──▶ ALIGN (retry)
                                                                               or HANDBACK when out of attempts
    ALIGN/WAIT/LAND/ABORT ──tag lost──▶ REACQUIRE (hold the predicted pad x/y, climb) ──tag seen──▶ the same phase (ALIGN if far off);
                                  ──timeout──▶ SEARCH around the predicted pad position (or HANDBACK)
    any engaged phase ──pilot/PX4 leaves OFFBOARD──▶ STAND_DOWN (no setpoints, latched until a new command)
    battery critical, box breach, wind beyond the airframe's envelope (at the tilt limit and still blown off),
    search/align/forecast timeouts ──▶ HANDBACK (offboard stop into Hold) ──▶ HANDED_BACK

The camera looks along the body axis, so a vehicle leaning into the wind looks downwind of the point below it.
Holds over the pad are moved (upwind) just enough that the pad stays in view (the boresight's ground offset from
the attitude, low-passed, against the footprint from the camera intrinsics); the LAND reference slides back to the
pad centre below lapse_hold_height_m so the descent ends centred.

Pure and synchronous: :meth:`Mission.update` takes what the core knows at ``t_s`` and returns a
:class:`MissionDecision` — either an MPC reference (pad position, heading, deck height, whether J2 is on), a direct
velocity command (climb, hold, press), or no setpoint at all — plus actions for the autopilot adapter
(``arm``, ``start_offboard``, ``disarm``, ``hand_back``) and event strings for the flight record.

Every phase change is a :class:`Reason` with one row in :data:`TRANSITIONS`; each phase has one handler method
(:attr:`Mission._handlers`) that returns the tick's decision or a transition, after which the new phase's handler
runs in the same tick.

Contact press: in LAND below landing_committed_height_m, once the estimated gear height above the deck is at most
touchdown_height_m, the vertical setpoint is touchdown_contact_press_m_s downward until touchdown (x/y and yaw stay
the MPC's).  Near the deck the tag is out of the camera's view and the deck height is extrapolated; a deck that
moved down with the vehicle on it then reads as "vehicle below the deck", and the MPC would climb off it.
Touchdown (deck contact) is confirmed from any of: with a fresh deck pose, height above the deck ≤
touchdown_height_m for touchdown_confirm_s while sinking at most touchdown_confirm_max_sink_m_s relative to the
deck; while pressing (the tag mostly out of view), sinking more than touchdown_blocked_margin_m_s slower than the
press for touchdown_blind_confirm_s (held up by the deck, whatever the deck's own motion); PX4 ``landed_state`` = 1 (on
ground); thrust fraction low while near the deck.

Frames: NED metres; heights above the deck are of the landing gear: ``z_pad − gear_height_m − z`` (up positive);
the deck height handed to MPC-NE (``deck_z_ned_m``, for z̃) is that gear-contact plane.  Seconds; radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from companion.messages import DeckPose, FlightControllerStatus, VehicleState
from companion.safety import OffboardWatch, battery_level, box_excess_m
from companion.schema.mission import MissionConfig
from companion.schema.safety import SafetyConfig


class Phase(str, Enum):
    IDLE = "IDLE"
    ARMING = "ARMING"
    PRESTREAM = "PRESTREAM"
    ENGAGING = "ENGAGING"
    SEARCH = "SEARCH"
    ALIGN = "ALIGN"
    WAIT = "WAIT"
    LAND = "LAND"
    TOUCHDOWN = "TOUCHDOWN"
    DONE = "DONE"
    ABORT = "ABORT"
    REACQUIRE = "REACQUIRE"
    HANDBACK = "HANDBACK"
    HANDED_BACK = "HANDED_BACK"
    STAND_DOWN = "STAND_DOWN"
    FAILED = "FAILED"
    IDENTIFY = "IDENTIFY"


PHASE_CODES = {p.value: i for i, p in enumerate(Phase)}
#: Phases in which we stream setpoints while PX4 is (or is about to be) in OFFBOARD.
ENGAGED = frozenset({Phase.SEARCH, Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.TOUCHDOWN, Phase.ABORT,
                     Phase.REACQUIRE, Phase.IDENTIFY})
TERMINAL = frozenset({Phase.DONE, Phase.HANDED_BACK, Phase.FAILED})
#: Phases that watch the tag: losing it for longer than deck_pose_max_age_s enters REACQUIRE.
TAG_WATCHED = frozenset({Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.ABORT})
_FLYING = ENGAGED - {Phase.TOUCHDOWN}

#: MAVLink MAV_LANDED_STATE values (EXTENDED_SYS_STATE.landed_state).
LANDED_STATE_ON_GROUND = 1
LANDED_STATE_IN_AIR = 2


class Reason(str, Enum):
    """Why the mission changes phase.  Each reason has exactly one row in :data:`TRANSITIONS`."""

    START = "start"
    AUTOSTART = "autostart"
    OPERATOR_ABORT_CLIMB = "operator_abort_climb"
    OPERATOR_ABORT = "operator_abort"
    OFFBOARD_LEFT = "offboard_left"
    DEADMAN = "deadman"
    BATTERY_CRITICAL = "battery_critical"
    BATTERY_RESERVE = "battery_reserve"
    BOX_BREACH = "box_breach"
    WIND_ENVELOPE = "wind_envelope"
    ARMED = "armed"
    DISARMED_IN_AIR = "disarmed_in_air"
    ARM_TIMEOUT = "arm_timeout"
    PRESTREAMED = "prestreamed"
    OFFBOARD_ENGAGED = "offboard_engaged"
    ENGAGE_TIMEOUT = "engage_timeout"
    TAG_FOUND = "tag_found"
    SEARCH_TIMEOUT = "search_timeout"
    TAG_LOST = "tag_lost"
    REACQUIRED_ALIGN = "reacquired_align"
    REACQUIRED_WAIT = "reacquired_wait"
    REACQUIRED_LAND = "reacquired_land"
    REACQUIRED_ABORT = "reacquired_abort"
    TAG_LOSS_TIMEOUT = "tag_loss_timeout"
    REACQUIRE_SEARCH = "reacquire_search"
    ALIGNED = "aligned"
    IDENTIFY_START = "identify_start"
    IDENTIFIED = "identified"
    ALIGN_TIMEOUT = "align_timeout"
    FORECAST_READY = "forecast_ready"
    LANDING_FORECAST = "landing_forecast"
    LANDING_WINDOW = "landing_window"
    LANDING_TILT_AGNOSTIC = "landing_tilt_agnostic"
    LANDING_MODE_ABORT = "landing_mode_abort"
    LANDING_MODE_HANDBACK = "landing_mode_handback"
    FORECAST_TIMEOUT = "forecast_timeout"
    TOUCHED_DOWN = "touched_down"
    FORECAST_LOST = "forecast_lost"
    NO_WINDOW = "no_window"
    RETRY = "retry"
    OUT_OF_ATTEMPTS = "out_of_attempts"
    DISARMED_ON_DECK = "disarmed_on_deck"
    HANDED_BACK = "handed_back"


@dataclass(frozen=True)
class Transition:
    """One row of the transition table: the phases it may leave, the phase it enters, the event text (a
    ``str.format`` template filled from the transition's details)."""

    sources: frozenset[Phase]
    target: Phase
    text: str


def _row(sources, target: Phase, text: str) -> Transition:
    return Transition(frozenset(sources), target, text)


#: Every phase change of the mission.  A phase handler returns a :class:`Reason` (or :func:`go` with details for the
#: text); :meth:`Mission._enter` checks the row and enters its target, whose handler then runs in the same tick.
TRANSITIONS: dict[Reason, Transition] = {
    # operator, pilot, watchdogs
    Reason.START: _row({Phase.IDLE, Phase.STAND_DOWN, Phase.HANDED_BACK, Phase.FAILED}, Phase.ARMING, "start command"),
    Reason.AUTOSTART: _row({Phase.IDLE}, Phase.ARMING, "autostart"),
    Reason.OPERATOR_ABORT_CLIMB: _row({Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.REACQUIRE, Phase.IDENTIFY}, Phase.ABORT,
                                      "operator abort: climbing to the safe height, then hand back"),
    Reason.OPERATOR_ABORT: _row(_FLYING, Phase.HANDBACK, "operator abort"),
    Reason.OFFBOARD_LEFT: _row(ENGAGED | {Phase.ENGAGING}, Phase.STAND_DOWN,
                               "OFFBOARD left by pilot/PX4 ({mode}); standing down"),
    Reason.DEADMAN: _row(set(Phase) - TERMINAL - {Phase.STAND_DOWN, Phase.IDLE}, Phase.STAND_DOWN,
                         "deadman acted (control loop stalled)"),
    Reason.BATTERY_CRITICAL: _row(_FLYING, Phase.HANDBACK, "battery critical ({fraction:.0%})"),
    Reason.BATTERY_RESERVE: _row(_FLYING - {Phase.LAND}, Phase.HANDBACK,
                                 "battery below reserve ({fraction:.0%}): no new attempt"),
    Reason.BOX_BREACH: _row(_FLYING, Phase.HANDBACK, "left the box around the deck"),
    Reason.WIND_ENVELOPE: _row(_FLYING - {Phase.LAND}, Phase.HANDBACK,
                               "wind beyond the vehicle's envelope: tilted {tilt_deg:.0f} deg for {held_s:.0f} s and "
                               "{drift_m:.1f} m off the hold point"),
    # engaging
    Reason.ARMED: _row({Phase.ARMING}, Phase.PRESTREAM, "armed"),
    Reason.DISARMED_IN_AIR: _row({Phase.ARMING}, Phase.FAILED, "in air but disarmed"),
    Reason.ARM_TIMEOUT: _row({Phase.ARMING}, Phase.FAILED, "vehicle did not arm"),
    Reason.PRESTREAMED: _row({Phase.PRESTREAM}, Phase.ENGAGING, "{prestream_s:g} s of setpoints streamed"),
    Reason.OFFBOARD_ENGAGED: _row({Phase.ENGAGING}, Phase.SEARCH, "OFFBOARD engaged"),
    Reason.ENGAGE_TIMEOUT: _row({Phase.ENGAGING}, Phase.FAILED, "PX4 did not enter OFFBOARD (mode {mode})"),
    # finding and keeping the pad
    Reason.TAG_FOUND: _row({Phase.SEARCH}, Phase.ALIGN, "tag found"),
    Reason.SEARCH_TIMEOUT: _row({Phase.SEARCH}, Phase.HANDBACK, "search timed out: no tag"),
    Reason.TAG_LOST: _row(TAG_WATCHED, Phase.REACQUIRE, "tag lost"),
    Reason.REACQUIRED_ALIGN: _row({Phase.REACQUIRE}, Phase.ALIGN, "tag re-acquired; resuming ALIGN"),
    Reason.REACQUIRED_WAIT: _row({Phase.REACQUIRE}, Phase.WAIT, "tag re-acquired; resuming WAIT"),
    Reason.REACQUIRED_LAND: _row({Phase.REACQUIRE}, Phase.LAND, "tag re-acquired; resuming LAND"),
    Reason.REACQUIRED_ABORT: _row({Phase.REACQUIRE}, Phase.ABORT, "tag re-acquired; resuming ABORT"),
    Reason.TAG_LOSS_TIMEOUT: _row({Phase.REACQUIRE}, Phase.HANDBACK, "tag not re-acquired within {timeout_s:g} s"),
    Reason.REACQUIRE_SEARCH: _row({Phase.REACQUIRE}, Phase.SEARCH, "tag not re-acquired within {timeout_s:g} s: "
                                                                   "searching around its predicted position"),
    # landing
    Reason.ALIGNED: _row({Phase.ALIGN}, Phase.WAIT, "hovering {height_m:g} m above the pad"),
    Reason.ALIGN_TIMEOUT: _row({Phase.ALIGN}, Phase.HANDBACK, "could not align above the pad in time"),
    Reason.IDENTIFY_START: _row({Phase.ALIGN}, Phase.IDENTIFY, "aligned; flying the identification steps "
                                                              "({duration_s:.0f} s) {height_m:g} m above the deck"),
    Reason.IDENTIFIED: _row({Phase.IDENTIFY}, Phase.ALIGN, "identification steps flown; re-aligning to land"),
    Reason.FORECAST_READY: _row({Phase.WAIT}, Phase.LAND, "forecast ready; attempt {attempt}: J2 on"),
    Reason.LANDING_FORECAST: _row({Phase.WAIT}, Phase.LAND, "landing mode forecast ({why}); attempt {attempt}: J2 on "
                                                            "over the trusted horizon"),
    Reason.LANDING_WINDOW: _row({Phase.WAIT}, Phase.LAND, "landing mode window ({why}); attempt {attempt}: holding at "
                                                          "the wait height until a predicted window opens"),
    Reason.LANDING_TILT_AGNOSTIC: _row({Phase.WAIT}, Phase.LAND, "landing mode tilt_agnostic ({why}); attempt {attempt}: "
                                                                 "J2 off, deck tilt at most {tilt_deg:.1f} deg over the "
                                                                 "last {window_s:g} s"),
    Reason.LANDING_MODE_ABORT: _row({Phase.WAIT, Phase.LAND}, Phase.ABORT,
                                    "landing mode abort: no landing on this sea ({why}); climbing to the safe height"),
    Reason.LANDING_MODE_HANDBACK: _row({Phase.ABORT}, Phase.HANDBACK, "at safe height; handing back: landing mode "
                                                                      "abort ({why})"),
    Reason.FORECAST_TIMEOUT: _row({Phase.WAIT}, Phase.HANDBACK, "forecast not ready in time ({why})"),
    Reason.TOUCHED_DOWN: _row({Phase.LAND}, Phase.TOUCHDOWN, "touchdown ({how}): height {height_m:.3f} m, "
                                                             "sink {sink_m_s:.2f} m/s, offset {offset_m:.2f} m"),
    Reason.FORECAST_LOST: _row({Phase.LAND}, Phase.ABORT, "forecast lost confidence ({why})"),
    Reason.NO_WINDOW: _row({Phase.LAND}, Phase.ABORT, "no landing window within {timeout_s:g} s"),
    Reason.RETRY: _row({Phase.ABORT}, Phase.ALIGN, "at safe height; retry, attempt {attempt}"),
    Reason.OUT_OF_ATTEMPTS: _row({Phase.ABORT}, Phase.HANDBACK, "no landing after {attempt} attempt(s)"),
    Reason.DISARMED_ON_DECK: _row({Phase.TOUCHDOWN}, Phase.DONE, "disarmed on the deck"),
    Reason.HANDED_BACK: _row({Phase.HANDBACK}, Phase.HANDED_BACK, "offboard stopped into Hold; pilot has the vehicle"),
}

_RESUME = {Phase.ALIGN: Reason.REACQUIRED_ALIGN, Phase.WAIT: Reason.REACQUIRED_WAIT, Phase.LAND: Reason.REACQUIRED_LAND,
           Phase.ABORT: Reason.REACQUIRED_ABORT}


@dataclass(frozen=True)
class CameraView:
    """What the mission knows of the camera: ``half_tan``, tan of the narrower half field of view (the pad centre
    is in view within ``h · half_tan`` of the boresight's ground point at depth h), and ``boresight_body``, the
    optical axis as a unit vector in the body FRD frame."""

    half_tan: float = 0.28
    boresight_body: tuple[float, float, float] = (0.0, 0.0, 1.0)


def camera_view(camera) -> CameraView:
    """The :class:`CameraView` of a ``companion.schema.camera.CameraConfig``: intrinsics from the calibration file
    when there is one, else the default (fx = fy = width_px); boresight from the extrinsic rotation."""
    from companion.adapters.calibration import default_calibration, load_calibration
    from companion.pipeline.geometry import rpy_to_matrix

    cal = load_calibration(camera.calibration_file) if camera.calibration_file else \
        default_calibration(camera.width_px, camera.height_px)
    if cal.width_px and (cal.width_px, cal.height_px) != (camera.width_px, camera.height_px):
        cal = cal.scaled_to(camera.width_px, camera.height_px)
    k = cal.K
    w, h = camera.width_px, camera.height_px
    half_tan = float(min(min(k[0, 2], w - k[0, 2]) / k[0, 0], min(k[1, 2], h - k[1, 2]) / k[1, 1]))
    r, p, y = (math.radians(float(a)) for a in camera.extrinsic_rpy_deg)
    axis = rpy_to_matrix(r, p, y)[:, 2]
    return CameraView(half_tan, (float(axis[0]), float(axis[1]), float(axis[2])))


def expanding_square_xy(s_m: float, spacing_m: float, radius_m: float) -> tuple[float, float]:
    """The point at arc length ``s_m`` along an expanding square around the origin (legs north, east, south, west
    of lengths 1, 1, 2, 2, 3, 3, … × ``spacing_m``: adjacent parallel legs ``spacing_m`` apart), restarting from
    the origin once a leg would end beyond ``radius_m`` (Chebyshev distance).  NED x/y offsets in metres."""
    dirs = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))
    legs = []
    x = y = 0.0
    k = 0
    while True:
        n = spacing_m * (k // 2 + 1)
        dx, dy = dirs[k % 4]
        if k > 0 and max(abs(x + dx * n), abs(y + dy * n)) > radius_m:
            break
        legs.append((x, y, dx, dy, n))
        x, y = x + dx * n, y + dy * n
        k += 1
    total = sum(leg[4] for leg in legs)
    s = s_m % total if total > 0 else 0.0
    for x0, y0, dx, dy, n in legs:
        if s <= n:
            return x0 + dx * s, y0 + dy * s
        s -= n
    return x, y


@dataclass(frozen=True)
class Go:
    """A transition asked for by a phase handler, with the details its event text needs."""

    reason: Reason
    details: dict = field(default_factory=dict)


def go(reason: Reason, /, **details) -> Go:
    return Go(reason, details)


@dataclass(frozen=True)
class MissionInputs:
    """What the mission knows at ``t_s``.

    ``pad``: the newest deck pose, ``pad_fresh``: whether it is at most deck_pose_max_age_s old.  ``command``:
    an operator command this tick (``start`` or ``abort``) or None.  ``deadman_tripped``: our deadman acted.
    ``audit_ok``: the preflight parameter audit passed (or policy ``warn``).

    The forecast's measured quality (:mod:`companion.pipeline.forecast_quality`, with the core's hysteresis):
    ``landing_mode`` — ``forecast`` / ``window`` / ``tilt_agnostic`` / ``abort``, or "" when the forecaster does
    not measure it (then ``forecast_ready`` alone decides, as before) — with ``landing_mode_reason``;
    ``window_now``: the forecast predicts a landing window at the touchdown time (tilt bound below the window
    threshold); ``trusted_horizon_s``: how far ahead its measured nRMSE is acceptable.
    ``deck_vz_ned_m_s``: the deck's vertical velocity (NED, m/s, down positive) from the heave track of recent
    pad poses, or None.
    """

    vehicle: VehicleState | None
    fc: FlightControllerStatus | None
    pad: DeckPose | None
    pad_fresh: bool
    forecast_ready: bool
    command: str | None = None
    deadman_tripped: bool = False
    audit_ok: bool = True
    deck_z_ned_m: float | None = None
    landing_mode: str = ""
    landing_mode_reason: str = ""
    window_now: bool = False
    trusted_horizon_s: float = 0.0
    deck_vz_ned_m_s: float | None = None


@dataclass(frozen=True)
class MissionDecision:
    """What to do this tick.

    ``mode``: ``mpc`` (solve MPC-NE toward ``reference_ned_m``/``heading_rad`` with J2 iff ``landing``),
    ``velocity`` (send ``velocity_ned_m_s``/``yaw_rate_rad_s`` directly), or ``none`` (send nothing).

    ``landing_mode`` (with ``landing``) tells the core how to land this tick: "" — J2 with the ready forecast
    (as before); ``forecast`` — J2 with the forecast over its trusted horizon (mode forecast); ``window`` — the
    committed descent through a predicted window and ``tilt_agnostic`` — a plain descent, both with J2 off (its
    tilt weight zero); ``committed`` — a descent below landing_committed_height_m finished without a usable
    forecast (J2's tilt weight off).  ``hold`` (with ``landing`` false, for the record): hovering at the
    window-mode hold height, waiting for a window.

    ``vertical_velocity_m_s`` (mode ``mpc``): when set, the setpoint's NED vz is this instead of the MPC's
    (the contact press); x/y and yaw stay the MPC's.

    ``committed`` (with ``landing``): the descent below landing_committed_height_m that is finished whatever;
    MPC-NE holds its landing gate open (:class:`companion.pipeline.mpc.types.MpcReference`), so that an x/y
    error there lands off-centre rather than climbing back to the waiting region.
    """

    phase: Phase
    mode: str = "none"
    reference_ned_m: tuple[float, float, float] | None = None
    heading_rad: float = 0.0
    deck_z_ned_m: float | None = None
    landing: bool = False
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0
    actions: tuple[str, ...] = ()
    events: tuple[str, ...] = ()
    height_above_deck_m: float = float("nan")
    attempt: int = 0
    landing_mode: str = ""
    vertical_velocity_m_s: float | None = None
    committed: bool = False


@dataclass
class _Touchdown:
    t_s: float
    reason: str
    height_above_deck_m: float
    sink_m_s: float
    offset_m: float


@dataclass
class _Tick:
    """One update's inputs and derived geometry, and the events/actions it accumulates.

    ``pad``: the last fresh pad pose (kept while the tag is out of view); ``deck_z``: NED z the body origin has at
    gear contact (pad z − gear_height_m), ``height``: gear height above the deck (m, up positive; NaN without a pad).
    """

    inp: MissionInputs
    t_s: float
    pad: DeckPose | None
    deck_z: float | None
    height: float
    events: list[str] = field(default_factory=list)
    actions: list[str] = field(default_factory=list)

    @property
    def v(self) -> VehicleState:
        return self.inp.vehicle

    @property
    def fc(self) -> FlightControllerStatus:
        return self.inp.fc

    @property
    def pos(self) -> tuple[float, float, float]:
        return self.inp.vehicle.position_ned_m


@dataclass
class _EngageLatch:
    """Set once per engagement: the start point (SEARCH climbs from it), the heading held, the last action time."""

    started: bool = False
    start_z_m: float | None = None
    start_xy_m: tuple[float, float] | None = None
    heading_rad: float = 0.0
    last_action_s: float = -1e9


@dataclass
class _TagLatch:
    """Tag-loss bookkeeping that survives phase changes: since when the tag is out of view (the REACQUIRE timeout
    runs from the first loss), the phase to resume, and the vehicle x/y when it was lost."""

    lost_since_s: float | None = None
    resume_phase: Phase = Phase.ALIGN
    hold_xy: tuple[float, float] | None = None


@dataclass
class _PadTrack:
    """The pad's horizontal velocity (NED m/s, first-order filter over successive fresh poses), to predict where
    it is while the tag is out of view."""

    t_s: float | None = None
    xy_m: tuple[float, float] = (0.0, 0.0)
    velocity_xy_m_s: tuple[float, float] = (0.0, 0.0)


@dataclass
class _PhaseLatch:
    """Timers and gates of the current phase; a fresh one on every phase change."""

    settled_since_s: float | None = None        # ALIGN: within tolerance since
    low_since_s: float | None = None            # LAND: at touchdown height since
    contact_since_s: float | None = None        # LAND: pressing onto the deck since (estimated gear contact)
    blocked_since_s: float | None = None        # LAND: pressing, and sinking slower than the press since
    not_ready_since_s: float | None = None      # LAND: forecast not ready since
    lapse_hold_height_m: float | None = None    # LAND: height held while the forecast lapses
    xy_gate_open: bool = True                   # LAND: x/y error small enough for J2
    committed_j2: bool | None = None            # LAND: J2 when the descent was committed (None: not committed)
    window_committed: bool = False              # LAND (window mode): descending through a predicted window
    window_holding: bool = False                # LAND (window mode): the last decision was the hold, not a descent
    dive_how: str | None = None                 # LAND: how the descent below the committed height began
    reacquire_z_m: float | None = None          # REACQUIRE: height where the climb started
    recentre_height_m: float | None = None      # LAND: height held while the x/y gate is closed
    search_centre_xy_m: tuple[float, float] | None = None  # SEARCH: centre of the pattern
    search_entry_z_m: float | None = None       # SEARCH: NED z where the climb started
    search_s_m: float = 0.0                     # SEARCH: arc length flown along the pattern
    search_prev_t_s: float | None = None        # SEARCH: previous tick on the pattern
    steps_since_s: float | None = None          # IDENTIFY: the step sequence started (None: still climbing)
    steps_start_xy_m: tuple[float, float] | None = None  # IDENTIFY: vehicle x/y where the steps started


@dataclass
class Mission:
    """The state machine.  One instance per run; :meth:`update` once per control tick."""

    cfg: MissionConfig
    safety: SafetyConfig
    autostart: bool = False
    arm_allowed: bool = True
    camera: CameraView = field(default_factory=CameraView)
    phase: Phase = Phase.IDLE
    phase_since_s: float = 0.0
    attempt: int = 1
    offboard: OffboardWatch = field(default_factory=OffboardWatch)
    touchdown: _Touchdown | None = None
    phase_log: list[tuple[float, str]] = field(default_factory=list)
    _last_pad: DeckPose | None = None
    _engage: _EngageLatch = field(default_factory=_EngageLatch)
    _tag: _TagLatch = field(default_factory=_TagLatch)
    _pad_track: _PadTrack = field(default_factory=_PadTrack)
    _view_shift: tuple[float, float] | None = None   # low-passed boresight ground offset per metre of depth (NED x/y)
    _view_shift_t_s: float | None = None
    _tilt_lp_rad: float | None = None                # low-passed vehicle tilt (view_shift_tau_s)
    _saturated_since_s: float | None = None          # tilt at least wind_hold_tilt_max_deg since
    _deck_tilts: deque = field(default_factory=deque)  # (t_s, deck tilt rad) of fresh poses, tilt_agnostic_window_s
    _mode_abort_why: str | None = None               # the landing mode "abort" ended the landing (its reason)
    _latch: _PhaseLatch = field(default_factory=_PhaseLatch)
    _identified: bool = False                        # the identification steps were flown in this run

    # ------------------------------------------------------------------ the tick
    def update(self, inp: MissionInputs, t_s: float) -> MissionDecision:
        if not self.phase_log:
            self.phase_log.append((t_s, self.phase.value))
            self.phase_since_s = t_s
        if inp.pad is not None and inp.pad_fresh:
            self._track_pad(inp.pad)
            self._track_deck_tilt(inp.pad)
            self._last_pad = inp.pad
        if inp.vehicle is not None:
            self._track_view(inp.vehicle, t_s)
        c = self._tick(inp, t_s)

        self._commands(c)
        if self.phase in (Phase.IDLE, Phase.STAND_DOWN) or self.phase in TERMINAL:
            return self._decide(c)
        if c.v is None or c.fc is None:
            # Without vehicle state nothing may be commanded; the deadman / PX4 failsafe covers us.
            if self.phase in ENGAGED:
                c.events.append("no vehicle state: holding (zero velocity)")
                return self._decide(c, "velocity")
            return self._decide(c)
        self._guards(c)
        if self.phase in TAG_WATCHED:
            reason = self._watch_tag(c)
            if reason is not None:
                self._enter(go(reason), c)
        return self._run(c)

    def _tick(self, inp: MissionInputs, t_s: float) -> _Tick:
        pad = self._last_pad
        pad_z = inp.deck_z_ned_m if inp.deck_z_ned_m is not None else (pad.position_ned_m[2] if pad else None)
        deck_z = pad_z - self.cfg.gear_height_m if pad_z is not None else None
        height = float("nan")
        if deck_z is not None and inp.vehicle is not None:
            height = deck_z - inp.vehicle.position_ned_m[2]
        return _Tick(inp, t_s, pad, deck_z, height)

    def _run(self, c: _Tick) -> MissionDecision:
        """Run the current phase's handler; after a transition run the new phase's handler in the same tick."""
        for _ in range(len(Phase) + 1):
            out = self._handlers[self.phase](self, c)
            if isinstance(out, MissionDecision):
                return out
            self._enter(out if isinstance(out, Go) else go(out), c)
        raise RuntimeError(f"mission transitions did not settle in one tick (phase {self.phase.value})")

    def _enter(self, g: Go, c: _Tick) -> None:
        """Take the transition ``g`` (a row of :data:`TRANSITIONS`): log it, reset the phase latches."""
        row = TRANSITIONS[g.reason]
        if row.target == self.phase:
            return
        if self.phase not in row.sources:
            raise RuntimeError(f"transition {g.reason.value} is not allowed from {self.phase.value}")
        c.events.append(f"phase {self.phase.value} -> {row.target.value}: {row.text.format(**g.details)}")
        self.phase = row.target
        self.phase_since_s = c.t_s
        self.phase_log.append((c.t_s, row.target.value))
        self._latch = _PhaseLatch()

    # ------------------------------------------------------------------ whole-mission checks
    def _commands(self, c: _Tick) -> None:
        """Operator commands, autostart, the pilot/PX4 leaving OFFBOARD and our deadman — before any phase logic.
        A new command is the only way out of STAND_DOWN."""
        inp, fc = c.inp, c.fc
        if inp.command == "abort" and self.phase in _FLYING:
            if self.phase in TRANSITIONS[Reason.OPERATOR_ABORT_CLIMB].sources and self._last_pad is not None:
                # Climb to the safe height above the pad first, then hand back (no further attempt).
                self.attempt = self.cfg.max_attempts
                self._enter(go(Reason.OPERATOR_ABORT_CLIMB), c)
            else:
                self._enter(go(Reason.OPERATOR_ABORT), c)
        elif inp.command == "start" and self.phase in TRANSITIONS[Reason.START].sources:
            self.offboard.new_command()
            self._engage.started = True
            self.attempt = 1
            self._enter(go(Reason.START), c)
        if self.phase == Phase.IDLE and self.autostart and not self._engage.started and fc is not None:
            self._engage.started = True
            if fc.armed and fc.landed_state != LANDED_STATE_ON_GROUND:
                # Already flying (e.g. systemd restarted us after a crash and PX4's failsafe holds the vehicle, or
                # the pilot is flying): autostart must not grab it.  Only an operator start command engages.
                c.events.append("autostart suppressed: the vehicle is already armed in the air; "
                                "waiting for an operator start command")
            else:
                self._enter(go(Reason.AUTOSTART), c)
        # The pilot or PX4 leaving OFFBOARD: stand down at once, this very tick, no setpoint.
        if fc is not None and self.offboard.update(fc.flight_mode, fc.armed) and \
                self.phase in TRANSITIONS[Reason.OFFBOARD_LEFT].sources:
            self._enter(go(Reason.OFFBOARD_LEFT, mode=self.offboard.trip_mode), c)
        if inp.deadman_tripped and self.phase in TRANSITIONS[Reason.DEADMAN].sources:
            self.offboard.release()
            self._enter(go(Reason.DEADMAN), c)

    def _guards(self, c: _Tick) -> None:
        """Battery and the box around the deck, in every flying phase."""
        if self.phase not in _FLYING:
            return
        fraction = c.fc.battery_fraction
        level = battery_level(fraction, self.safety)
        if level == "critical":
            self._enter(go(Reason.BATTERY_CRITICAL, fraction=fraction), c)
        elif level == "reserve" and self.phase in TRANSITIONS[Reason.BATTERY_RESERVE].sources:
            self._enter(go(Reason.BATTERY_RESERVE, fraction=fraction), c)
        elif c.pad is not None and box_excess_m(c.pos, c.pad.position_ned_m, self.safety) > self.safety.box_margin_m:
            self._enter(go(Reason.BOX_BREACH), c)
        elif self.phase in TRANSITIONS[Reason.WIND_ENVELOPE].sources:
            self._watch_wind(c)

    def _watch_wind(self, c: _Tick) -> None:
        """A vehicle that leans at its tilt limit and is still blown off the point it holds cannot hold against
        this wind: hand back (no landing can follow)."""
        cfg = self.cfg
        tilt = self._tilt_lp_rad
        if tilt is None or tilt < math.radians(cfg.wind_hold_tilt_max_deg):
            self._saturated_since_s = None
            return
        if self._saturated_since_s is None:
            self._saturated_since_s = c.t_s
        hold = self._predicted_pad_xy(c.t_s) or self._engage.start_xy_m or (c.pos[0], c.pos[1])
        drift = math.hypot(c.pos[0] - hold[0], c.pos[1] - hold[1])
        held = c.t_s - self._saturated_since_s
        if held >= cfg.wind_hold_saturated_s and drift > cfg.wind_hold_drift_m:
            self._enter(go(Reason.WIND_ENVELOPE, tilt_deg=math.degrees(tilt), held_s=held, drift_m=drift), c)

    def _watch_tag(self, c: _Tick) -> Reason | None:
        """Tag out of view for longer than deck_pose_max_age_s in ALIGN/WAIT/ABORT, landing_tag_loss_grace_s in LAND
        → REACQUIRE (never below the committed height in LAND: the camera is too close there)."""
        committed = self.phase == Phase.LAND and math.isfinite(c.height) and \
            c.height < self.cfg.landing_committed_height_m
        if c.inp.pad_fresh:
            self._tag.lost_since_s = None
            return None
        if committed:
            return None
        if self._tag.lost_since_s is None:
            self._tag.lost_since_s = c.t_s
        grace_s = self.cfg.landing_tag_loss_grace_s if self.phase == Phase.LAND else self.cfg.deck_pose_max_age_s
        if c.t_s - self._tag.lost_since_s > grace_s:
            # ABORT resumes ABORT: its climb ends in the retry (counted) or the hand-back.
            self._tag.resume_phase = self.phase
            self._tag.hold_xy = (c.pos[0], c.pos[1])
            return Reason.TAG_LOST
        return None

    # ------------------------------------------------------------------ phase handlers
    def _idle(self, c: _Tick) -> MissionDecision:
        """IDLE, STAND_DOWN and the terminal phases: nothing to send."""
        return self._decide(c)

    def _arming(self, c: _Tick) -> MissionDecision | Reason:
        if c.fc.armed:
            return Reason.ARMED
        if c.fc.landed_state == LANDED_STATE_IN_AIR:
            return Reason.DISARMED_IN_AIR
        if not self.arm_allowed:
            return self._decide(c)  # autopilot.arm_in_daemon false: the pilot arms; wait for it without a timeout
        self._act(c, "arm")
        if self._in_phase_s(c) > self.cfg.arm_timeout_s:
            return Reason.ARM_TIMEOUT
        return self._decide(c)

    def _prestream(self, c: _Tick) -> MissionDecision | Go:
        """Zero velocity for offboard_prestream_s (PX4 needs a setpoint stream before OFFBOARD), then ask for it."""
        if self._engage.start_z_m is None:
            self._engage.start_z_m = c.pos[2]
            self._engage.start_xy_m = (c.pos[0], c.pos[1])
            self._engage.heading_rad = c.v.yaw_rad
        if self._in_phase_s(c) >= self.cfg.offboard_prestream_s:
            self.offboard.expect_offboard()
            self._act(c, "start_offboard", force=True)
            return go(Reason.PRESTREAMED, prestream_s=self.cfg.offboard_prestream_s)
        return self._decide(c, "velocity")

    def _engaging(self, c: _Tick) -> MissionDecision | Reason | Go:
        if c.fc.flight_mode == "OFFBOARD":
            return Reason.OFFBOARD_ENGAGED
        if self._in_phase_s(c) > self.cfg.engage_timeout_s:
            self.offboard.release()
            return go(Reason.ENGAGE_TIMEOUT, mode=c.fc.flight_mode)
        self._act(c, "start_offboard")
        return self._decide(c, "velocity")

    def _search(self, c: _Tick) -> MissionDecision | Reason:
        """Climb over the search centre (the predicted pad position, else the take-off point) holding it against
        the wind, then fly an expanding square at the search height until the tag is seen."""
        if c.inp.pad_fresh and c.pad is not None:
            return Reason.TAG_FOUND
        if self._in_phase_s(c) > self.cfg.search_timeout_s:
            return Reason.SEARCH_TIMEOUT
        cfg, latch = self.cfg, self._latch
        if latch.search_centre_xy_m is None:
            latch.search_centre_xy_m = self._predicted_pad_xy(c.t_s) or self._engage.start_xy_m or (c.pos[0], c.pos[1])
            latch.search_entry_z_m = c.pos[2]
        deck_z = c.deck_z if c.deck_z is not None else self._engage.start_z_m
        target_z = deck_z - cfg.search_height_m
        climb = cfg.search_climb_rate_m_s * self._in_phase_s(c)
        z_ref = latch.search_entry_z_m + max(-climb, min(climb, target_z - latch.search_entry_z_m))
        cx, cy = latch.search_centre_xy_m
        if abs(c.pos[2] - target_z) <= cfg.search_height_tolerance_m:
            spacing = 2.0 * self._view_radius_m(cfg.search_height_m) * (1.0 - cfg.search_leg_overlap_ratio)
            ox, oy = expanding_square_xy(latch.search_s_m, spacing, cfg.search_radius_m)
            if latch.search_prev_t_s is not None and \
                    math.hypot(c.pos[0] - cx - ox, c.pos[1] - cy - oy) <= cfg.search_track_tolerance_m:
                latch.search_s_m += cfg.search_speed_m_s * (c.t_s - latch.search_prev_t_s)
                ox, oy = expanding_square_xy(latch.search_s_m, spacing, cfg.search_radius_m)
            latch.search_prev_t_s = c.t_s
            cx, cy = cx + ox, cy + oy
        cx, cy = self._viewing_xy((cx, cy), deck_z - c.pos[2], 0.0)
        return self._mpc(c, (cx, cy, z_ref), landing=False, deck_z=deck_z)

    def _reacquire(self, c: _Tick) -> MissionDecision | Reason | Go:
        """Hold over the last known pad position and climb (a wider view) until the tag is seen again; resume the
        phase it was lost in, or ALIGN when too far off for WAIT/LAND; hand back after tag_loss_timeout_s."""
        tag, pad = self._tag, c.pad
        if tag.lost_since_s is None:
            tag.lost_since_s = c.t_s
        if self._latch.reacquire_z_m is None:
            self._latch.reacquire_z_m = c.pos[2]
        if c.inp.pad_fresh and pad is not None:
            tag.lost_since_s = None
            resume = tag.resume_phase
            # Resume the landing if still roughly over the pad (MPC-NE gates J2 on its own x/y error, so the last
            # metres are re-centred there); further off, align again first.
            k = self.cfg.reacquire_resume_tolerance_ratio
            if resume in (Phase.LAND, Phase.WAIT) and not self._settled(
                    c.v, (pad.position_ned_m[0], pad.position_ned_m[1], 0.0), k * self.cfg.landing_xy_tolerance_m,
                    k * self.cfg.landing_speed_tolerance_m_s):
                resume = Phase.ALIGN
            if resume == Phase.LAND and not c.inp.forecast_ready:
                resume = Phase.WAIT
            return _RESUME[resume]
        if c.t_s - tag.lost_since_s > self.safety.tag_loss_timeout_s:
            why = Reason.REACQUIRE_SEARCH if self.cfg.reacquire_search else Reason.TAG_LOSS_TIMEOUT
            return go(why, timeout_s=self.safety.tag_loss_timeout_s)
        # The tag is usually lost because the vehicle drifted off it or tilted in a gust: MPC J1 holds the
        # predicted pad position (last seen, extrapolated with the pad's velocity) against the wind while the climb
        # widens the view.
        climb = self.safety.tag_loss_climb_rate_m_s
        ceiling = (pad.position_ned_m[2] if pad else c.pos[2]) - self.safety.tag_loss_max_height_m
        z_ref = max(ceiling, self._latch.reacquire_z_m - climb * self._in_phase_s(c))
        if pad is not None:
            hx, hy = self._viewing_xy(self._predicted_pad_xy(c.t_s), c.height, self.cfg.view_keep_ratio)
        else:
            hx, hy = tag.hold_xy if tag.hold_xy is not None else (c.pos[0], c.pos[1])
        if c.deck_z is None:
            return self._decide(c, "velocity", velocity_ned_m_s=(0.0, 0.0, -climb))
        return self._mpc(c, (hx, hy, z_ref), landing=False)

    def _align(self, c: _Tick) -> MissionDecision | Reason | Go:
        """Hover align_height_m above the pad until settled for align_settle_s."""
        if self._in_phase_s(c) > self.cfg.align_timeout_s:
            return Reason.ALIGN_TIMEOUT
        ref = self._over_pad(c, self.cfg.align_height_m, view=True)
        if self._settled(c.v, ref, self.cfg.align_tolerance_m, self.cfg.align_speed_tolerance_m_s,
                         z_tol_m=self.cfg.align_height_tolerance_m):
            if self._latch.settled_since_s is None:
                self._latch.settled_since_s = c.t_s
            if c.t_s - self._latch.settled_since_s >= self.cfg.align_settle_s:
                if self.cfg.identify_steps and not self._identified:
                    seq = self.step_sequence()
                    return go(Reason.IDENTIFY_START, duration_s=seq.duration_s, height_m=self.cfg.identify_height_m)
                return go(Reason.ALIGNED, height_m=self.cfg.align_height_m)
        else:
            self._latch.settled_since_s = None
        return self._mpc(c, ref, landing=False)

    def step_sequence(self):
        """The identification flight (:mod:`companion.pipeline.step_sequence`) from the ``identify_*`` keys: per
        axis a step and its opposite, each held and then rested; guarded to stay ``identify_min_height_m`` above
        the deck, below the safety box's height and within ``identify_max_excursion_m`` of where the steps
        started."""
        from companion.pipeline.step_sequence import StepSequence, default_steps

        cfg = self.cfg
        return StepSequence(
            steps=default_steps(cfg.identify_horizontal_m_s, cfg.identify_vertical_m_s, cfg.identify_yaw_rate_rad_s,
                                cfg.identify_hold_s, cfg.identify_hold_s, cfg.identify_hold_s),
            lead_in_s=cfg.identify_lead_in_s, min_height_m=cfg.identify_min_height_m,
            max_height_m=self.safety.box_height_m, max_excursion_m=cfg.identify_max_excursion_m)

    def _identify(self, c: _Tick) -> MissionDecision | Reason:
        """Climb to identify_height_m over the pad (MPC), then fly the step sequence open loop (velocity setpoints,
        the safety filter still applies), then re-align and land.  The pad leaves the camera's view during the
        horizontal steps: this phase does not watch the tag."""
        cfg, latch = self.cfg, self._latch
        if latch.steps_since_s is None:
            if c.pad is None or c.deck_z is None:
                return self._decide(c, "velocity")
            ref = self._over_pad(c, cfg.identify_height_m)
            if not self._settled(c.v, ref, cfg.align_tolerance_m, cfg.align_speed_tolerance_m_s,
                                 z_tol_m=cfg.align_height_tolerance_m):
                return self._mpc(c, ref, landing=False)
            latch.steps_since_s = c.t_s
            latch.steps_start_xy_m = (c.pos[0], c.pos[1])
        from companion.pipeline.step_sequence import setpoint_at

        x0, y0 = latch.steps_start_xy_m
        sp = setpoint_at(self.step_sequence(), c.t_s - latch.steps_since_s, c.height, (c.pos[0] - x0, c.pos[1] - y0))
        if sp.done:
            self._identified = True
            return Reason.IDENTIFIED
        if sp.guarded:
            c.events.append(f"identification step {sp.label}: guarded on {', '.join(sp.guarded)}")
        return self._decide(c, "velocity", velocity_ned_m_s=sp.velocity_ned_m_s, yaw_rate_rad_s=sp.yaw_rate_rad_s)

    def _wait(self, c: _Tick) -> MissionDecision | Reason | Go:
        """Keep hovering over the pad while the forecaster collects deck motion; LAND once x/y is within the
        landing tolerances and the forecast's landing mode allows it (docs/landing-modes.md):

        - whatever the mode: once the forecast is ready (J2 on, as in the paper);
        - ``forecast``: at once (J2 over the trusted horizon: the measured figures, not the readiness threshold,
          decide);
        - ``window``: at once — LAND then holds at the wait height until the forecast predicts a window;
        - ``tilt_agnostic``: once the deck's measured tilt stayed within the envelope
          (tilt_agnostic_max_deck_tilt_deg over tilt_agnostic_window_s);
        - ``abort``: after landing_mode_abort_after_s in WAIT still ``abort`` → ABORT (climb, hand back) with
          the mode's reason.
        """
        cfg, inp = self.cfg, c.inp
        ref = self._over_pad(c, cfg.align_height_m, view=True)
        xy_ok = self._settled(c.v, ref, cfg.landing_xy_tolerance_m, cfg.landing_speed_tolerance_m_s)
        mode, why = inp.landing_mode, inp.landing_mode_reason
        if inp.forecast_ready and xy_ok:
            return go(Reason.FORECAST_READY, attempt=self.attempt)
        if xy_ok and mode == "forecast":
            return go(Reason.LANDING_FORECAST, attempt=self.attempt, why=why)
        if xy_ok and mode == "window":
            return go(Reason.LANDING_WINDOW, attempt=self.attempt, why=why)
        if mode == "tilt_agnostic" and xy_ok:
            tilt = self._recent_deck_tilt_max_rad(c.t_s)
            if tilt is not None and tilt <= math.radians(cfg.tilt_agnostic_max_deck_tilt_deg):
                return go(Reason.LANDING_TILT_AGNOSTIC, attempt=self.attempt, why=why, tilt_deg=math.degrees(tilt),
                          window_s=cfg.tilt_agnostic_window_s)
        if mode == "abort" and not inp.forecast_ready and self._in_phase_s(c) >= cfg.landing_mode_abort_after_s:
            self._mode_abort_why = why
            return go(Reason.LANDING_MODE_ABORT, why=why)
        if self._in_phase_s(c) > cfg.forecast_timeout_s:
            return go(Reason.FORECAST_TIMEOUT, why=self._mode_text(c))
        return self._mpc(c, ref, landing=False)

    def _mode_text(self, c: _Tick) -> str:
        """The landing mode and its reason for an event text (tilt_agnostic: with the measured deck tilt)."""
        inp = c.inp
        if not inp.landing_mode:
            return "landing mode not measured"
        text = f"landing mode {inp.landing_mode}: {inp.landing_mode_reason}"
        if inp.landing_mode == "tilt_agnostic":
            tilt = self._recent_deck_tilt_max_rad(c.t_s)
            text += (f"; deck tilt up to {math.degrees(tilt):.1f} deg > "
                     f"{self.cfg.tilt_agnostic_max_deck_tilt_deg:g} deg" if tilt is not None else
                     f"; less than {self.cfg.tilt_agnostic_window_s:g} s of deck tilt measured")
        return text

    def _land_how(self, c: _Tick, committed: bool) -> str | Go | None:
        """How LAND may land this tick (docs/landing-modes.md).  The forecast's measured landing mode adds ways to
        land to the paper's (J2 once the forecast is ready), which stays:

        - ``ready``: J2 with the ready forecast over the whole horizon (any mode, or none measured);
        - ``forecast``: mode ``forecast``, not ready: J2 with the forecast over its trusted horizon, for
          j2_window_fallback_after_s of LAND;
        - not ready, in mode ``forecast`` after that and in mode ``window`` at once, predicted windows instead
          (a ready forecast keeps J2, ``ready``, however long LAND lasts):
        - ``window``: the committed descent through a predicted window (J2 off): committed when the forecast
          predicts one (``window_now``) with the x/y gate open at most window_commit_max_height_m above the deck,
          kept until the gate closes or, above landing_committed_height_m, the measured landing mode is gone
          (the forecast off track or stale);
        - ``hold``: waiting for a predicted window at window_hold_height_m (J2 off);
        - ``tilt_agnostic``: a plain descent (J2 off) while the deck's measured tilt is within the envelope;
        - a :class:`Go` (LANDING_MODE_ABORT) for ``abort`` with the forecast not ready (not once the descent is
          ``committed``);
        - None: nothing to land with (no forecast, or tilt_agnostic outside its envelope): hold, and abort after
          forecast_loss_grace_s (FORECAST_LOST).
        """
        cfg, inp, latch = self.cfg, c.inp, self._latch
        mode, ready = inp.landing_mode, inp.forecast_ready
        if not latch.xy_gate_open:
            latch.window_committed = False
        if latch.window_committed and not mode and not committed:
            # the window was predicted by a measured forecast that is gone now (off track, stale): above the
            # committed height the descent through it is released (nothing to land with: hold, below)
            latch.window_committed = False
            c.events.append("window descent released above the committed height: no measured landing mode now "
                            f"({inp.landing_mode_reason or 'forecast not measured'})")
        if latch.window_committed:
            return "window"
        if mode == "abort" and not ready and not committed:
            self._mode_abort_why = inp.landing_mode_reason
            return go(Reason.LANDING_MODE_ABORT, why=inp.landing_mode_reason)
        # J2 first (paper): a ready forecast keeps J2 on in every mode, however long LAND has lasted.  Without
        # readiness, mode forecast gives J2 (over the trusted horizon) j2_window_fallback_after_s of LAND; then, and
        # in mode window at once, predicted windows.  (Falling back to windows with a ready forecast held 13 of 200
        # pose-noise paper-harsh landings 37-113 s after the first ready, J2 switched off, waiting for windows that
        # J2 found sooner when left on: landed within 50 s of the first ready 0.945 -> 0.99, tilt unchanged.)
        j2_unready = mode == "forecast" and self._in_phase_s(c) < cfg.j2_window_fallback_after_s
        if not ready and mode in ("forecast", "window") and not j2_unready:
            if inp.window_now and latch.xy_gate_open and math.isfinite(c.height) and \
                    c.height <= cfg.window_commit_max_height_m:
                latch.window_committed = True
                c.events.append(f"predicted landing window at the touchdown time (forecast trusted to "
                                f"{inp.trusted_horizon_s:g} s): committing to the descent (J2 off)")
                return "window"
            return "hold"
        if ready:
            return "ready"
        if mode == "forecast":
            return "forecast"
        if mode == "tilt_agnostic":
            tilt = self._recent_deck_tilt_max_rad(c.t_s)
            if tilt is not None and tilt <= math.radians(cfg.tilt_agnostic_max_deck_tilt_deg):
                return "tilt_agnostic"
        return None

    def _land(self, c: _Tick) -> MissionDecision | Reason | Go:
        """J2 on: MPC-NE holds in the waiting region and descends through a low-tilt window (paper "Landing
        approach").  Committed below landing_committed_height_m; aborts on a forecast lapse longer than
        forecast_loss_grace_s or no window within landing_window_timeout_s.  From the estimated gear contact on
        (below the committed height, gear height at most touchdown_height_m) the vertical setpoint is the contact
        press (module docstring) until touchdown is confirmed."""
        cfg, latch = self.cfg, self._latch
        td = self._touchdown(c)
        if td is not None:
            self.touchdown = td
            return go(Reason.TOUCHED_DOWN, how=td.reason, height_m=td.height_above_deck_m, sink_m_s=td.sink_m_s,
                      offset_m=td.offset_m)
        if latch.contact_since_s is None and math.isfinite(c.height) and c.height <= cfg.touchdown_height_m \
                and c.height < cfg.landing_committed_height_m:
            latch.contact_since_s = c.t_s
            c.events.append(f"gear at the deck (estimated height {c.height:.3f} m, deck pose "
                            f"{'fresh' if c.inp.pad_fresh else 'stale'}): pressing down at "
                            f"{cfg.touchdown_contact_press_m_s:g} m/s until touchdown is confirmed")
        d = self._land_decision(c)
        if latch.contact_since_s is not None and isinstance(d, MissionDecision) and d.mode == "mpc":
            return dataclasses.replace(d, vertical_velocity_m_s=cfg.touchdown_contact_press_m_s)
        return d

    def _land_decision(self, c: _Tick) -> MissionDecision | Reason | Go:
        cfg, latch = self.cfg, self._latch
        # Aim below the contact plane (the descent ends in contact, not a hover).  x/y: where the pad stays in view
        # while holding at lapse_hold_height_m and above, the pad centre from the committed height down, linearly
        # in between — the dive ends centred and the camera (looking downwind) sees the pad while J2 waits.
        pad_xy = (c.pad.position_ned_m[0], c.pad.position_ned_m[1])
        view_xy = self._viewing_xy(pad_xy, c.height, cfg.view_keep_ratio)
        lo, hi = cfg.landing_committed_height_m, cfg.lapse_hold_height_m
        f = min(1.0, max(0.0, (c.height - lo) / (hi - lo))) if math.isfinite(c.height) and hi > lo else 1.0
        view_xy = (pad_xy[0] + f * (view_xy[0] - pad_xy[0]), pad_xy[1] + f * (view_xy[1] - pad_xy[1]))
        aim = (view_xy[0], view_xy[1], c.deck_z + cfg.landing_aim_below_deck_m)
        below = math.isfinite(c.height) and c.height < cfg.landing_committed_height_m
        how = self._land_how(c, below)
        if isinstance(how, Go):
            return how
        ready = how is not None
        if below and c.inp.landing_mode and (latch.dive_how is not None or
                                              how in ("ready", "forecast", "window", "tilt_agnostic")):
            # Committed with a measured landing mode: finish the descent begun — J2 while the forecast is ready
            # (or in mode forecast), else with J2 off (an unready forecast must not stop a dive this close to the
            # deck).  A window-mode hold that sagged below this height, or nothing to land with, is not a descent:
            # it holds on (below).
            if latch.dive_how is None:
                latch.dive_how = how
            use = latch.dive_how
            if use in ("ready", "forecast"):
                use = "" if c.inp.forecast_ready else ("forecast" if c.inp.landing_mode == "forecast" else "window")
            latch.window_holding = False
            return self._mpc(c, aim, landing=True, landing_mode=use, committed=True)
        if below and not c.inp.landing_mode and not latch.window_holding:
            # Committed: this close the descent is finished whatever the forecast or the camera says now (a
            # window-mode hold that sagged below this height is no descent: it holds on, below).  A descent
            # committed with J2 keeps J2 to the deck: the tag leaves the view near the deck and the forecast may lapse
            # with it; dropping J2 then would slow the dive that J2 timed into a low-tilt window.  The core keeps
            # feeding the forecaster's extrapolation.
            if latch.committed_j2 is None:
                latch.committed_j2 = bool(ready and latch.xy_gate_open)
            # never landing=False here: MPC-NE would hold above its waiting region, a climb away from the deck
            latch.window_holding = False
            return self._mpc(c, aim, landing=True, landing_mode="" if latch.committed_j2 or ready else "committed",
                             committed=True)
        above = c.height > cfg.landing_committed_height_m
        if not ready:
            if latch.not_ready_since_s is None:
                latch.not_ready_since_s = c.t_s
                latch.lapse_hold_height_m = None
            # A measured landing mode that allows nothing now (tilt_agnostic outside its envelope) is a measured
            # sea state, not a lost forecast: hold at the lapse height until the mode or the sea changes (or the
            # landing window timeout); climbing away would not improve the forecast.
            if c.t_s - latch.not_ready_since_s > cfg.forecast_loss_grace_s and above and not c.inp.landing_mode:
                return go(Reason.FORECAST_LOST, why=self._mode_text(c))
        else:
            latch.not_ready_since_s = None
        if self._in_phase_s(c) > cfg.landing_window_timeout_s and above:
            return go(Reason.NO_WINDOW, timeout_s=cfg.landing_window_timeout_s)
        # x/y gate with hysteresis (J2 only with a small x/y error, paper "Landing approach"): drifted off the pad,
        # hold lapse_hold_height_m with J2 off and re-centre — lower down the pad would leave the camera's view.
        err = math.hypot(c.pos[0] - view_xy[0], c.pos[1] - view_xy[1])
        closing = latch.xy_gate_open and err > cfg.landing_xy_gate_close_ratio * cfg.landing_xy_tolerance_m
        if closing:
            latch.xy_gate_open = False
        elif not latch.xy_gate_open and err < cfg.landing_xy_tolerance_m:
            latch.xy_gate_open = True
        if latch.xy_gate_open:
            latch.recentre_height_m = None
        else:
            # Re-centre at least as high as keeps the pad in the camera's view at this x/y error.
            latch.recentre_height_m = min(cfg.align_height_m, max(latch.recentre_height_m or cfg.lapse_hold_height_m,
                                                                  self._height_to_see_m(err)))
        if closing:
            c.events.append(f"x/y error {err:.2f} m: holding {latch.recentre_height_m:.1f} m above the deck to "
                            "re-centre (J2 off)")
        if ready:
            if not latch.xy_gate_open:
                return self._mpc(c, self._over_pad(c, latch.recentre_height_m, view=True), landing=False)
            if how == "hold":
                # window mode: hover window_hold_height_m above the deck (J2 off) until a window is predicted;
                # x/y tapered toward the pad centre like the descent's aim
                h_hold = cfg.window_hold_height_m
                f_hold = min(1.0, max(0.0, (h_hold - lo) / (hi - lo))) if hi > lo else 1.0
                v_hold = self._viewing_xy(pad_xy, h_hold, cfg.view_keep_ratio)
                hold_xy = (pad_xy[0] + f_hold * (v_hold[0] - pad_xy[0]), pad_xy[1] + f_hold * (v_hold[1] - pad_xy[1]))
                latch.window_holding = True
                return self._mpc(c, (hold_xy[0], hold_xy[1], c.deck_z - cfg.window_hold_height_m), landing=False,
                                 landing_mode="hold")
            latch.window_holding = False
            return self._mpc(c, aim, landing=True, landing_mode="" if how == "ready" else how)
        # No forecast, no J2: the deck reference would descend blind.  Hold the height where the lapse began (at
        # least lapse_hold_height_m, above the MPC's waiting region) until it is ready again.
        if latch.lapse_hold_height_m is None:
            latch.lapse_hold_height_m = min(cfg.align_height_m, max(cfg.lapse_hold_height_m, c.height))
        return self._mpc(c, self._over_pad(c, latch.lapse_hold_height_m, view=True), landing=False)

    def _touchdown_phase(self, c: _Tick) -> MissionDecision | Reason:
        """Press onto the deck and disarm (repeated every action_retry_s) until PX4 reports disarmed."""
        if not c.fc.armed:
            self.offboard.release()
            return Reason.DISARMED_ON_DECK
        if self.cfg.disarm_after_touchdown:
            self._act(c, "disarm")
        return self._decide(c, "velocity", velocity_ned_m_s=(0.0, 0.0, self.cfg.touchdown_press_m_s))

    def _abort(self, c: _Tick) -> MissionDecision | Go:
        """Climb to abort_height_m above the pad, then retry (ALIGN) or hand back when out of attempts."""
        if c.deck_z is not None and c.height >= self.cfg.abort_height_m - self.cfg.abort_height_tolerance_m:
            if self._mode_abort_why is not None:
                return go(Reason.LANDING_MODE_HANDBACK, why=self._mode_abort_why)
            if self.attempt < self.cfg.max_attempts:
                self.attempt += 1
                return go(Reason.RETRY, attempt=self.attempt)
            return go(Reason.OUT_OF_ATTEMPTS, attempt=self.attempt)
        if c.pad is None:
            return self._decide(c, "velocity", velocity_ned_m_s=(0.0, 0.0, -self.cfg.abort_climb_rate_m_s))
        return self._mpc(c, self._over_pad(c, self.cfg.abort_height_m, view=True), landing=False)

    def _handback(self, c: _Tick) -> Reason:
        """Stop offboard into Hold: the pilot has the vehicle."""
        self.offboard.release()
        c.actions.append("hand_back")
        return Reason.HANDED_BACK

    _handlers = {
        Phase.IDLE: _idle, Phase.STAND_DOWN: _idle, Phase.DONE: _idle, Phase.HANDED_BACK: _idle, Phase.FAILED: _idle,
        Phase.ARMING: _arming, Phase.PRESTREAM: _prestream, Phase.ENGAGING: _engaging, Phase.SEARCH: _search,
        Phase.REACQUIRE: _reacquire, Phase.ALIGN: _align, Phase.WAIT: _wait, Phase.LAND: _land,
        Phase.TOUCHDOWN: _touchdown_phase, Phase.ABORT: _abort, Phase.HANDBACK: _handback,
        Phase.IDENTIFY: _identify,
    }

    # ------------------------------------------------------------------ pieces
    def _in_phase_s(self, c: _Tick) -> float:
        return c.t_s - self.phase_since_s

    def _act(self, c: _Tick, action: str, force: bool = False) -> None:
        """Ask the autopilot adapter for ``action``, at most once per action_retry_s unless ``force``."""
        if force or c.t_s - self._engage.last_action_s > self.cfg.action_retry_s:
            c.actions.append(action)
            self._engage.last_action_s = c.t_s

    def _track_pad(self, pad: DeckPose) -> None:
        """Update the pad's horizontal velocity estimate with a fresh pose (first-order filter, pad_velocity_tau_s)."""
        tr = self._pad_track
        xy = (pad.position_ned_m[0], pad.position_ned_m[1])
        if tr.t_s is not None and pad.t_s > tr.t_s:
            dt = pad.t_s - tr.t_s
            k = 1.0 - math.exp(-dt / self.cfg.pad_velocity_tau_s)
            tr.velocity_xy_m_s = tuple(v + k * ((p - q) / dt - v) for v, p, q in zip(tr.velocity_xy_m_s, xy, tr.xy_m))
        if tr.t_s is None or pad.t_s > tr.t_s:
            tr.t_s, tr.xy_m = pad.t_s, xy

    def _predicted_pad_xy(self, t_s: float) -> tuple[float, float] | None:
        """Where the pad is now (NED x/y): last seen, moved on with its estimated velocity for at most
        pad_extrapolation_max_s.  None before the pad was ever seen."""
        tr = self._pad_track
        if tr.t_s is None:
            return None
        dt = min(max(0.0, t_s - tr.t_s), self.cfg.pad_extrapolation_max_s)
        return tr.xy_m[0] + tr.velocity_xy_m_s[0] * dt, tr.xy_m[1] + tr.velocity_xy_m_s[1] * dt

    def _track_view(self, v: VehicleState, t_s: float) -> None:
        """Low-pass (view_shift_tau_s) where the camera looks: the boresight b = R_world_body · b_body meets the
        ground (b_x / b_z, b_y / b_z) metres away horizontally per metre of depth — a vehicle leaning into the wind
        looks downwind."""
        w, x, y, z = v.attitude_q
        b = self.camera.boresight_body
        r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
             (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
             (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
        tilt = math.acos(max(-1.0, min(1.0, r[2][2])))
        if math.isfinite(tilt):
            if self._tilt_lp_rad is None or self._view_shift_t_s is None:
                self._tilt_lp_rad = tilt
            else:
                k = 1.0 - math.exp(-max(0.0, t_s - self._view_shift_t_s) / self.cfg.view_shift_tau_s)
                self._tilt_lp_rad += k * (tilt - self._tilt_lp_rad)
        bw = [sum(r[i][j] * b[j] for j in range(3)) for i in range(3)]
        if not all(math.isfinite(a) for a in bw) or bw[2] < 0.3:
            return
        shift = (bw[0] / bw[2], bw[1] / bw[2])
        if self._view_shift is None or self._view_shift_t_s is None:
            self._view_shift = shift
        else:
            k = 1.0 - math.exp(-max(0.0, t_s - self._view_shift_t_s) / self.cfg.view_shift_tau_s)
            self._view_shift = tuple(a + k * (s_ - a) for a, s_ in zip(self._view_shift, shift))
        self._view_shift_t_s = t_s

    def _viewing_xy(self, target_xy, height_m: float, keep_ratio: float) -> tuple[float, float]:
        """Where to hold (NED x/y) so that ``target_xy`` lies within ``keep_ratio`` of the footprint radius from the
        centre of the camera's view at gear height ``height_m`` — the least move from over the target that does."""
        if self._view_shift is None or not math.isfinite(height_m):
            return target_xy
        depth = max(0.0, height_m) + self.cfg.gear_height_m
        dx, dy = self._view_shift[0] * depth, self._view_shift[1] * depth
        d = math.hypot(dx, dy)
        keep = keep_ratio * depth * self.camera.half_tan
        if d <= keep:
            return target_xy
        f = (d - keep) / d
        return target_xy[0] - f * dx, target_xy[1] - f * dy

    def _view_radius_m(self, height_m: float) -> float:
        """Radius around the point below the vehicle within which the pad centre is in view, at gear height
        ``height_m`` above the deck (camera taken at the body origin, level)."""
        return max(0.0, (height_m + self.cfg.gear_height_m) * self.camera.half_tan - self.cfg.view_margin_m)

    def _height_to_see_m(self, xy_error_m: float) -> float:
        """Gear height above the deck whose camera footprint contains the pad at horizontal error ``xy_error_m``."""
        return (xy_error_m + self.cfg.view_margin_m) / max(self.camera.half_tan, 1e-6) - self.cfg.gear_height_m

    def _over_pad(self, c: _Tick, height_m: float, view: bool = False) -> tuple[float, float, float]:
        """NED reference ``height_m`` (gear height) above the deck over the pad centre — with ``view``, moved (upwind
        when the vehicle leans into the wind) so that the pad stays within view_keep_ratio of the footprint."""
        p = c.pad.position_ned_m
        x, y = (p[0], p[1])
        if view:
            x, y = self._viewing_xy((x, y), height_m, self.cfg.view_keep_ratio)
        return (x, y, c.deck_z - height_m)

    def _decide(self, c: _Tick, mode: str = "none", **kw) -> MissionDecision:
        return MissionDecision(phase=self.phase, mode=mode, attempt=self.attempt, events=tuple(c.events),
                               actions=tuple(c.actions), height_above_deck_m=c.height, **kw)

    def _mpc(self, c: _Tick, ref, landing: bool, deck_z: float | None = None, landing_mode: str = "",
             committed: bool = False) -> MissionDecision:
        deck_z = c.deck_z if deck_z is None else deck_z
        return self._decide(c, "mpc", reference_ned_m=tuple(float(r) for r in ref),
                            heading_rad=self._engage.heading_rad, deck_z_ned_m=float(deck_z), landing=landing,
                            landing_mode=landing_mode, committed=committed)

    def _track_deck_tilt(self, pad: DeckPose) -> None:
        """Keep the measured deck tilt of fresh poses over the last tilt_agnostic_window_s (the tilt_agnostic
        envelope)."""
        q = self._deck_tilts
        if math.isfinite(pad.tilt_rad) and (not q or pad.t_s > q[-1][0]):
            q.append((pad.t_s, abs(pad.tilt_rad)))
        while q and q[0][0] < pad.t_s - 2.0 * self.cfg.tilt_agnostic_window_s:
            q.popleft()

    def _recent_deck_tilt_max_rad(self, t_s: float) -> float | None:
        """Largest measured deck tilt (rad) over the last tilt_agnostic_window_s, or None unless the poses kept
        reach back to the start of that window (within deck_pose_max_age_s)."""
        q = self._deck_tilts
        lo = t_s - self.cfg.tilt_agnostic_window_s
        if not q or q[0][0] > lo + self.cfg.deck_pose_max_age_s:
            return None
        return max((tilt for t, tilt in q if t >= lo), default=None)

    @staticmethod
    def _settled(v: VehicleState, ref, xy_tol_m: float, speed_tol_m_s: float, z_tol_m: float | None = None) -> bool:
        dx = v.position_ned_m[0] - ref[0]
        dy = v.position_ned_m[1] - ref[1]
        if math.hypot(dx, dy) > xy_tol_m:
            return False
        if math.hypot(v.velocity_ned_m_s[0], v.velocity_ned_m_s[1]) > speed_tol_m_s:
            return False
        if z_tol_m is not None and abs(v.position_ned_m[2] - ref[2]) > z_tol_m:
            return False
        return True

    def _touchdown(self, c: _Tick) -> _Touchdown | None:
        """Deck contact (module docstring): height above the deck held touchdown_confirm_s with the descent
        arrested relative to the deck (fresh deck pose), or the contact press held up touchdown_blind_confirm_s,
        PX4 landed_state, or low thrust near the deck."""
        cfg, v, fc, pad, height, latch = self.cfg, c.v, c.fc, c.pad, c.height, self._latch
        sink = float(v.velocity_ned_m_s[2])
        offset = math.hypot(v.position_ned_m[0] - pad.position_ned_m[0], v.position_ned_m[1] - pad.position_ned_m[1]) \
            if pad else float("nan")
        reason = None
        deck_vz = c.inp.deck_vz_ned_m_s
        sink_rel = sink - deck_vz if deck_vz is not None and math.isfinite(deck_vz) else sink
        if c.inp.pad_fresh and math.isfinite(height) and height <= cfg.touchdown_height_m \
                and sink_rel <= cfg.touchdown_confirm_max_sink_m_s:
            if latch.low_since_s is None:
                latch.low_since_s = c.t_s
            if c.t_s - latch.low_since_s >= cfg.touchdown_confirm_s:
                reason = "height above deck"
        else:
            latch.low_since_s = None
        # With the tag out of view (normal this close) the deck height is extrapolated: pressing, the vehicle sinks
        # at the press in free air; held back by more than the margin for the confirm time, it stands on the deck
        # (whether or not a pose came in meanwhile).
        if latch.contact_since_s is not None and sink < cfg.touchdown_contact_press_m_s - cfg.touchdown_blocked_margin_m_s:
            if latch.blocked_since_s is None:
                latch.blocked_since_s = c.t_s
            if reason is None and c.t_s - latch.blocked_since_s >= cfg.touchdown_blind_confirm_s:
                reason = "pressing, held up by the deck"
        else:
            latch.blocked_since_s = None
        if reason is None and fc.landed_state == LANDED_STATE_ON_GROUND:
            reason = "landed_state on ground"
        if reason is None and math.isfinite(fc.thrust_fraction) and fc.thrust_fraction < cfg.touchdown_low_thrust_fraction \
                and math.isfinite(height) and height < cfg.touchdown_low_thrust_height_m:
            reason = "thrust low near the deck"
        if reason is None:
            return None
        return _Touchdown(c.t_s, reason, height, sink, offset)
