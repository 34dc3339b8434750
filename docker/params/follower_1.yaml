/follower_1/controller:
  ros__parameters:
    use_sim_time: true
    mode: lockstep
    role: follower
    team_size: 4
    control_hz: 100.0
    attachments: [0.15, 0.4, -0.15, 0.4]
    lasers.count: 1
    lasers.0.mount: [0.0, 0.4, 1.5707963267948966]
    lasers.0.fov_deg: 270.0
    lasers.0.beams: 109
    lasers.0.range_min: 0.05
    lasers.0.range_max: 4.0
    load.mass: 20.0
    load.inertia: 2.7333333333333334
    load.protected_points: [-0.5, -0.4, -0.25, -0.4, 0.0, -0.4, 0.25, -0.4, 0.5, -0.4, 0.5, -0.2, 0.5,
      0.0, 0.5, 0.20000000000000007, 0.5, 0.4, 0.25, 0.4, 0.0, 0.4, -0.25, 0.4, -0.5, 0.4, -0.5, 0.2,
      -0.5, 0.0, -0.5, -0.20000000000000007]
    follower.safety_filter: true
    follower.k_a: 10.0
    follower.v_smoothing: 0.05
    follower.delta_p: 0.3
    follower.delta_v: 1.0
    follower.delta_omega: 0.6
    follower.c1: 4.0
    follower.c2: 8.0
    follower.pole_limit: 50.0
    follower.pole_rule: recursive
    follower.alpha_v: 2.0
    follower.alpha_omega: 2.0
    follower.max_point_force_n: 100.0
    follower.estimator.kind: kalman
    follower.estimator.position_std: 0.01
    follower.estimator.yaw_std: 0.005
    follower.estimator.velocity_std: 0.02
    follower.estimator.omega_std: 0.02
    follower.estimator.others_accel_rw: 0.1
    follower.estimator.others_alpha_rw: 0.1
    follower.estimator.velocity_rw: 0.0001
    follower.estimator.omega_rw: 0.0001
    follower.estimator.initial_others_accel_std: 5.0
    follower.estimator.stabilize_team: true
    follower.estimator.loop_decay_per_s: 1.0
    follower.robust.kappa: 1.0
    follower.trust.enabled: true
    follower.trust.tau_max: 0.2
    follower.trust.error_scale.d: 0.01
    follower.trust.error_scale.v: 0.01
    follower.trust.error_scale.omega: 0.01
    follower.trust.sign: decreasing
    follower.trust.psi_min: 1.0
    follower.trust.predict_with: qp_solution
    follower.trust.apply_to: increment
    follower.trust.nominal_share: initial
    follower.trust.update: smoothed
    follower.trust.error_filter_s: 0.1
    follower.trust.rate_per_s: 2.0
    follower.trust.fall_rate_per_s: 20.0
    follower.trust.release_s: 0.3
    follower.qp.solver: daqp
    follower.qp.max_constraints: 64
    follower.qp.eps_abs: 1.0e-09
    follower.qp.eps_rel: 1.0e-09
    follower.qp.max_iter: 20000
    follower.qp.polish: true
    follower.qp.slack_weights.d: 1000000.0
    follower.qp.slack_weights.v: 1000.0
    follower.qp.slack_weights.omega: 1000.0
    follower.perception.cluster_tolerance_m: 0.3
    follower.perception.track_gate_m: 0.5
    follower.perception.max_obstacles: 12
    follower.perception.nearest: surface
    follower.perception.point_smoothing: 0.15
    follower.perception.point_velocity_gain: 0.01
    follower.perception.dropout_hold_steps: 10
