# Fig. 4(b): overly relaxed collision-avoidance gains c1, c2 in eq. (44). The barrier only
# starts to act when it is nearly too late: the followers under-react near obstacles and the
# clearance falls below delta_p.
extends: paper.yaml
name: fig4b_timid
controller:
  follower:
    c1: 0.2
    c2: 0.4
