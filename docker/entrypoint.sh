#!/usr/bin/env bash
# The image's entrypoint: ROS 2 Jazzy and the colcon install sourced, then the command.
#   launch [ARGS]   the launcher (python -m cotransport_sim.launch ARGS)
#   sim [ARGS]      the simulator node (ros2 run cotransport cotransport-sim ARGS)
#   agent [ARGS]    one agent node (ros2 run cotransport cotransport-agent ARGS)
#   anything else   run as given (ros2 launch cotransport bringup.launch.py, ros2 topic list,
#                   python3 -m ..., bash); python3 and ros2 are the venv's (PATH)
set -e
# shellcheck disable=SC1091
source "/opt/ros/${ROS_DISTRO}/setup.bash"
# shellcheck disable=SC1091
source /opt/cotransport/install/setup.bash
# the venv's python3 and ros2 (the project's pip dependencies are there), in front of ROS's
export PATH="${VIRTUAL_ENV:?}/bin:${PATH}"
case "${1:-}" in
  launch) shift; exec python3 -m cotransport_sim.launch "$@" ;;
  sim) shift; exec ros2 run cotransport cotransport-sim "$@" ;;
  agent) shift; exec ros2 run cotransport cotransport-agent "$@" ;;
  "") exec bash ;;
  *) exec "$@" ;;
esac
