# A scene the method was never tuned on: a 12 kg hexagonal load (1.2 m across) carried by a
# generated team of 6 on default.yaml's course, past three obstacles placed elsewhere than
# default.yaml's (a post at 45 degrees on the course, a slanted wall, a wall across the top).
extends: ../../../config/team.yaml
name: unseen_hexagon
load:
  shape: {type: polygon, points: [[0.6, 0.0], [0.3, 0.52], [-0.3, 0.52], [-0.6, 0.0], [-0.3, -0.52], [0.3, -0.52]]}
  mass: 12.0
team: {followers: 5}
world:
  obstacles:
    - {type: polygon, points: [[1.95, 4.95], [2.35, 4.95], [2.35, 5.35], [1.95, 5.35]]}
    - {type: segment, points: [[-2.4, 0.6], [-1.8, 1.2]]}
    - {type: segment, points: [[-0.3, 6.0], [0.3, 6.0]]}
