# Fault: the battery drops to 6 % at t = 60 s (below BAT_CRIT_THR): with COM_LOW_BAT_ACT 3 PX4 returns.
name: battery-low
description: paper-harsh sea; battery critical (6 %) at 60 s, COM_LOW_BAT_ACT 3 (return)
seed: 0
duration_s: 180
sea: {model: paper-harsh, max_tilt_deg: 28.65}
wind: {mean_m_s: 6.0, from_deg: 250, gust_std_m_s: 1.5}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
params: {COM_LOW_BAT_ACT: 3}
events:
  - {t_s: 60.0, type: battery_low, remaining: 0.06}
