# The paper's representative example (Fig. 3): a rectangular load carried by one leader and three
# followers, starting in the centre of the environment, tracking a circular trajectory past static
# obstacles placed in its path and a moving obstacle that crosses it. SI units, REP-103 frames.
name: fig3_default
seed: 7

timing:
  control_hz: 100        # control period 10 ms; each agent's wrench is held (zero-order hold)
  physics_hz: 1000       # physics substeps per second (a whole multiple of control_hz)
  duration_s: 30

world:
  bounds: {x_min: -10, x_max: 10, y_min: -10, y_max: 10, walls: true}
  obstacles:
    - {type: segment, points: [[2.7, 3.0], [3.3, 3.0]]}              # short wall across the path at (3, 3)
    - {type: polygon, points: [[-3.2, 2.8], [-2.8, 2.8], [-2.8, 3.2], [-3.2, 3.2]]}  # post on the path at (-3, 3)
  moving_obstacles:
    - shape: {type: polygon, points: [[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]]}
      start: [-2.5, 6.6]
      motion: {type: path, points: [[2.5, 6.6]], speed: 0.35, mode: back_and_forth}

load:
  shape: {type: rectangle, width: 1.0, height: 0.8}
  mass: 20.0             # kg; inertia from the shape (uniform density)
  protected_spacing_m: 0.25   # corners and points along the edges, at most 0.25 m apart
  initial: {x: 0.0, y: 0.0, theta: 0.0}

agents:
  - role: leader         # name: leader
    attachments: [[0.5, 0.15], [0.5, -0.15]]
  - role: follower       # follower_1, left side
    attachments: [[0.15, 0.4], [-0.15, 0.4]]
    lasers:
      - {mount: [0.0, 0.4, 1.5707963267948966], fov_deg: 270, beams: 109, range_max: 4.0}
  - role: follower       # follower_2, back
    attachments: [[-0.5, 0.15], [-0.5, -0.15]]
    lasers:
      - {mount: [-0.5, 0.0, 3.141592653589793], fov_deg: 180, beams: 73, range_max: 4.0}
  - role: follower       # follower_3, right side
    attachments: [[-0.15, -0.4], [0.15, -0.4]]
    lasers:
      - {mount: [0.0, -0.4, -1.5707963267948966], fov_deg: 270, beams: 109, range_max: 4.0}

noise:
  odom: {position_std: 0.0, yaw_std: 0.0, velocity_std: 0.0, omega_std: 0.0}
  laser_range_std: 0.005

controller:
  leader:
    max_point_force_n: 100.0   # actuator bound per attachment point (a mobile base's push)
    trajectory: {type: circle, center: [0.0, 3.0], radius: 3.0, period_s: 30.0,
                 phase: -1.5707963267948966, direction: ccw}
  follower:
    assist_accel_mps2: 0.5     # the push (25): k_a = m 0.5 m/s^2, 10 N on 20 kg
    delta_p: 0.3
    delta_v: 1.0
    delta_omega: 0.6
    c1: 4.0
    c2: 8.0
    alpha_v: 2.0
    alpha_omega: 2.0
    max_point_force_n: 100.0
    trust: {enabled: true, tau_max: 0.2, sign: decreasing}

sim:
  load_occludes_lasers: false
  mode: lockstep

run:
  divergence_force_n: 100000.0
