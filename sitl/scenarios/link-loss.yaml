# Fault: the companion link drops completely for 5 s at t = 60 s (offboard loss -> COM_OBL_RC_ACT), and loses 30 %
# of packets for 20 s from t = 90 s.
name: link-loss
description: paper-harsh sea; 5 s MAVLink outage at 60 s, 30 % packet loss 90-110 s
seed: 0
duration_s: 180
sea: {model: paper-harsh, max_tilt_deg: 28.65}
wind: {mean_m_s: 6.0, from_deg: 250, gust_std_m_s: 1.5}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
params: {COM_OBL_RC_ACT: 5}
events:
  - {t_s: 60.0, type: link_loss, duration_s: 5.0}
  - {t_s: 90.0, type: packet_loss, duration_s: 20.0, fraction: 0.3}
