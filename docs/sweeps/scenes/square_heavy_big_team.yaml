# A scene the method was never tuned on: a 60 kg square load 1.2 m x 1.2 m carried by a
# generated team of 10, past default.yaml's wall and post and a third post at the top of the course.
extends: ../../../config/team.yaml
name: unseen_square_heavy_big_team
load:
  shape: {type: rectangle, width: 1.2, height: 1.2}
  mass: 60.0
team: {followers: 9}
world:
  obstacles:
    - {type: segment, points: [[2.7, 3.0], [3.3, 3.0]]}
    - {type: polygon, points: [[-0.2, 5.8], [0.2, 5.8], [0.2, 6.2], [-0.2, 6.2]]}
    - {type: polygon, points: [[-3.2, 2.8], [-2.8, 2.8], [-2.8, 3.2], [-3.2, 3.2]]}
