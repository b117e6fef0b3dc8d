# The paper's harsh sea (Gupta et al. RA-L 2022 §IV): 4 roll + 5 pitch modes, tilt up to 0.5 rad, heave 0.28 m,
# a slowly drifting spectrum, moderate wind with gusts.
name: paper-harsh
description: paper harsh multi-sine deck (tilt up to 0.5 rad), drifting spectrum, 6 m/s wind with gusts
seed: 0
duration_s: 600
sea:
  model: paper-harsh
  max_tilt_deg: 28.65
  heave_scale: 1.0
  drift: {period_s: 400.0, freq_fraction: 0.02, amp_fraction: 0.1}
wind: {mean_m_s: 6.0, from_deg: 250, gust_std_m_s: 1.5, gust_tau_s: 2.5, max_m_s: 12.0}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
start: {on_deck: true, position_ned_m: [0.0, 0.0, 0.0], yaw_deg: 0}
camera: {width_px: 1280, height_px: 720, fx_px: 900, fy_px: 900, cx_px: 639.5, cy_px: 359.5, fps: 30,
         jitter_s: 0.003, latency_s: 0.04, noise_std: 2.0, blur_px: 0.0}
