# A poor radio: 10 % packet loss and 80 ms one-way latency all the time, plus 250 ms extra latency 60-70 s.
name: degraded-link
description: calm sea; lossy, laggy MAVLink link
seed: 0
duration_s: 180
sea: {model: calm}
link: {packet_loss: 0.1, latency_s: 0.08}
# Set up for sea: offboard loss -> Hold.  PX4's default (0, Position) resolves to Return without RC (the preflight
# audit refuses it: the launch point is water).
params: {COM_OBL_RC_ACT: 5}
events:
  - {t_s: 60.0, type: latency, duration_s: 10.0, latency_s: 0.25}
