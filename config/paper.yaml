# The paper's literal reading of every choice this project made beyond it (docs/method.md):
# the Euler-difference prediction (38), no estimation margins, trust (48) at every step with
# u = u_bar / psi (49), psi_max 10, the nearest laser return as the obstacle point, and no
# actuator bounds (section V: "there were no limits on the control inputs"). The Fig. 4
# reproductions extend this file.
extends: default.yaml
name: paper
controller:
  leader:
    max_point_force_n: null
  follower:
    max_point_force_n: null
    estimator: {kind: finite_difference}
    robust: {kappa: 0.0}
    trust: {update: paper, apply_to: input, psi_max: 10.0}
    perception: {nearest: points, point_smoothing: 1.0}
