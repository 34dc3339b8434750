#!/usr/bin/env bash
# The image's entrypoint: ROS 2 Jazzy and the colcon overlay sourced, then the command.
#   launch [ARGS]   the launcher (python -m cotransport_sim.launch ARGS)
#   sim [ARGS]      the simulator node (ros2 run cotransport cotransport-sim ARGS)
#   agent [ARGS]    one agent node (ros2 run cotransport cotransport-agent ARGS)
#   anything else   run as given (ros2 topic list, python3 -m ..., bash)
set -e
# shellcheck disable=SC1091
source /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
source /cotransport/install/setup.bash
case "${1:-}" in
  launch) shift; exec python3 -m cotransport_sim.launch "$@" ;;
  sim) shift; exec ros2 run cotransport cotransport-sim "$@" ;;
  agent) shift; exec ros2 run cotransport cotransport-agent "$@" ;;
  "") exec bash ;;
  *) exec "$@" ;;
esac
