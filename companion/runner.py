"""The tick runner: one control tick over one vehicle interface, for every loop (DESIGN.md §1).

The loop exists once.  Its map:

================================  =====================================================================
``TickRunner.tick``               snapshot of the vehicle (``VehiclePort.snapshot``), pose intake (the
                                  deck poses measured since the last tick), ``Core.step``, the setpoint
                                  (``VehiclePort.apply_setpoint``, never while the deadman has acted),
                                  action dispatch, the flight-record row (+ the snapshot's telemetry when
                                  the port has no telemetry listener), phase bookkeeping
``TickRunner.perform``            the one action dispatch: ``hand_back`` first commands zero velocity,
                                  ``disarm`` is forced per ``autopilot.force_disarm_on_touchdown``; the
                                  typed result is logged
``TickRunner.exit_reason``        the exit rule: a terminal phase (or STAND_DOWN when nothing can
                                  restart the mission) held for ``linger_s``, or ``max_duration_s``
``TickRunner.summary``            the run summary (``summary.json``): phases and their durations,
                                  touchdown as the mission saw it, loop counters
``landing_report``                the landing report (one shape): the summary + the simulator's
                                  touchdown record (ground truth)
================================  =====================================================================

Callers: the daemon (:mod:`companion.orchestrator`: deadlines, threads, signals, deadman, watchdog — it runs
``tick`` on its core worker thread and ``perform`` on an action thread), ``companion sim --lockstep``
(:func:`companion.commands.sim.run_lockstep`, :class:`companion.adapters.sitl_world.WorldPort`), ``companion
dry-run`` (:mod:`companion.commands.dry_run`, :class:`companion.adapters.replay.ReplayPort`) and the test
harness (``tests/test_mission_harness.py``, :class:`companion.adapters.autopilot.FakeAutopilot`).

Clock-free like the core: every time comes in with :class:`TickInputs` (the caller's clock, seconds); only the
core's step duration is measured (``step_clock``, a figure for the summary).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

from companion.core import Core, CoreInputs, CoreOutputs
from companion.messages import DeckPose, Setpoint
from companion.mission import TERMINAL, Phase
from companion.vehicle_port import Action, ActionResult, VehiclePort, VehicleSnapshot


@dataclass(frozen=True)
class TickInputs:
    """One tick's inputs besides the vehicle: the tick time ``t_s`` (loop clock, s), the deck poses measured since
    the previous tick (oldest first), the operator command (``start``/``abort``) or None, whether the deadman has
    acted, the preflight audit verdict, and how late the tick is (s) with the overruns so far (recorded)."""

    t_s: float
    deck_poses: tuple[DeckPose, ...] = ()
    command: str | None = None
    deadman_tripped: bool = False
    audit_ok: bool = True
    late_s: float = 0.0
    overruns: int = 0


@dataclass(frozen=True)
class TickResult:
    output: CoreOutputs
    snapshot: VehicleSnapshot
    sent: bool


@dataclass(frozen=True)
class Exit:
    """Why the loop should end: ``mission_over`` (a terminal phase) or a duration limit."""

    reason: str
    mission_over: bool


class TickRunner:
    """See the module docstring.  ``action_executor``: None performs actions inline after the tick's setpoint
    (lockstep, dry-run, harness); an executor (``submit``) performs them there (the daemon: an ACK may take
    seconds and must not delay the setpoint stream).  ``on_event(t_s, text)``: default writes to the recorder."""

    def __init__(self, cfg, core: Core, port: VehiclePort, recorder=None,
                 on_event: Callable[[float, str], None] | None = None, action_executor=None,
                 record_telemetry: bool = False, linger_s: float = 0.0, max_duration_s: float | None = None,
                 step_clock: Callable[[], float] = time.perf_counter):
        self.cfg = cfg
        self.core = core
        self.port = port
        self.rec = recorder
        self._on_event = on_event
        self.action_executor = action_executor
        self.record_telemetry = record_telemetry
        self.linger_s = linger_s
        self.max_duration_s = max_duration_s
        self._step_clock = step_clock
        self.ticks = 0
        self.setpoints_sent = 0
        self.send_errors = 0
        self.overruns = 0
        self.late_max_ms = 0.0
        self.step_ms_max = 0.0
        self.first_t_s: float | None = None
        self.last_t_s: float | None = None
        self.action_results: list[tuple[float, ActionResult]] = []
        self.pending_actions: list = []
        self._terminal_since: float | None = None
        self._last_telemetry_t: float | None = None

    # ------------------------------------------------------------------ events
    def event(self, t_s: float, text: str) -> None:
        if self._on_event is not None:
            self._on_event(t_s, text)
        elif self.rec is not None:
            self.rec.event(t_s, text)

    # ------------------------------------------------------------------ one tick
    def tick(self, inp: TickInputs) -> TickResult:
        t = inp.t_s
        self.ticks += 1
        if self.first_t_s is None:
            self.first_t_s = t
        self.last_t_s = t
        self.overruns = inp.overruns
        self.late_max_ms = max(self.late_max_ms, inp.late_s * 1e3)
        snap = self.port.snapshot()
        self.core.tick_late_ms = inp.late_s * 1e3
        self.core.tick_overruns = inp.overruns
        c0 = self._step_clock()
        out = self.core.step(CoreInputs(snap.vehicle, snap.fc, tuple(inp.deck_poses), inp.command,
                                        inp.deadman_tripped, inp.audit_ok), t)
        self.step_ms_max = max(self.step_ms_max, (self._step_clock() - c0) * 1e3)
        for e in out.events:
            self.event(t, e)
        sent = False
        if out.setpoint is not None and not inp.deadman_tripped:
            try:
                self.port.apply_setpoint(out.setpoint)
                self.setpoints_sent += 1
                sent = True
            except Exception as exc:
                self.send_errors += 1
                self.event(t, f"setpoint send failed: {exc!r}")
        if self.rec is not None:
            if self.record_telemetry and snap.vehicle is not None and snap.vehicle.t_s != self._last_telemetry_t:
                self.rec.telemetry(snap.vehicle)
                self._last_telemetry_t = snap.vehicle.t_s
            self.rec.row(out.record)
        for a in out.actions:
            if self.action_executor is None:
                self.perform(a, t)
            else:
                self.pending_actions = [f for f in self.pending_actions if not f.done()]
                self.pending_actions.append(self.action_executor.submit(self.perform, a, t))
        return TickResult(out, snap, sent)

    def perform(self, action: Action, t_s: float | None = None) -> ActionResult:
        """The one place an action reaches the vehicle (see the module docstring)."""
        action = Action(action)
        t = self.last_t_s if t_s is None else t_s
        self.event(t, f"action: {action.value}")
        if action is Action.HAND_BACK:
            try:  # PX4 must not keep flying the last velocity if the mode change is refused or slow
                self.port.apply_setpoint(Setpoint(t, (0.0, 0.0, 0.0), 0.0))
            except Exception as exc:
                self.event(t, f"zero setpoint before hand-back failed: {exc!r}")
        force = action is Action.DISARM and self.cfg.autopilot.force_disarm_on_touchdown
        try:
            result = self.port.perform(action, force)
        except Exception as exc:
            result = ActionResult(action, False, f"raised {exc!r}")
        self.action_results.append((t, result))
        self.event(t, f"action {action.value}: {'accepted' if result.accepted else 'NOT accepted'}"
                      + (f" ({result.detail})" if result.detail else ""))
        return result

    # ------------------------------------------------------------------ the exit rule
    def exit_reason(self, t_s: float, stand_down_final: bool) -> Exit | None:
        """End of the loop at ``t_s``: the mission is over when its phase is terminal (DONE, HANDED_BACK, FAILED),
        or STAND_DOWN when nothing can restart it (``stand_down_final``: no operator, or the deadman handed back),
        for ``linger_s`` (so the last action's answer is logged); or ``max_duration_s`` since the first tick."""
        phase = self.core.phase
        if phase in TERMINAL or (phase == Phase.STAND_DOWN and stand_down_final):
            if self._terminal_since is None:
                self._terminal_since = t_s
            if t_s - self._terminal_since >= self.linger_s:
                return Exit(f"mission ended in {phase.value}", True)
        else:
            self._terminal_since = None
        if self.max_duration_s is not None and self.first_t_s is not None \
                and t_s - self.first_t_s >= self.max_duration_s:
            return Exit(f"max duration {self.max_duration_s:g} s reached", False)
        return None

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        """The run summary (``summary.json``); the daemon adds its real-time counters (deadman, watchdog...)."""
        log = self.core.mission.phase_log
        t_end = self.last_t_s if self.last_t_s is not None else 0.0
        fc = self.core.forecaster
        return {
            "final_phase": self.core.phase.value,
            "phase_log": [[round(t, 3), p] for t, p in log],
            "phase_durations_s": phase_durations(log, t_end),
            "touchdown": self.core.touchdown_summary(),
            "attempts": self.core.mission.attempt,
            "ticks": self.ticks, "overruns": self.overruns, "late_max_ms": round(self.late_max_ms, 3),
            "step_ms_max": round(self.step_ms_max, 3), "setpoints_sent": self.setpoints_sent,
            "send_errors": self.send_errors, "deck_poses": self.core.observations,
            "mpc_fallbacks": self.core.mpc_fallbacks,
            "forecast_off_track_trips": self.core.track.trips,
            "forecaster_errors": getattr(fc, "errors", 0), "forecaster_dropped": getattr(fc, "dropped", 0),
            "actions": [[round(t, 3), r.action.value, r.accepted] for t, r in self.action_results],
        }


def phase_durations(phase_log: list[tuple[float, str]], t_end_s: float) -> dict[str, float]:
    """Seconds spent in each phase from the mission's phase log (entry times) up to ``t_end_s``."""
    out: dict[str, float] = {}
    for (t, p), nxt in zip(phase_log, phase_log[1:] + [(t_end_s, "")]):
        out[p] = out.get(p, 0.0) + max(0.0, nxt[0] - t)
    return {k: round(v, 3) for k, v in out.items()}


# ---------------------------------------------------------------------------------------------------- the report


def landing_report(summary: dict[str, Any], touchdowns: list[dict], scenario: str, mode: str,
                   run_dir: str | None) -> dict[str, Any]:
    """The landing report of a simulated flight (lockstep or real-time; one shape): the run summary plus the
    simulator's touchdown record (ground truth: deck tilt, sink speed relative to the deck, offset from the pad).

    ``{"scenario", "mode", "landed", "final_phase", "attempts", "phases": {phase: s}, "run_dir",
    "touchdown": {"tilt_deg", "sink_m_s", "offset_m", "time_since_first_ready_s", "time_since_ready_s", "success",
    "vehicle_deck_angle_deg",
    "detected_by_daemon", "contacts", "worst_tilt_deg"} | None, "loop": {"ticks", "overruns", "late_max_ms", "step_ms_max", "deadman_trips",
    "mpc_fallbacks"}, "forecast_off_track_trips"}`` (the times the forecast-tracking guard tripped).  Landed = the
    mission ended in DONE and the simulator saw a touchdown."""
    td_daemon = summary.get("touchdown") or {}
    report: dict[str, Any] = {
        "scenario": scenario, "mode": mode,
        "landed": summary.get("final_phase") == "DONE" and bool(touchdowns),
        "final_phase": summary.get("final_phase"), "attempts": summary.get("attempts"),
        "phases": summary.get("phase_durations_s", {}), "run_dir": run_dir, "touchdown": None,
        "loop": {k: summary.get(k, 0) for k in ("ticks", "overruns", "late_max_ms", "step_ms_max", "deadman_trips",
                                                "mpc_fallbacks")},
        "forecast_off_track_trips": summary.get("forecast_off_track_trips", 0),
    }
    if touchdowns:
        td = touchdowns[0]
        since = td_daemon.get("time_since_ready_s")          # from the start of the ready streak it landed in
        first = td_daemon.get("time_since_first_ready_s")    # from the first time the forecast was ready
        report["touchdown"] = {
            "tilt_deg": td["deck_tilt_deg"], "sink_m_s": td["sink_speed_m_s"], "offset_m": td["offset_m"],
            "time_since_ready_s": since if since is not None and math.isfinite(since) else None,
            "time_since_first_ready_s": first if first is not None and math.isfinite(first) else None,
            "success": td["success"], "vehicle_deck_angle_deg": td.get("vehicle_deck_angle_deg"),
            "detected_by_daemon": td_daemon.get("reason"),
            # every contact the simulator saw: a vehicle that lifted off after the first (its touchdown not
            # confirmed) and came down again shows here, and the worst contact decides a tip-over
            "contacts": len(touchdowns),
            "worst_tilt_deg": max(float(t["deck_tilt_deg"]) for t in touchdowns),
        }
    return report


def format_report(r: dict) -> str:
    lines = [f"landing report — scenario {r['scenario']} ({r['mode']}): {'LANDED' if r['landed'] else 'NOT LANDED'} "
             f"(final phase {r['final_phase']}, attempts {r['attempts']})"]
    td = r.get("touchdown")
    if td:
        since, first = td["time_since_ready_s"], td.get("time_since_first_ready_s")
        lines.append(f"  touchdown: deck tilt {td['tilt_deg']:.2f} deg ({'< 20 deg: success' if td['success'] else '>= 20 deg'}), "
                     f"sink {td['sink_m_s']:.2f} m/s, offset {td['offset_m']:.3f} m, "
                     f"{'%.1f s' % first if first is not None else 'n/a'} after the forecast was first ready "
                     f"({'%.1f s' % since if since is not None else 'n/a'} into the ready streak it landed in)")
        if td.get("contacts", 1) > 1:
            lines.append(f"  WARNING: {td['contacts']} contacts with the deck (the vehicle lifted off after the first); "
                         f"the worst at {td['worst_tilt_deg']:.1f} deg")
    phases = r.get("phases") or {}
    if phases:
        lines.append("  phases: " + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    loop = r.get("loop") or {}
    lines.append(f"  control loop: {loop.get('ticks')} ticks, {loop.get('overruns')} overruns, "
                 f"max late {loop.get('late_max_ms')} ms, deadman trips {loop.get('deadman_trips')}")
    lines.append(f"  record: {r['run_dir']}")
    return "\n".join(lines)
