# Beyond the paper: tilt up to 35 deg, 1.5x heave, faster spectrum drift, 10 m/s wind gusting to the 12 m/s limit,
# a noisier, blurrier JPEG camera.
name: extreme
description: extreme sea (tilt up to 35 deg), strong gusty wind, degraded camera
seed: 0
duration_s: 600
sea:
  model: paper-harsh
  max_tilt_deg: 35.0
  heave_scale: 1.5
  drift: {period_s: 200.0, freq_fraction: 0.05, amp_fraction: 0.2}
wind: {mean_m_s: 10.0, from_deg: 300, gust_std_m_s: 3.0, gust_tau_s: 1.5, max_m_s: 12.0}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
start: {on_deck: true, position_ned_m: [0.0, 0.0, 0.0], yaw_deg: 0}
camera: {width_px: 1280, height_px: 720, fx_px: 900, fy_px: 900, cx_px: 639.5, cy_px: 359.5, fps: 30,
         jitter_s: 0.006, latency_s: 0.06, noise_std: 4.0, blur_px: 2.0, jpeg: true, jpeg_quality: 80}
