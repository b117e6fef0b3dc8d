"""The SITL ``World`` (:mod:`sitl.world`) as a :class:`companion.vehicle_port.VehiclePort`, in lockstep.

The world is advanced by its owner (``world.step(dt)``); the port reads the world's true state as telemetry
(stamped on the simulation clock, ``fc_time_boot_ms`` = simulation milliseconds), sends setpoints as
SET_POSITION_TARGET_LOCAL_NED (velocity + yaw rate, type_mask 0x05C7) and actions as the MAV_CMDs the real
adapter sends, answered with the stub's MAV_RESULT.  ``sitl`` never imports ``companion``: the glue lives here.
"""

from __future__ import annotations

from companion.messages import FlightControllerStatus, Setpoint, VehicleState
from companion.vehicle_port import Action, ActionResult, VehicleSnapshot

MAV_RESULT_ACCEPTED = 0


class WorldPort:
    def __init__(self, world):
        self.world = world

    def snapshot(self) -> VehicleSnapshot:
        v = self.world.vehicle_state
        t = v.t_s
        boot_ms = int(round(t * 1000))
        vs = VehicleState(t, v.position_ned_m, v.velocity_ned_m_s, v.acceleration_ned_m_s2, v.quaternion,
                          v.body_rates_rad_s[2], boot_ms)
        fc = FlightControllerStatus(t, v.armed, v.mode, v.landed_state, v.battery_remaining, True,
                                    float(v.thrust_ratio), boot_ms)
        return VehicleSnapshot(vs, fc)

    def apply_setpoint(self, sp: Setpoint) -> None:
        if not sp.is_finite():
            raise ValueError("refusing to send a non-finite setpoint")
        self.world.send_velocity_ned(sp.velocity_ned_m_s, sp.yaw_rate_rad_s)

    def perform(self, action: Action, force: bool = False) -> ActionResult:
        action = Action(action)
        w = self.world
        if action is Action.ARM:
            result = w.arm()
        elif action is Action.DISARM:
            result = w.disarm(force=force)
        elif action is Action.START_OFFBOARD:
            result = w.set_mode("OFFBOARD")
        else:
            result = w.hold()
        return ActionResult(action, result == MAV_RESULT_ACCEPTED, f"MAV_RESULT {result}")
