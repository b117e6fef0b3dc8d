# Broadband JONSWAP sea (Hs 3.5 m, Tp 9 s) through a second-order hull response: no clean modes.
name: irregular
description: irregular JONSWAP sea, roll std 0.1 rad, 5 m/s wind
seed: 0
duration_s: 600
sea: {model: irregular, heave_scale: 0.3}
wind: {mean_m_s: 5.0, from_deg: 200, gust_std_m_s: 1.0, gust_tau_s: 2.5}
# Airframe: PX4's controller as in the SIH match, with the drag of a real ~1.5 kg quadrotor (SIH's 1 N/(m/s) on
# 1 kg would need 45 deg of tilt to hold 10 m/s of wind; a real quad tilts ~20 deg). `calm` keeps the SIH airframe.
vehicle: {drag_lin_1_s: 0.35}
start: {on_deck: true, position_ned_m: [0.0, 0.0, 0.0], yaw_deg: 0}
