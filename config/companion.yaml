# Deck-landing companion: every setting with its default value.
# Units are in the key names; angles in radians unless a key ends in _deg. World frame: PX4 local NED.
# A site file needs only `version` and what it changes. Check one with: companion check-config FILE
# Regenerate this file with: companion config-defaults > config/companion.yaml
version: 1
forecast:
  model: auto
  horizon_s: 1.0
  step_s: 0.01
  window_s: 60.0
  min_window_s: 6.0
  fft_interval_s: 5.0
  warmup_interval_s: 2.0
  warmup_s: 30.0
  refine_every: 3
  resample_rate_hz: 10.0
  amp_gate: 0.05
  max_modes: 6
  min_freq_hz: 0.03
  max_freq_hz: 1.0
  process_noise_lambda: 1.0e-05
  observation_noise_mode: measured
  observation_noise_rad2: 0.05
  observation_noise_floor_rad2: 1.0e-06
  outlier_gate_sigma: 5.0
  outlier_max_consecutive: 5
  mode_match_tol_hz: 0.01
  reid_state: fit
  reid_frequencies: refit
  ready_horizon_s: 1.0
  ready_holdback_s: 1.0
  ready_nrmse: 0.15
  ready_exit_ratio: 1.3
  ready_window_s: 4.0
  ready_fast_window_s: 1.0
  ready_min_scored_s: 2.0
  score_interval_s: 0.1
  ar_order: 30
  ar_rate_hz: 10.0
  ar_window_s: 60.0
  ar_refit_interval_s: 2.0
  ar_ridge: 1.0e-06
  auto_window_s: 12.0
  auto_switch_ratio: 0.8
  auto_unready_ratio: 0.5
  auto_background_after_s: 20.0
mpc:
  controller: mpc_ne
  step_s: 0.01
  prediction_steps: 100
  control_steps: 40
  alpha_landing: 1200.0
  wait_height_m: 1.1
  xy_position_weight: 3.0
  xy_velocity_weight: 1.0
  xy_acceleration_weight: 0.1
  xy_input_rate_weight: 0.001
  z_position_weight: 10.0
  z_velocity_weight: 3.0
  z_acceleration_weight: 0.1
  z_input_rate_weight: 0.001
  heading_position_weight: 3.0
  heading_velocity_weight: 1.0
  heading_acceleration_weight: 0.1
  heading_input_rate_weight: 0.001
  velocity_max_m_s: 2.0
  acceleration_max_m_s2: 3.0
  vertical_velocity_max_m_s: 1.5
  vertical_acceleration_max_m_s2: 4.0
  heading_rate_max_rad_s: 1.0
  heading_acceleration_max_rad_s2: 3.0
  soft_velocity_weight: 1000.0
  soft_acceleration_weight: 100.0
  jerk_max_m_s3: 100.0
  heading_jerk_max_rad_s3: 100.0
  landing_reference_below_deck_m: 0.3
  landing_reference_max_step_m: 1.2
  landing_xy_error_max_m: 0.3
  landing_horizontal_speed_max_m_s: 0.3
  landing_gate_hysteresis: 2.0
  hold_height_margin_m: 0.3
  solver_algorithm: LD_LBFGS
  solver_ftol_rel: 0.0001
  solver_max_evals: 40
  solver_probe_evals: 6
  solver_tick_max_evals: 36
  solver_probe_screen: 0.6
  j2_negligible_rel: 1.0e-05
  newton_max_iterations: 30
  setpoint_lookahead_steps: 20
  control_period_s: 0.05
  setpoint_horizontal_speed_max_m_s: 2.0
  setpoint_vertical_speed_max_m_s: 1.5
  setpoint_yaw_rate_max_rad_s: 1.0
  standard_delay_min_s: 0.0
  standard_delay_max_s: 100.0
  standard_seed: 0
vision:
  detector: apriltag3
  family: tag36h11
  pad_tags:
  - id: 0
    size_m: 0.15
    x_m: 0.0
    y_m: 0.0
  - id: 1
    size_m: 0.45
    x_m: 0.36
    y_m: 0.36
  - id: 2
    size_m: 0.45
    x_m: 0.36
    y_m: -0.36
  - id: 3
    size_m: 0.45
    x_m: -0.36
    y_m: 0.36
  - id: 4
    size_m: 0.45
    x_m: -0.36
    y_m: -0.36
  - id: 5
    size_m: 0.12
    x_m: 0.27
    y_m: 0.0
  - id: 6
    size_m: 0.12
    x_m: -0.27
    y_m: 0.0
  - id: 7
    size_m: 0.12
    x_m: 0.0
    y_m: 0.27
  - id: 8
    size_m: 0.12
    x_m: 0.0
    y_m: -0.27
  quad_decimate: 2.0
  coarse_decimate: 4.0
  quad_sigma: 0.0
  refine_edges: true
  decode_sharpening: 0.25
  nthreads: 1
  min_decision_margin: 20.0
  aruco_corner_refinement: subpix
  border_margin_px: 10.0
  tracking: true
  track_margin_frac: 0.3
  track_min_margin_px: 16.0
  track_px_per_cell: 3.0
  track_min_tag_px: 14.0
  track_skip_small_ratio: 0.4
  track_min_big_tags: 2
  ambiguity_ratio: 2.0
  max_reprojection_error_px: 4.0
  tag_outlier_px: 1.5
  corner_sigma_px: 0.1
  worker_threads: 1
camera:
  source: sitl
  device: /dev/video0
  width_px: 1920
  height_px: 1080
  fps: 30.0
  exposure: -1.0
  video_path: ''
  sitl_host: 127.0.0.1
  sitl_port: 5600
  reopen_interval_s: 1.0
  read_timeout_s: 1.0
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
  healthy_timeout_s: 30.0
  command_timeout_s: 3.0
  heartbeat_rate_hz: 10.0
  position_rate_hz: 50.0
  attitude_rate_hz: 50.0
  landed_state_rate_hz: 10.0
  battery_rate_hz: 2.0
  rate_measure_s: 2.0
  arm_in_daemon: true
  force_disarm_on_touchdown: true
mission:
  autostart: false
  control_rate_hz: 20.0
  offboard_prestream_s: 1.2
  search_height_m: 8.0
  search_climb_rate_m_s: 1.0
  search_timeout_s: 60.0
  align_height_m: 3.0
  align_tolerance_m: 0.5
  align_speed_tolerance_m_s: 0.5
  align_settle_s: 1.0
  align_timeout_s: 60.0
  forecast_timeout_s: 240.0
  landing_xy_tolerance_m: 0.5
  landing_speed_tolerance_m_s: 0.5
  landing_window_timeout_s: 90.0
  forecast_loss_grace_s: 8.0
  lapse_hold_height_m: 1.5
  touchdown_height_m: 0.12
  touchdown_confirm_s: 0.15
  touchdown_press_m_s: 0.5
  gear_height_m: 0.15
  disarm_after_touchdown: true
  max_attempts: 4
  abort_height_m: 5.0
  abort_climb_rate_m_s: 1.0
  deck_pose_max_age_s: 0.4
  reference_filter_tau_s: 0.5
safety:
  deadman_s: 0.5
  deadman_handback_s: 1.0
  horizontal_speed_max_m_s: 3.0
  vertical_speed_max_m_s: 1.5
  yaw_rate_max_rad_s: 1.0
  tag_loss_timeout_s: 10.0
  tag_loss_climb_rate_m_s: 0.5
  tag_loss_max_height_m: 8.0
  battery_reserve_fraction: 0.25
  battery_critical_fraction: 0.12
  box_half_width_m: 15.0
  box_height_m: 25.0
  box_margin_m: 5.0
  param_audit: refuse
  offboard_loss_timeout_max_s: 1.5
  min_position_rate_hz: 20.0
  min_attitude_rate_hz: 20.0
  min_landed_state_rate_hz: 2.0
recorder:
  directory: runs
  flush_interval_s: 0.1
  record_camera: false
  camera_record_every_n: 1
