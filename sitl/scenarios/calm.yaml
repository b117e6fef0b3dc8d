# Calm sea: the harsh sea's shape at 0.08 rad maximum tilt, a fifth of its heave, light wind.
name: calm
description: calm sea (max tilt ~4.6 deg), light wind, clean camera
seed: 0
duration_s: 300
sea: {model: calm, heave_scale: 1.0}
wind: {mean_m_s: 2.0, from_deg: 270, gust_std_m_s: 0.5, gust_tau_s: 3.0}
start: {on_deck: true, position_ned_m: [0.0, 0.0, 0.0], yaw_deg: 0}
camera: {width_px: 1280, height_px: 720, fx_px: 900, fy_px: 900, cx_px: 639.5, cy_px: 359.5, fps: 30,
         jitter_s: 0.002, latency_s: 0.03, noise_std: 1.0}
# Set up for sea: offboard loss -> Hold.  PX4's default (0, Position) resolves to Return without RC (the preflight
# audit refuses it: the launch point is water).
params: {COM_OBL_RC_ACT: 5}
