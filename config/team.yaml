# default.yaml's world, load, course and gains with a generated team instead of the hand-written
# one: the leader at the front of the load, three followers spread evenly around the outline
# (left, back, right), each with a laser on the outline facing out, wide enough that together
# they see the whole outline.
extends: default.yaml
name: team
team:
  followers: 3
  leader: true
  attachment_spread_m: 0.3
  laser: {min_fov_deg: 180, resolution_deg: 2.5, range_min: 0.05, range_max: 4.0}
