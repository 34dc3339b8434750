name: fig3_default
seed: 7
timing:
  control_hz: 100.0
  physics_hz: 1000.0
  duration_s: 30.0
world:
  bounds:
    x_min: -10.0
    x_max: 10.0
    y_min: -10.0
    y_max: 10.0
    walls: true
  obstacles:
  - type: segment
    points:
    - - 2.7
      - 3.0
    - - 3.3
      - 3.0
  - type: polygon
    points:
    - - -3.2
      - 2.8
    - - -2.8
      - 2.8
    - - -2.8
      - 3.2
    - - -3.2
      - 3.2
  moving_obstacles:
  - shape:
      type: polygon
      points:
      - - -0.25
        - -0.25
      - - 0.25
        - -0.25
      - - 0.25
        - 0.25
      - - -0.25
        - 0.25
    start:
    - -2.5
    - 6.6
    motion:
      type: path
      points:
      - - 2.5
        - 6.6
      speed: 0.35
      mode: back_and_forth
    delay_s: 0.0
load:
  shape:
    type: rectangle
    width: 1.0
    height: 0.8
  mass: 20.0
  protected_spacing_m: 0.25
  initial:
    x: 0.0
    y: 0.0
    theta: 0.0
    vx: 0.0
    vy: 0.0
    omega: 0.0
  linear_damping: 0.0
  angular_damping: 0.0
  friction: 0.0
  elasticity: 0.0
agents:
- role: leader
  attachments:
  - - 0.5
    - 0.15
  - - 0.5
    - -0.15
  lasers: []
  controller: {}
- role: follower
  attachments:
  - - 0.15
    - 0.4
  - - -0.15
    - 0.4
  lasers:
  - mount:
    - 0.0
    - 0.4
    - 1.5707963267948966
    fov_deg: 270.0
    beams: 109
    range_min: 0.05
    range_max: 4.0
  controller: {}
- role: follower
  attachments:
  - - -0.5
    - 0.15
  - - -0.5
    - -0.15
  lasers:
  - mount:
    - -0.5
    - 0.0
    - 3.141592653589793
    fov_deg: 180.0
    beams: 73
    range_min: 0.05
    range_max: 4.0
  controller: {}
- role: follower
  attachments:
  - - -0.15
    - -0.4
  - - 0.15
    - -0.4
  lasers:
  - mount:
    - 0.0
    - -0.4
    - -1.5707963267948966
    fov_deg: 270.0
    beams: 109
    range_min: 0.05
    range_max: 4.0
  controller: {}
noise:
  odom:
    position_std: 0.0
    yaw_std: 0.0
    velocity_std: 0.0
    omega_std: 0.0
    covariance_floor: 1.0e-06
  laser_range_std: 0.005
faults:
  scan_dropout_probability: 0.0
  sensor_delay_steps: 0
  laser_failures: []
  odom_bias: []
  agent_failures: []
controller:
  kind: paper
  leader:
    law: rates
    omega_n: 0.9
    zeta: 0.7
    ki: 0.2
    integral_limit_mps2: 1.0
    integral_band_m: 0.25
    feedforward: true
    expected_assist_mps2: 0.5
    heading_omega_n: 2.0
    heading_zeta: 0.9
    governor:
      enabled: false
      error_free_m: 0.3
      error_stop_m: 1.0
      sigma_min: 0.3
      sigma_max: 1.25
      catch_up_per_s: 0.25
    yield_to_team:
      enabled: true
      onset_mps2: 0.5
      full_mps2: 1.5
      floor: 0.25
      fall_s: 0.2
      rise_s: 1.0
    odometry_filter: true
    estimator:
      kind: kalman
      position_std: 0.01
      yaw_std: 0.005
      velocity_std: 0.02
      omega_std: 0.02
      others_accel_rw: 0.1
      others_alpha_rw: 0.1
      velocity_rw: 0.0001
      omega_rw: 0.0001
      initial_others_accel_std: 1.0
      innovation_gate: 0.0
      covariance_matching_s: 0.0
      stabilize_team: true
      loop_decay_per_s: 1.0
    kp:
    - 40.0
    - 40.0
    kd:
    - 30.0
    - 30.0
    k_theta: 20.0
    k_omega: 15.0
    max_point_force_n: 100.0
    saturation: force_first
    heading_sign_from: velocity
    trajectory:
      type: circle
      center:
      - 0.0
      - 3.0
      radius: 3.0
      period_s: 30.0
      phase: -1.5707963267948966
      direction: ccw
    input: trajectory
    cmd_vel_frame: load
    cmd_vel_timeout_s: 0.5
    cmd_vel_kv: 4.0
    cmd_vel_ki: 4.0
    cmd_vel_k_omega: 4.0
    cmd_vel_ki_omega: 4.0
    cmd_vel_integral_limit_m: 0.5
    cmd_vel_integral_limit_rad: 0.5
    cmd_vel_script: []
  follower:
    safety_filter: true
    k_a: 20.0
    assist_accel_mps2: 0.5
    v_smoothing: 0.05
    delta_p: 0.3
    delta_v: 1.0
    delta_omega: 0.6
    c1: 4.0
    c2: 8.0
    pole_limit: 50.0
    pole_rule: recursive
    alpha_v: 2.0
    alpha_omega: 2.0
    max_point_force_n: 100.0
    circulation_mps2: 1.5
    circulation_h: 1.0
    circulation_side: right
    circulation_side_speed_mps: 0.1
    circulation_redirect: false
    backup_brake_s: 0.5
    estimator:
      kind: kalman
      position_std: 0.01
      yaw_std: 0.005
      velocity_std: 0.02
      omega_std: 0.02
      others_accel_rw: 0.1
      others_alpha_rw: 0.1
      velocity_rw: 0.0001
      omega_rw: 0.0001
      initial_others_accel_std: 1.0
      innovation_gate: 0.0
      covariance_matching_s: 0.0
      stabilize_team: true
      loop_decay_per_s: 1.0
    robust:
      kappa: 1.0
      obstacle_margin_m: 0.02
    trust:
      enabled: true
      start: alone
      tau_max: 0.2
      error_scale:
        d: 0.01
        v: 0.01
        omega: 0.01
      error_units: barrier
      error_accel_mps2: 1.0
      sign: decreasing
      psi_min: 1.0
      predict_with: qp_solution
      apply_to: increment
      nominal_share: team
      update: smoothed
      error_filter_s: 0.1
      rate_per_s: 2.0
      fall_rate_per_s: 20.0
      release_s: 0.3
    qp:
      solver: daqp
      max_constraints: 64
      eps_abs: 1.0e-09
      eps_rel: 1.0e-09
      max_iter: 20000
      polish: true
      smoothing_s: 0.0
    perception:
      cluster_tolerance_m: 0.3
      track_gate_m: 0.5
      max_obstacles: 12
      nearest: faces
      geometry: outline
      fusion_s: 0.1
      point_filter_s: 0.1
      obstacle_motion: tracked
      motion_keyframe_s: 0.5
      motion_speed_std: 0.5
      motion_accel_std: 0.15
      motion_detect_accel_std: 0.05
      motion_speed_time_s: 2.0
      motion_end_gap_m: 0.08
      range_std: 0.02
      speed_deadband_mps: 0.05
      motion_confirm_s: 0.2
      memory_s: 0.0
      memory_spacing_m: 0.05
      memory_range_m: 1.0
      dropout_hold_steps: 10
sim:
  load_occludes_lasers: false
  mode: lockstep
  lockstep_timeout_s: 5.0
  on_agent_lost: abort
  lost_after_missed_steps: 10
  liveliness_lease_s: 1.5
  cmd_vel_stamped: true
  fast_free_flight: true
run:
  divergence_force_n: 100000.0
  divergence_speed_mps: 100.0
  stop_on_collision: false
