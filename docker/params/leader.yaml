/leader/controller:
  ros__parameters:
    use_sim_time: true
    mode: lockstep
    liveliness_lease_s: 1.5
    role: leader
    team_size: 4
    control_hz: 100.0
    attachments: [0.5, 0.15, 0.5, -0.15]
    lasers.count: 0
    load.mass: 20.0
    load.inertia: 2.7333333333333334
    load.protected_points: [-0.5, -0.4, -0.25, -0.4, 0.0, -0.4, 0.25, -0.4, 0.5, -0.4, 0.5, -0.2, 0.5,
      0.0, 0.5, 0.20000000000000007, 0.5, 0.4, 0.25, 0.4, 0.0, 0.4, -0.25, 0.4, -0.5, 0.4, -0.5, 0.2,
      -0.5, 0.0, -0.5, -0.20000000000000007]
    load.outline: [-0.5, -0.4, 0.5, -0.4, 0.5, 0.4, -0.5, 0.4]
    leader.law: rates
    leader.omega_n: 0.9
    leader.zeta: 0.7
    leader.ki: 0.2
    leader.integral_limit_mps2: 1.0
    leader.integral_band_m: 0.25
    leader.feedforward: true
    leader.expected_assist_mps2: 0.5
    leader.heading_omega_n: 2.0
    leader.heading_zeta: 0.9
    leader.governor.enabled: false
    leader.governor.error_free_m: 0.3
    leader.governor.error_stop_m: 1.0
    leader.governor.sigma_min: 0.3
    leader.governor.sigma_max: 1.25
    leader.governor.catch_up_per_s: 0.25
    leader.yield_to_team.enabled: true
    leader.yield_to_team.onset_mps2: 0.5
    leader.yield_to_team.full_mps2: 1.5
    leader.yield_to_team.floor: 0.25
    leader.yield_to_team.fall_s: 0.2
    leader.yield_to_team.rise_s: 1.0
    leader.odometry_filter: true
    leader.estimator.kind: kalman
    leader.estimator.position_std: 0.01
    leader.estimator.yaw_std: 0.005
    leader.estimator.velocity_std: 0.02
    leader.estimator.omega_std: 0.02
    leader.estimator.others_accel_rw: 0.1
    leader.estimator.others_alpha_rw: 0.1
    leader.estimator.velocity_rw: 0.0001
    leader.estimator.omega_rw: 0.0001
    leader.estimator.initial_others_accel_std: 1.0
    leader.estimator.innovation_gate: 0.0
    leader.estimator.covariance_matching_s: 0.0
    leader.estimator.stabilize_team: true
    leader.estimator.loop_decay_per_s: 1.0
    leader.kp: [40.0, 40.0]
    leader.kd: [30.0, 30.0]
    leader.k_theta: 20.0
    leader.k_omega: 15.0
    leader.max_point_force_n: 100.0
    leader.saturation: force_first
    leader.heading_sign_from: velocity
    leader.trajectory.type: circle
    leader.trajectory.center: [0.0, 3.0]
    leader.trajectory.radius: 3.0
    leader.trajectory.period_s: 30.0
    leader.trajectory.phase: -1.5707963267948966
    leader.trajectory.direction: ccw
    leader.input: trajectory
    leader.cmd_vel_frame: load
    leader.cmd_vel_timeout_s: 0.5
    leader.cmd_vel_kv: 4.0
    leader.cmd_vel_ki: 4.0
    leader.cmd_vel_k_omega: 4.0
    leader.cmd_vel_ki_omega: 4.0
    leader.cmd_vel_integral_limit_m: 0.5
    leader.cmd_vel_integral_limit_rad: 0.5
    leader.cmd_vel_script.count: 0
