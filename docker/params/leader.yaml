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
    leader.kp: [15.0, 15.0]
    leader.kd: [20.0, 20.0]
    leader.k_theta: 20.0
    leader.k_omega: 15.0
    leader.max_point_force_n: 100.0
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
