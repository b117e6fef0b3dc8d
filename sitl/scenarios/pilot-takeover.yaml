# Fault: the pilot flips the mode switch to Position at t = 60 s (the daemon must stand down at once).
name: pilot-takeover
description: paper-harsh sea; pilot takes over (POSCTL) at 60 s
seed: 0
duration_s: 180
sea: {model: paper-harsh, max_tilt_deg: 28.65}
wind: {mean_m_s: 6.0, from_deg: 250, gust_std_m_s: 1.5}
# Set up for sea: offboard loss -> Hold.  PX4's default (0, Position) resolves to Return without RC (the preflight
# audit refuses it: the launch point is water).
params: {COM_OBL_RC_ACT: 5}
events:
  - {t_s: 60.0, type: pilot_takeover, mode: POSCTL}
