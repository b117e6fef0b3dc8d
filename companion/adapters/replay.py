"""The dry-run's vehicle port: a recorded flight played back, commanding nothing.

:class:`ReplayPort` reports the recorded vehicle state (the newest telemetry sample at or before the replay time;
without telemetry the camera is taken as level and still at the NED origin, DESIGN.md §8) and the recorded
flight-controller status when the record has it (``ticks.csv`` of a flight record).  Setpoints are checked (a
non-finite one raises, as every port does) and recorded in :attr:`setpoints` instead of being sent; actions are
recorded in :attr:`actions` and acknowledged.

Without a recorded FC status the port keeps one that follows the actions it acknowledges, with PX4's rules:
arming is accepted, a disarm in the air only when forced, OFFBOARD only after a setpoint stream (at least
``MIN_STREAM_SETPOINTS`` setpoints over the last ``OFFBOARD_STREAM_S`` s), hand-back switches to HOLD.  Its
initial status (``initial_fc``) defaults to a vehicle flying under the pilot (armed, POSCTL, in air): the
situation in which a recorded video was taken and the daemon would have started its mission.

The replay time is advanced by the owner (:meth:`advance_to`), as a simulator is stepped.
"""

from __future__ import annotations

import bisect
from dataclasses import replace
from typing import Sequence

from companion.messages import FlightControllerStatus, Setpoint, VehicleState
from companion.vehicle_port import Action, ActionResult, VehicleSnapshot

#: PX4 accepts OFFBOARD after a setpoint stream of about a second (COM_OF_LOSS_T-style check, > 2 Hz).
OFFBOARD_STREAM_S = 0.8
MIN_STREAM_SETPOINTS = 3
#: EXTENDED_SYS_STATE.landed_state values.
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2

FLYING_UNDER_PILOT = FlightControllerStatus(0.0, True, "POSCTL", MAV_LANDED_STATE_IN_AIR)


class ReplayPort:
    def __init__(self, states: Sequence[VehicleState] | None = None,
                 fc_records: Sequence[FlightControllerStatus] | None = None,
                 initial_fc: FlightControllerStatus = FLYING_UNDER_PILOT, t0_s: float | None = None):
        self.states = list(states or ())
        self._state_t = [s.t_s for s in self.states]
        self.fc_records = list(fc_records or ())
        self._fc_t = [f.t_s for f in self.fc_records]
        if t0_s is None:
            t0_s = self.states[0].t_s if self.states else 0.0
        self.t_s = float(t0_s)
        self._fc = replace(initial_fc, t_s=self.t_s)
        self.setpoints: list[Setpoint] = []
        self.actions: list[tuple[float, ActionResult]] = []
        self._stream_t: list[float] = []

    def advance_to(self, t_s: float) -> None:
        self.t_s = max(self.t_s, float(t_s))

    # ------------------------------------------------------------------ the vehicle port
    def snapshot(self) -> VehicleSnapshot:
        t = self.t_s
        if self.states:
            i = bisect.bisect_right(self._state_t, t + 1e-9)
            vehicle = self.states[i - 1] if i > 0 else None
        else:
            vehicle = VehicleState(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if self.fc_records:
            i = bisect.bisect_right(self._fc_t, t + 1e-9)
            fc = self.fc_records[i - 1] if i > 0 else None
        else:
            fc = replace(self._fc, t_s=t)
        return VehicleSnapshot(vehicle, fc)

    def apply_setpoint(self, sp: Setpoint) -> None:
        if not sp.is_finite():
            raise ValueError("refusing a non-finite setpoint")
        self.setpoints.append(sp)
        self._stream_t = [x for x in self._stream_t if self.t_s - x <= 1.0] + [self.t_s]

    def perform(self, action: Action, force: bool = False) -> ActionResult:
        action = Action(action)
        fc = self._fc
        ok, detail = True, "replay: acknowledged"
        if action is Action.ARM:
            fc = replace(fc, armed=True)
        elif action is Action.DISARM:
            ok = force or fc.landed_state == MAV_LANDED_STATE_ON_GROUND
            if ok:
                fc = replace(fc, armed=False)
            else:
                detail = "replay: disarm refused in the air (not forced)"
        elif action is Action.START_OFFBOARD:
            streamed = len(self._stream_t) >= MIN_STREAM_SETPOINTS and self.t_s - self._stream_t[0] >= OFFBOARD_STREAM_S
            ok = fc.armed and streamed
            if ok:
                fc = replace(fc, flight_mode="OFFBOARD")
            else:
                detail = "replay: offboard refused (" + ("not armed" if not fc.armed else "no setpoint stream") + ")"
        else:
            fc = replace(fc, flight_mode="HOLD")
        self._fc = fc
        result = ActionResult(action, bool(ok), detail)
        self.actions.append((self.t_s, result))
        return result
