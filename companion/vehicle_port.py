"""The synchronous vehicle interface every control loop flies through (DESIGN.md §1, §6).

One tick of any loop — the real-time daemon, the lockstep simulation, the dry-run, the test harness — is run by
:class:`companion.runner.TickRunner` against a :class:`VehiclePort`:

- :meth:`VehiclePort.snapshot` — the newest vehicle state (world NED) and flight-controller status, with the times
  they describe (``t_s``, seconds on the loop's clock); either may be None before the first message;
- :meth:`VehiclePort.apply_setpoint` — command a NED velocity + yaw-rate setpoint now (raises ``ValueError`` for
  a non-finite one: a NaN never reaches the vehicle);
- :meth:`VehiclePort.perform` — perform an :class:`Action` and return its :class:`ActionResult` (accepted or not,
  and why).  It may block until the autopilot acknowledges (MAVLink COMMAND_ACK); the daemon therefore performs
  actions on their own worker thread.

Implementations: :class:`companion.adapters.autopilot.MavsdkAutopilot` (PX4 over MAVLink, the synchronous side of
its asyncio façade), :class:`companion.adapters.sitl_world.WorldPort` (the SITL ``World`` in lockstep),
:class:`companion.adapters.autopilot.FakeAutopilot` (unit tests) and
:class:`companion.adapters.replay.ReplayPort` (the dry-run: recorded state, setpoints recorded, not sent).
``tests/test_vehicle_port_contract.py`` runs all four through the same sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from companion.messages import FlightControllerStatus, Setpoint, VehicleState


class Action(str, Enum):
    """What the mission asks of the autopilot.  A ``str`` enum: ``Action.ARM == "arm"``.

    - ARM: MAV_CMD_COMPONENT_ARM_DISARM param1 = 1;
    - START_OFFBOARD: MAV_CMD_DO_SET_MODE into PX4 OFFBOARD (PX4 accepts only after a setpoint stream);
    - DISARM: MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (forced per ``autopilot.force_disarm_on_touchdown``);
    - HAND_BACK: zero velocity, then offboard stop into PX4 Hold (AUTO.LOITER).
    """

    ARM = "arm"
    START_OFFBOARD = "start_offboard"
    DISARM = "disarm"
    HAND_BACK = "hand_back"


@dataclass(frozen=True)
class ActionResult:
    """The autopilot's answer to one action: ``accepted`` (MAV_RESULT_ACCEPTED or its equivalent) and a short
    ``detail`` (the result code or the exception) for the event log."""

    action: Action
    accepted: bool
    detail: str = ""


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the port knows now: the newest vehicle state and FC status (None until the first one arrived)."""

    vehicle: VehicleState | None
    fc: FlightControllerStatus | None


class VehiclePort(Protocol):
    def snapshot(self) -> VehicleSnapshot: ...
    def apply_setpoint(self, sp: Setpoint) -> None: ...
    def perform(self, action: Action, force: bool = False) -> ActionResult: ...
