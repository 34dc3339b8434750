# A scene the method was never tuned on: a 30 kg bar 2.0 m x 0.5 m carried by a generated team
# of 5, clockwise round the course (36 s a lap), past a wall and a post where default.yaml has
# them, swapped.
extends: ../../../config/team.yaml
name: unseen_long_bar
load:
  shape: {type: rectangle, width: 2.0, height: 0.5}
  mass: 30.0
team: {followers: 4}
controller:
  leader:
    trajectory: {type: circle, center: [0.0, 3.0], radius: 3.0, period_s: 36.0, phase: -1.5707963267948966, direction: cw}
world:
  obstacles:
    - {type: segment, points: [[-3.3, 3.0], [-2.7, 3.0]]}
    - {type: polygon, points: [[2.8, 2.8], [3.2, 2.8], [3.2, 3.2], [2.8, 3.2]]}
