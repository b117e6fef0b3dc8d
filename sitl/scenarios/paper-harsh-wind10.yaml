# The paper's harsh sea (as paper-harsh) with 10 m/s mean wind, 2 m/s gusts and the normal camera: the wind
# envelope (search, hold and re-acquisition in a strong crosswind) without extreme's sea and degraded camera.
name: paper-harsh-wind10
description: paper harsh multi-sine deck (tilt up to 0.5 rad), 10 m/s wind with 2 m/s gusts, normal camera
seed: 0
duration_s: 600
sea:
  model: paper-harsh
  max_tilt_deg: 28.65
  heave_scale: 1.0
  drift: {period_s: 400.0, freq_fraction: 0.02, amp_fraction: 0.1}
wind: {mean_m_s: 10.0, from_deg: 250, gust_std_m_s: 2.0, gust_tau_s: 2.5, max_m_s: 12.0}
# Airframe as in paper-harsh: PX4's controller with the drag of a real ~1.5 kg quadrotor.
vehicle: {drag_lin_1_s: 0.35}
# Set up for sea: offboard loss -> Hold (PX4's default resolves to Return without RC; the preflight audit refuses it).
params: {COM_OBL_RC_ACT: 5}
start: {on_deck: true, position_ned_m: [0.0, 0.0, 0.0], yaw_deg: 0}
camera: {width_px: 1280, height_px: 720, fx_px: 900, fy_px: 900, cx_px: 639.5, cy_px: 359.5, fps: 30,
         jitter_s: 0.003, latency_s: 0.04, noise_std: 2.0, blur_px: 0.0}
