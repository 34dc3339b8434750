# Moving-obstacle sweep (docs/robustness.md): default.yaml's load and team on a straight course
# (12 m along +x in 30 s, at rest at both ends), and a 0.5 m box that crosses the course at x = 6
# at t = 15 s, when the load's centre is there, at any speed and heading. The sweep varies
#   world.moving_obstacles.0.motion.speed        0.2 ... 0.8 m/s
#   world.moving_obstacles.0.motion.heading_deg  45, 90, 135 (from +x; 90 crosses from the right)
# Nothing here is tuned: the controller is default.yaml's.
extends: ../../../config/default.yaml
name: moving_crossing
world:
  bounds: {x_min: -4, x_max: 16, y_min: -14, y_max: 14, walls: false}
  obstacles: []
  moving_obstacles:
    - shape: {type: polygon, points: [[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]]}
      motion: {type: crossing, through: [6.0, 0.0], at_s: 15.0, heading_deg: 90.0, speed: 0.5}
controller:
  leader:
    trajectory: {type: waypoints, points: [[0.0, 0.0, 0.0], [30.0, 12.0, 0.0]]}
