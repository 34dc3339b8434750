# The paper's literal reading of every choice this project made beyond it (docs/method.md):
# the Euler-difference prediction (38), no estimation margins, trust (48) at every step with
# u = u_bar / psi (49), psi_max 10, the nearest laser return as the obstacle point, and no
# actuator bounds (section V: "there were no limits on the control inputs"). The Fig. 4
# reproductions extend this file.
extends: default.yaml
name: paper
controller:
  leader:
    law: paper               # the PD force (20) and heading moment (21) with force gains
    kp: [15.0, 15.0]
    kd: [20.0, 20.0]
    k_theta: 20.0
    k_omega: 15.0
    governor: {enabled: false}
    max_point_force_n: null
  follower:
    k_a: 10.0
    assist_accel_mps2: null
    max_point_force_n: null
    estimator: {kind: finite_difference}
    robust: {kappa: 0.0}
    trust: {update: paper, apply_to: input, psi_max: 10.0}
    perception: {nearest: points, point_smoothing: 1.0}
