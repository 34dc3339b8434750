# Moving-obstacle sweep (docs/robustness.md): crossing.yaml's course with the box coming head-on,
# along -x, 0.25 m off the course's centre line (an exactly centred box leaves no side to give
# way to), passing x = 6 at t = 15 s. The sweep varies world.moving_obstacles.0.motion.speed.
extends: crossing.yaml
name: moving_head_on
world:
  moving_obstacles:
    - shape: {type: polygon, points: [[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]]}
      motion: {type: crossing, through: [6.0, 0.25], at_s: 15.0, heading_deg: 180.0, speed: 0.5}
