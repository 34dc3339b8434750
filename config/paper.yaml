# The paper's literal reading of every choice this project made beyond it (docs/method.md):
# the PD leader (20)-(21) with force gains on a time-indexed p_d(t), pulling blindly whatever
# the team holds back (no yield) and allocating by (24) alone, the push (25) in newtons,
# the Euler-difference prediction (38), no estimation or obstacle margins, trust (48) at every
# step with u = u_bar / psi (49) from the optimistic psi[0] = n - 1, psi_max 10, the nearest
# laser return to each protected point as a static obstacle point, no circulation, and no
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
    yield_to_team: {enabled: false}
    saturation: per_point
    max_point_force_n: null
  follower:
    k_a: 10.0
    assist_accel_mps2: null
    max_point_force_n: null
    estimator: {kind: finite_difference}
    robust: {kappa: 0.0, obstacle_margin_m: 0.0}
    trust: {update: paper, apply_to: input, psi_max: 10.0, start: team}
    circulation_mps2: 0.0
    circulation_redirect: false
    perception: {nearest: points, geometry: points, point_filter_s: 0.0, fusion_s: 0.0,
                 obstacle_motion: static, memory_s: 0.0,
                 motion_detect_accel_std: 0.0}
