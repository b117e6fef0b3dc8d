# Fault: the pad is covered in the camera image (spray, a crew member) from t = 40 s for 8 s.
name: tag-occlusion
description: paper-harsh sea; pad fully occluded 40-48 s, 60 % occluded 70-75 s
seed: 0
duration_s: 180
sea: {model: paper-harsh, max_tilt_deg: 28.65}
wind: {mean_m_s: 6.0, from_deg: 250, gust_std_m_s: 1.5}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
events:
  - {t_s: 40.0, type: tag_occlusion, duration_s: 8.0, fraction: 1.0}
  - {t_s: 70.0, type: tag_occlusion, duration_s: 5.0, fraction: 0.6}
