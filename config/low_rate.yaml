# Control frequency below the floor (section V-A): with a 0.2 s control period the zeroth-order
# prediction (34) is badly wrong by the time it is used, and the followers' reactions become
# unstable or violate the barriers badly.
extends: paper.yaml
name: low_rate
timing:
  control_hz: 5
  physics_hz: 1000
