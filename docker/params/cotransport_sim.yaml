/cotransport_sim:
  ros__parameters:
    scenario_file: /cotransport/params/scenario.yaml
    seed: 7
    duration_s: 30.0
    mode: lockstep
    record_file: ''
    out_dir: /cotransport/out
    bag_dir: ''
