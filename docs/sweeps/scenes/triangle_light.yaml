# A scene the method was never tuned on: a light (5 kg) triangular load with a team of 3 (the
# smallest with a leader and two followers), past a post and a slanted wall at new places.
extends: ../../../config/team.yaml
name: unseen_triangle_light
load:
  shape: {type: polygon, points: [[0.6, 0.0], [-0.3, 0.45], [-0.3, -0.45]]}
  mass: 5.0
team: {followers: 2}
world:
  obstacles:
    - {type: polygon, points: [[2.0, 0.9], [2.4, 0.9], [2.4, 1.3], [2.0, 1.3]]}
    - {type: segment, points: [[-2.6, 5.0], [-2.0, 5.6]]}
