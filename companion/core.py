"""The synchronous per-tick decision: ``Core.step(inputs, t_s) -> CoreOutputs`` (DESIGN.md §1).

The same code runs in the real-time daemon (:mod:`companion.orchestrator`, once per 20 Hz tick, in a worker
thread) and in a lockstep simulation faster than real time.  It reads no clock: ``t_s`` and every message's time
come in as arguments (daemon monotonic clock, seconds).

One tick:

1. feed every new deck pose (capture time ``t_s``, world NED) to the forecaster as a
   :class:`~companion.messages.DeckObservation` (roll b4, pitch b5, heave = pad NED z);
2. forecast the deck tilt from ``t_s`` over the horizon (paper eq. 12) when the forecaster has data; its
   measured landing mode (:mod:`companion.pipeline.forecast_quality`) passes a hysteresis
   (:class:`~companion.pipeline.forecast_quality.LandingModeLatch`, ``forecast.landing_mode_dwell_s``);
3. run the mission state machine (:mod:`companion.mission`) with readiness, landing mode and window;
4. if the mission asks for MPC: build the 12-state [x, vx, ax, y, vy, ay, z, vz, az, ψ, ψ̇, ψ̈] (paper eq. 13),
   the reference (pad position, heading, deck height for z̃) and — only in LAND — the deck tilt over the
   horizon for J2 (paper eq. 17-18): with a ready forecast in ``forecast`` mode (J2 over the forecast's
   trusted horizon), with J2's tilt weight off for the ``window`` and ``tilt_agnostic`` descents, none for
   ``hold`` (MPC-NE holds above its waiting region); with the deck's heave from the pad poses' heave track
   (:mod:`companion.pipeline.heave`; in LAND it also gives the deck height) when the forecast has none; solve
   MPC-NE; its first-step velocity and heading rate are the setpoint;
5. safety filter: NaN guard, speed and yaw-rate limits, the box around the deck (:mod:`companion.safety`).

A controller exception or non-finite solution never reaches the FC: the setpoint becomes zero velocity and the
event is recorded.  The returned :class:`CoreOutputs` carries one flight-record row (:data:`RECORD_COLUMNS`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from companion.messages import DeckForecast, DeckObservation, DeckPose, FlightControllerStatus, Setpoint, VehicleState
from companion.mission import PHASE_CODES, Mission, MissionInputs, Phase, camera_view
from companion.pipeline.forecast_quality import ForecastTrackGuard, LandingModeLatch
from companion.pipeline.heave import HeaveTrack
from companion.pipeline.mpc.types import DeckTilt, MpcReference
from companion.safety import box_filter, limit_setpoint
from companion.vehicle_port import Action

#: Vehicle state older than this (s) is not used: the mission holds / sends nothing, the deadman and PX4 act.
VEHICLE_MAX_AGE_S = 0.5
#: A forecast whose grid starts more than this before the tick (s) is treated as not ready (the real-time daemon's
#: forecaster thread computes it from the newest observation, normally ≤ 0.1 s old).
FORECAST_MAX_AGE_S = 0.5

RECORD_COLUMNS: tuple[str, ...] = (
    "t_s", "fc_time_boot_ms", "phase", "phase_code", "attempt",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rad", "yaw_rate_rad_s",
    "fc_armed", "fc_mode", "fc_landed_state", "battery_fraction", "fc_thrust_fraction",
    "deck_t_s", "deck_age_s", "deck_x_m", "deck_y_m", "deck_z_m", "deck_roll_rad", "deck_pitch_rad", "deck_tilt_rad",
    "deck_obs_new", "height_above_deck_m",
    "forecast_ready", "forecast_model", "forecast_tilt_now_rad", "forecast_tilt_min_rad", "forecast_tilt_1s_rad",
    "forecast_mode", "forecast_trusted_horizon_s", "forecast_window_now", "forecast_track_err_rad",
    "forecast_off_track",
    "ref_x_m", "ref_y_m", "ref_z_m", "deck_z_ref_m", "landing_j2", "landing_how", "landing_committed",
    "mpc_status", "mpc_j1", "mpc_j2", "mpc_iterations", "mpc_solve_ms", "mpc_fallback",
    "sp_sent", "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s", "safety_flags",
    "actions", "tick_late_ms", "tick_overruns",
)


class Forecaster(Protocol):
    def update(self, obs: DeckObservation) -> None: ...
    def forecast(self, t_s: float) -> DeckForecast: ...
    @property
    def ready(self) -> bool: ...
    @property
    def model_name(self) -> str: ...


class ControllerSolution(Protocol):
    """What :meth:`Core._solve` reads from a solve (:class:`companion.pipeline.mpc.MpcSolution` has it all)."""

    @property
    def velocity_ned_m_s(self) -> np.ndarray: ...
    @property
    def yaw_rate_rad_s(self) -> float: ...
    @property
    def status(self) -> str: ...
    @property
    def j1(self) -> float: ...
    @property
    def j2(self) -> float: ...
    @property
    def iterations(self) -> int: ...
    @property
    def fallback_reason(self) -> str | None: ...


class Controller(Protocol):
    """The landing controller (:func:`companion.pipeline.mpc.make_controller`): one solve per MPC tick with the
    12-state of paper eq. 13 (NED), the typed reference, the deck tilt over the horizon from ``t_s`` (None when
    no ready forecast or not landing), whether landing is requested, the tick time ``t_s`` (s) and the time the
    state was measured ``state_t_s`` (s).  ``reset`` forgets all history (warm start, setpoints sent, disturbance
    estimate); the core calls it when a new landing attempt starts."""

    def reset(self) -> None: ...
    def solve(self, state: np.ndarray, reference: MpcReference, deck: DeckTilt | None, landing: bool,
              t_s: float | None = None, state_t_s: float | None = None) -> ControllerSolution: ...
    def sent(self, setpoint: Setpoint) -> None:
        """The setpoint that left the core after this tick's solve, past the safety filter (speed limits, deck
        box): what the vehicle really got, for the controller's history of commands (dead-time prediction and
        disturbance estimate)."""
        ...


@dataclass(frozen=True)
class CoreInputs:
    """Inputs of one tick.  ``deck_poses``: every deck pose measured since the previous tick, oldest first.
    ``command``: operator command (``start``/``abort``) or None."""

    vehicle: VehicleState | None
    fc: FlightControllerStatus | None
    deck_poses: tuple[DeckPose, ...] = ()
    command: str | None = None
    deadman_tripped: bool = False
    audit_ok: bool = True


@dataclass(frozen=True)
class CoreOutputs:
    """Result of one tick: the setpoint to send (None = send nothing), autopilot actions, the phase, events and
    one flight-record row."""

    setpoint: Setpoint | None
    actions: tuple[Action, ...]
    phase: str
    events: tuple[str, ...]
    record: dict[str, Any] = field(default_factory=dict)
    forecast: DeckForecast | None = None


def _finite_tilts(forecast: DeckForecast) -> bool:
    return bool(np.all(np.isfinite(forecast.roll_rad)) and np.all(np.isfinite(forecast.pitch_rad)))


def vehicle_state_vector(v: VehicleState) -> np.ndarray:
    """The MPC state (12,) of paper eq. 13 from telemetry: per axis [position, velocity, acceleration] in NED and
    heading [ψ, ψ̇, ψ̈] (ψ̈ not measured: 0)."""
    p, vel, acc = v.position_ned_m, v.velocity_ned_m_s, v.acceleration_ned_m_s2
    return np.array([p[0], vel[0], acc[0], p[1], vel[1], acc[1], p[2], vel[2], acc[2],
                     v.yaw_rad, v.yaw_rate_rad_s, 0.0], dtype=float)


class Core:
    """Per-tick decision.  Construct with :meth:`from_config` (real forecaster and controller) or inject them."""

    def __init__(self, cfg, forecaster: Forecaster, controller: Controller, autostart: bool = False,
                 clock_for_solve=None):
        self.cfg = cfg
        self.forecaster = forecaster
        self.controller = controller
        self.mission = Mission(cfg.mission, cfg.safety, autostart=autostart or cfg.mission.autostart,
                               arm_allowed=cfg.autopilot.arm_in_daemon, camera=camera_view(cfg.camera))
        self._solve_clock = clock_for_solve
        self._controller_attempt: int | None = None
        self.last_pose: DeckPose | None = None
        self.observations = 0
        self.ticks = 0
        self.mpc_fallbacks = 0
        self._pad_filt: np.ndarray | None = None
        self._pad_filt_t: float | None = None
        self.tick_late_ms = 0.0
        self.tick_overruns = 0
        self.forecast_ready_since_s: float | None = None
        self.forecast_first_ready_s: float | None = None
        self._ready_prev = False
        self.landing_mode_latch = LandingModeLatch(cfg.forecast.landing_mode_dwell_s)
        fc = cfg.forecast
        self.track = ForecastTrackGuard(fc.track_lag_s, fc.track_tolerance_rad, fc.track_recover_s)
        self._mode_prev = ""
        m = cfg.mission
        self.heave = HeaveTrack(m.heave_fit_window_s, m.heave_extrapolation_max_s) if m.heave_fit_window_s > 0 \
            else None

    @classmethod
    def from_config(cls, cfg, autostart: bool = False, clock_for_solve=None, forecaster: Forecaster | None = None) -> "Core":
        """Build with the configured controller (``make_controller``) and ``forecaster`` (default: the configured
        one, ``make_forecaster``; the loops pass a :mod:`companion.forecast_driver` driver)."""
        from companion.pipeline.forecaster import make_forecaster
        from companion.pipeline.mpc import make_controller

        if forecaster is None:
            forecaster = make_forecaster(cfg.forecast)
        return cls(cfg, forecaster, make_controller(cfg.mpc), autostart=autostart,
                   clock_for_solve=clock_for_solve)

    # ------------------------------------------------------------------
    def _pad_reference(self, pose: DeckPose, t_s: float) -> np.ndarray:
        """Pad position for the reference: x/y low-passed (τ = reference_filter_tau_s, vision noise), z raw
        (heave must not lag)."""
        p = np.asarray(pose.position_ned_m, dtype=float)
        tau = self.cfg.mission.reference_filter_tau_s
        if self._pad_filt is None or tau <= 0 or self._pad_filt_t is None:
            self._pad_filt = p.copy()
        else:
            dt = max(0.0, pose.t_s - self._pad_filt_t)
            k = 1.0 - math.exp(-dt / tau) if dt > 0 else 0.0
            self._pad_filt[:2] += k * (p[:2] - self._pad_filt[:2])
            self._pad_filt[2] = p[2]
        self._pad_filt_t = pose.t_s
        return self._pad_filt.copy()

    def step(self, inputs: CoreInputs, t_s: float) -> CoreOutputs:
        self.ticks += 1
        events: list[str] = []
        new_obs = 0
        for pose in inputs.deck_poses:
            if not (math.isfinite(pose.t_s) and math.isfinite(pose.roll_rad) and math.isfinite(pose.pitch_rad)
                    and all(math.isfinite(c) for c in pose.position_ned_m)):
                continue
            if self.last_pose is not None and pose.t_s <= self.last_pose.t_s:
                continue
            self.forecaster.update(DeckObservation(pose.t_s, pose.roll_rad, pose.pitch_rad, pose.position_ned_m[2]))
            self._pad_reference(pose, t_s)
            if self.heave is not None:
                self.heave.update(pose.t_s, pose.position_ned_m[2])
            ev = self.track.observe(pose.t_s, pose.roll_rad, pose.pitch_rad)
            if ev:
                events.append(ev)
            self.last_pose = pose
            self.observations += 1
            new_obs += 1

        forecast: DeckForecast | None = None
        if self.observations > 0:
            try:
                forecast = self.forecaster.forecast(t_s)
            except LookupError:
                forecast = None  # a threaded forecaster has not produced its first forecast yet
            except Exception as exc:  # a forecaster bug must not stop the loop
                events.append(f"forecaster error: {exc!r}")
        ready = bool(forecast is not None and forecast.ready and self.forecaster.ready)
        if ready and t_s - forecast.t0_s > FORECAST_MAX_AGE_S:
            ready = False  # a forecast computed too long ago (threaded forecaster busy or starved): not usable
        if forecast is not None and _finite_tilts(forecast):
            self.track.offer(forecast.t0_s, forecast.step_s, forecast.roll_rad, forecast.pitch_rad)
        off_track = self.track.tripped
        if off_track:
            ready = False  # the forecast does not follow the deck: neither readiness nor a landing mode (J2 off)
        if ready and not self._ready_prev:
            self.forecast_ready_since_s = t_s  # start of the current (or, once lapsed, the last) ready streak
            if self.forecast_first_ready_s is None:
                self.forecast_first_ready_s = t_s
            events.append("forecast ready")
        elif not ready and self._ready_prev:
            events.append("forecast no longer ready")
        self._ready_prev = ready
        # the measured landing mode, through the hysteresis; a stale forecast counts as none
        usable = forecast is not None and t_s - forecast.t0_s <= FORECAST_MAX_AGE_S
        measured = usable and bool(getattr(forecast, "quality_measured", False)) and bool(forecast.landing_mode)
        mode, why = self.landing_mode_latch.update(t_s, forecast.landing_mode if measured else "",
                                                   forecast.landing_mode_reason if measured else "")
        suspended = ""
        if off_track:
            measured = False  # no predicted window, no trusted horizon
            if mode in ("forecast", "window"):
                # the modes that land on the forecast are suspended while it is off track (the latch keeps the
                # measured one for later); tilt_agnostic and abort do not use the forecast and stay
                suspended = "forecast off track"
        elif measured and mode == "forecast" and \
                float(forecast.trusted_horizon_s) < self.cfg.forecast.touchdown_horizon_s:
            # The latch holds a mode for landing_mode_dwell_s after its figures changed; J2 in mode forecast sees the
            # deck only over the current trusted horizon, and one shorter than the touchdown's leaves the descent
            # through the barrier unseen (a blind dive with "J2 on"; extreme seed 1: 27°): suspended until the
            # figures support it again or the latch changes the mode.
            suspended = (f"forecast trusted to {float(forecast.trusted_horizon_s):g} s < touchdown horizon "
                         f"{self.cfg.forecast.touchdown_horizon_s:g} s")
        if suspended:
            mode, why = "", suspended
        if mode != self._mode_prev:
            events.append(f"landing mode {mode}: {why}" if mode else
                          f"landing mode suspended: {suspended}" if suspended else "landing mode not measured")
            self._mode_prev = mode

        vehicle = inputs.vehicle
        if vehicle is not None and t_s - vehicle.t_s > VEHICLE_MAX_AGE_S:
            events.append(f"vehicle state stale ({t_s - vehicle.t_s:.2f} s)")
            vehicle = None

        pose = self.last_pose
        fresh = pose is not None and (t_s - pose.t_s) <= self.cfg.mission.deck_pose_max_age_s
        pad_pose = None
        if pose is not None and self._pad_filt is not None:
            pad_pose = DeckPose(pose.t_s, tuple(float(c) for c in self._pad_filt), pose.roll_rad, pose.pitch_rad,
                                pose.yaw_rad, pose.tilt_rad)
        deck_z = None
        if forecast is not None and forecast.heave_m is not None and ready and len(forecast.heave_m) > 0 \
                and np.isfinite(forecast.heave_m[0]):
            deck_z = float(forecast.heave_m[0])
        elif self.heave is not None and self.mission.phase in (Phase.LAND, Phase.TOUCHDOWN):
            # No heave in the forecast: while landing the deck height now comes from the heave track (the pad's z
            # moved on with the deck's fitted motion, also while the tag is out of view); None keeps the last pose's z.
            deck_z = self.heave.at(t_s)
        # the deck's vertical velocity serves only the touchdown confirmation: no heave fit outside LAND
        deck_vz = self.heave.rate(t_s) if self.heave is not None and fresh \
            and self.mission.phase in (Phase.LAND, Phase.TOUCHDOWN) else None
        decision = self.mission.update(
            MissionInputs(vehicle, inputs.fc, pad_pose, fresh, ready, inputs.command, inputs.deadman_tripped,
                          inputs.audit_ok, deck_z, mode, why, self._window_now(forecast, measured),
                          float(forecast.trusted_horizon_s) if measured else 0.0, deck_vz), t_s)
        events.extend(decision.events)

        sp: Setpoint | None = None
        mpc_row: dict[str, Any] = {"mpc_status": "", "mpc_j1": "", "mpc_j2": "", "mpc_iterations": "",
                                   "mpc_solve_ms": "", "mpc_fallback": ""}
        flags: tuple[str, ...] = ()
        if decision.mode == "mpc" and vehicle is not None:
            sp, mpc_row, ev = self._solve(vehicle, decision, forecast if usable else None, ready, t_s)
            events.extend(ev)
            if sp is not None and decision.vertical_velocity_m_s is not None:
                # the mission's contact press replaces the MPC's vz (x/y and yaw stay the MPC's)
                v = sp.velocity_ned_m_s
                sp = dataclasses.replace(sp, velocity_ned_m_s=(v[0], v[1], float(decision.vertical_velocity_m_s)))
        elif decision.mode == "velocity":
            sp = Setpoint(t_s, decision.velocity_ned_m_s, decision.yaw_rate_rad_s)
        if sp is not None:
            lim = limit_setpoint(sp, self.cfg.safety)
            sp, flags = lim.setpoint, lim.flags
            if "nan" in flags:
                events.append("NaN guard: non-finite setpoint replaced by zero velocity")
            if vehicle is not None and pad_pose is not None:
                box = box_filter(sp, vehicle.position_ned_m, pad_pose.position_ned_m, self.cfg.safety)
                sp, flags = box.setpoint, flags + box.flags
            if decision.mode == "mpc":
                self.controller.sent(sp)

        record = self._record(t_s, vehicle, inputs.fc, pose, new_obs, decision, forecast, ready, sp, flags, mpc_row)
        return CoreOutputs(sp, tuple(Action(a) for a in decision.actions), decision.phase.value, tuple(events), record,
                           forecast)

    def _window_now(self, forecast: DeckForecast | None, measured: bool) -> bool:
        """The forecast predicts a landing window at the touchdown time and its predicted windows have been right
        often enough: measured precision at least forecast.window_min_precision over at least
        forecast.window_min_predicted_s of predicted windows (the evidence the landing mode ``window`` needs)."""
        if not measured or not forecast.window_now:
            return False
        fc = self.cfg.forecast
        need = max(1, int(math.ceil(fc.window_min_predicted_s / fc.quality_interval_s)))
        p = float(forecast.window_precision)
        return math.isfinite(p) and p >= fc.window_min_precision and int(forecast.window_predicted) >= need

    def _deck_for(self, decision, forecast: DeckForecast | None, ready: bool, t_s: float) -> DeckTilt | None:
        """The deck tilt MPC-NE gets this tick (None: no J2; while landing, MPC-NE then holds above its waiting
        region): "" — the ready forecast (no measured landing mode); ``forecast`` — the forecast, J2 over its
        trusted horizon;
        ``window`` / ``tilt_agnostic`` — J2's tilt weight off (trusted horizon 0; the forecast's heave kept for
        the z plan when there is one); ``hold`` — none."""
        if not decision.landing or decision.landing_mode == "hold":
            return None
        # A landing tick always gets a deck: without one MPC-NE holds above its waiting region, which below the
        # committed height is a climb away from the deck the descent is about to reach.
        how = decision.landing_mode
        if how == "" and forecast is not None and _finite_tilts(forecast):
            # J2 with the forecast: the ready one, or (a descent committed with J2 whose forecast lapsed near the
            # deck) its extrapolation
            return dataclasses.replace(DeckTilt.from_forecast(forecast, t_s), ready=True)
        if how == "forecast" and forecast is not None and _finite_tilts(forecast):
            # the measured landing mode (not the readiness threshold) allows J2, over the trusted horizon
            deck = DeckTilt.from_forecast(forecast, t_s, trusted_horizon_s=float(forecast.trusted_horizon_s))
            return dataclasses.replace(deck, ready=True)
        # window / tilt_agnostic / committed, or no usable forecast: J2's tilt weight off (trusted horizon 0), the
        # forecast's heave kept for the z plan when there is one
        if forecast is not None:
            deck = DeckTilt.from_forecast(forecast, t_s, trusted_horizon_s=0.0)
            if np.all(np.isfinite(deck.roll_rad)) and np.all(np.isfinite(deck.pitch_rad)):
                return dataclasses.replace(deck, ready=True)
        zeros = np.zeros(101)
        return DeckTilt(0.01, zeros, zeros, True, None, 0.0)

    def _solve(self, vehicle: VehicleState, decision, forecast: DeckForecast | None, ready: bool, t_s: float):
        events: list[str] = []
        state = vehicle_state_vector(vehicle)
        row: dict[str, Any] = {"mpc_status": "", "mpc_j1": "", "mpc_j2": "", "mpc_iterations": "", "mpc_solve_ms": "",
                               "mpc_fallback": ""}
        # Keep the heading error in (-π, π] so the quadratic heading axis never turns the long way round.
        heading_ref = state[9] + math.remainder(decision.heading_rad - state[9], 2.0 * math.pi)
        reference = MpcReference(np.asarray(decision.reference_ned_m, dtype=float), float(heading_ref),
                                 float(decision.deck_z_ned_m), committed=bool(decision.committed))
        deck = self._deck_for(decision, forecast, ready, t_s)
        if deck is not None and deck.heave_m is None and self.heave is not None:
            # The deck's motion over the horizon from the heave track (the MPC plans z relative to it).
            heave = self.heave.predict(t_s + deck.step_s * np.arange(np.asarray(deck.roll_rad).size))
            if heave is not None:
                deck = dataclasses.replace(deck, heave_m=heave)
        t0 = self._solve_clock() if self._solve_clock else None
        try:
            landing = bool(decision.landing and deck is not None)
            if decision.attempt != self._controller_attempt:
                self.controller.reset()  # a new attempt: no warm start, setpoint history or disturbance carried over
                self._controller_attempt = decision.attempt
            sol = self.controller.solve(state, reference, deck, landing, t_s=t_s, state_t_s=vehicle.t_s)
            v = np.asarray(sol.velocity_ned_m_s, dtype=float)
            r = float(sol.yaw_rate_rad_s)
            if not (np.all(np.isfinite(v)) and math.isfinite(r)):
                raise FloatingPointError("non-finite MPC solution")
            sp = Setpoint(t_s, (float(v[0]), float(v[1]), float(v[2])), r)
            row.update(mpc_status=str(sol.status), mpc_j1=_num(sol.j1), mpc_j2=_num(sol.j2),
                       mpc_iterations=sol.iterations, mpc_fallback=sol.fallback_reason or "")
        except Exception as exc:
            self.mpc_fallbacks += 1
            events.append(f"MPC failed ({exc!r}): zero velocity")
            sp = Setpoint(t_s, (0.0, 0.0, 0.0), 0.0)
            row.update(mpc_status="exception", mpc_fallback=type(exc).__name__)
        if t0 is not None:
            row["mpc_solve_ms"] = round((self._solve_clock() - t0) * 1e3, 3)
        return sp, row, events

    def _record(self, t_s, vehicle, fc, pose, new_obs, decision, forecast, ready, sp, flags, mpc_row) -> dict[str, Any]:
        row: dict[str, Any] = {k: "" for k in RECORD_COLUMNS}
        row.update(t_s=round(t_s, 4), phase=decision.phase.value, phase_code=PHASE_CODES[decision.phase.value],
                   attempt=decision.attempt, deck_obs_new=new_obs, height_above_deck_m=_num(decision.height_above_deck_m))
        if vehicle is not None:
            row.update(fc_time_boot_ms=vehicle.fc_time_boot_ms if vehicle.fc_time_boot_ms is not None else "",
                       x_m=_num(vehicle.position_ned_m[0]), y_m=_num(vehicle.position_ned_m[1]),
                       z_m=_num(vehicle.position_ned_m[2]), vx_m_s=_num(vehicle.velocity_ned_m_s[0]),
                       vy_m_s=_num(vehicle.velocity_ned_m_s[1]), vz_m_s=_num(vehicle.velocity_ned_m_s[2]),
                       yaw_rad=_num(vehicle.yaw_rad), yaw_rate_rad_s=_num(vehicle.yaw_rate_rad_s))
        if fc is not None:
            row.update(fc_armed=int(fc.armed), fc_mode=fc.flight_mode, fc_landed_state=fc.landed_state,
                       battery_fraction=_num(fc.battery_fraction), fc_thrust_fraction=_num(fc.thrust_fraction))
            if row["fc_time_boot_ms"] == "" and fc.fc_time_boot_ms is not None:
                row["fc_time_boot_ms"] = fc.fc_time_boot_ms
        if pose is not None:
            row.update(deck_t_s=round(pose.t_s, 4), deck_age_s=round(t_s - pose.t_s, 4),
                       deck_x_m=_num(pose.position_ned_m[0]), deck_y_m=_num(pose.position_ned_m[1]),
                       deck_z_m=_num(pose.position_ned_m[2]), deck_roll_rad=_num(pose.roll_rad),
                       deck_pitch_rad=_num(pose.pitch_rad), deck_tilt_rad=_num(pose.tilt_rad))
        row["forecast_ready"] = int(ready)
        if forecast is not None and len(forecast.roll_rad) > 0:
            tilt = forecast.tilt_rad
            lag = max(0.0, t_s - forecast.t0_s)
            k0 = min(len(tilt) - 1, int(round(lag / forecast.step_s))) if forecast.step_s > 0 else 0
            k1 = min(len(tilt) - 1, int(round((1.0 + lag) / forecast.step_s))) if forecast.step_s > 0 else len(tilt) - 1
            row.update(forecast_model=forecast.model or getattr(self.forecaster, "model_name", ""),
                       forecast_tilt_now_rad=_num(tilt[k0]), forecast_tilt_min_rad=_num(float(np.min(tilt[k0:]))),
                       forecast_tilt_1s_rad=_num(tilt[k1]), forecast_mode=self.landing_mode_latch.mode,
                       forecast_trusted_horizon_s=_num(forecast.trusted_horizon_s),
                       forecast_window_now=int(forecast.window_now))
        row.update(forecast_track_err_rad=_num(self.track.last_error_rad), forecast_off_track=int(self.track.tripped))
        if decision.reference_ned_m is not None:
            row.update(ref_x_m=_num(decision.reference_ned_m[0]), ref_y_m=_num(decision.reference_ned_m[1]),
                       ref_z_m=_num(decision.reference_ned_m[2]),
                       deck_z_ref_m=_num(decision.deck_z_ned_m) if decision.deck_z_ned_m is not None else "",
                       landing_j2=int(decision.landing), landing_how=decision.landing_mode,
                       landing_committed=int(decision.committed))
        row.update(mpc_row)
        row["sp_sent"] = int(sp is not None)
        if sp is not None:
            row.update(sp_vx_m_s=_num(sp.velocity_ned_m_s[0]), sp_vy_m_s=_num(sp.velocity_ned_m_s[1]),
                       sp_vz_m_s=_num(sp.velocity_ned_m_s[2]), sp_yaw_rate_rad_s=_num(sp.yaw_rate_rad_s))
        row["safety_flags"] = "|".join(flags)
        row["actions"] = "|".join(Action(a).value for a in decision.actions)
        row["tick_late_ms"] = round(self.tick_late_ms, 3)
        row["tick_overruns"] = self.tick_overruns
        return row

    # ------------------------------------------------------------------ summary
    def touchdown_summary(self) -> dict[str, Any] | None:
        """Touchdown figures as the mission saw them (the SITL's own touchdown record is the ground truth)."""
        td = self.mission.touchdown
        if td is None:
            return None
        since = (td.t_s - self.forecast_ready_since_s) if self.forecast_ready_since_s is not None else float("nan")
        first = (td.t_s - self.forecast_first_ready_s) if self.forecast_first_ready_s is not None else float("nan")
        return {"t_s": td.t_s, "reason": td.reason, "height_above_deck_m": td.height_above_deck_m,
                "sink_m_s": td.sink_m_s, "offset_m": td.offset_m, "time_since_ready_s": since,
                "time_since_first_ready_s": first,
                "deck_tilt_rad": self.last_pose.tilt_rad if self.last_pose is not None else float("nan")}

    @property
    def phase(self) -> Phase:
        return self.mission.phase


def _num(x: float) -> float | str:
    """A float for the CSV: rounded, empty cell for NaN/inf (PlotJuggler shows a gap)."""
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return ""
    return round(xf, 6) if math.isfinite(xf) else ""
