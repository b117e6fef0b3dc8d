# Deck-landing companion: every setting with its default value.
# Units are in the key names; angles in radians unless a key ends in _deg. World frame: PX4 local NED.
# A site file needs only `version` and what it changes. Check one with: companion check-config FILE
# Regenerate this file with: companion config-defaults > config/companion.yaml
version: 1
forecast:
  model: fft_kalman
  horizon_s: 1.0
  step_s: 0.01
  window_s: 60.0
  fft_interval_s: 5.0
  resample_rate_hz: 30.0
  amp_gate: 0.05
  max_modes: 6
  process_noise_lambda: 0.001
  observation_noise_rad2: 0.05
mpc:
  controller: mpc_ne
  step_s: 0.01
  prediction_steps: 100
  control_steps: 40
  alpha_landing: 1200.0
  wait_height_m: 1.1
  velocity_max_m_s: 2.0
  acceleration_max_m_s2: 3.0
vision:
  detector: apriltag3
  family: tag36h11
  pad_tags:
  - id: 0
    size_m: 0.5
    x_m: 0.0
    y_m: 0.0
camera:
  source: sitl
  device: /dev/video0
  width_px: 1920
  height_px: 1080
  fps: 30.0
  calibration_file: ''
  extrinsic_translation_m:
  - 0.0
  - 0.0
  - 0.1
  extrinsic_rpy_deg:
  - 0.0
  - 0.0
  - 90.0
autopilot:
  connection_url: udpin://0.0.0.0:14540
  setpoint_method: local_ned
  connect_timeout_s: 30.0
mission:
  control_rate_hz: 20.0
  search_height_m: 8.0
  align_height_m: 3.0
safety:
  deadman_s: 0.25
  horizontal_speed_max_m_s: 3.0
  vertical_speed_max_m_s: 1.5
  yaw_rate_max_rad_s: 1.0
  tag_loss_timeout_s: 10.0
recorder:
  directory: runs
  flush_interval_s: 0.1
  record_camera: false
