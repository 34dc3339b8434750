# A human leader: the leader tracks an operator's velocity command (controller.leader.input:
# cmd_vel) instead of a trajectory. In-process, the script below stands in for the operator; over
# ROS the leader listens to /leader/cmd_vel (geometry_msgs/Twist, e.g. teleop_twist_keyboard, or
# `python -m cotransport_agent.cmd_vel_script --script config/human_leader.yaml --ns /leader`).
# The operator drives the load straight at a post and only later turns away: the followers, who
# know nothing of the command, must keep the load off it.
extends: default.yaml
name: human_leader
timing:
  duration_s: 24

world:
  obstacles:
    - {type: polygon, points: [[2.3, -0.3], [2.7, -0.3], [2.7, 0.1], [2.3, 0.1]]}   # post dead ahead
    - {type: segment, points: [[0.5, 3.5], [3.5, 3.5]]}                              # wall to the left
  moving_obstacles: []

controller:
  leader:
    input: cmd_vel
    cmd_vel_frame: load          # linear.x forward along the load's x axis (the leader's side)
    cmd_vel_timeout_s: 0.5
    trajectory: null
    cmd_vel_script:
      - {t: 0.0, vx: 0.3, vy: 0.0, omega: 0.0}    # straight at the post
      - {t: 9.0, vx: 0.1, vy: 0.3, omega: 0.0}    # then slide left, past it
      - {t: 13.0, vx: 0.3, vy: 0.0, omega: 0.2}   # and on, turning towards the wall
      - {t: 21.0, vx: 0.0, vy: 0.0, omega: 0.0}   # stop
