# Fig. 4(a): aggressively tuned barrier gains and no trust factor. Every follower has an
# all-round laser, so all of them see the obstacle ahead at the same instant (the situation of
# section IV-E). Each one, predicting that the others keep their last inputs (34), tries to do
# the whole evasive manoeuvre alone; their corrections add up, overshoot and flip sign every
# control period, and the inputs grow without bound shortly after the first evasive action.
extends: paper.yaml
name: fig4a_no_trust
agents:
  - role: leader
    attachments: [[0.5, 0.15], [0.5, -0.15]]
  - role: follower
    attachments: [[0.15, 0.4], [-0.15, 0.4]]
    lasers: [{mount: [0.0, 0.4, 1.5707963267948966], fov_deg: 360, beams: 144, range_max: 4.0}]
  - role: follower
    attachments: [[-0.5, 0.15], [-0.5, -0.15]]
    lasers: [{mount: [-0.5, 0.0, 3.141592653589793], fov_deg: 360, beams: 144, range_max: 4.0}]
  - role: follower
    attachments: [[-0.15, -0.4], [0.15, -0.4]]
    lasers: [{mount: [0.0, -0.4, -1.5707963267948966], fov_deg: 360, beams: 144, range_max: 4.0}]
controller:
  follower:
    c1: 20.0
    c2: 40.0
    alpha_v: 20.0
    alpha_omega: 20.0
    trust: {enabled: false}
run:
  divergence_force_n: 5000.0   # more than ten times the paper's peak force of 412 N
world:
  obstacles:
    - {type: segment, points: [[1.8, -1.0], [1.8, 1.0]]}   # a wall straight ahead of the start
