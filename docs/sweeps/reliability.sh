#!/usr/bin/env bash
# The sweeps behind docs/reliability.md: each fault of `faults:` alone on default.yaml.
# Usage: bash docs/sweeps/reliability.sh [OUT_ROOT]   (default runs/reliability); about 2 min.
set -euo pipefail
out="${1:-runs/reliability}"
sweep() { python -m cotransport_sim.sweep --no-plots --seeds 3 "$@"; }
sweep --grid faults.scan_dropout_probability=0.1,0.3,0.5,0.8 --out "$out/dropout"
sweep --grid faults.sensor_delay_steps=1,2,5,10 --out "$out/delay"
sweep --grid faults.laser_failures='[{agent: follower_1, at_s: 5}]','[{agent: follower_2, at_s: 5}]' \
  --out "$out/laser-failure"
sweep --grid faults.odom_bias='[{agent: follower_2, position: [0.05, 0]}]','[{agent: follower_2, position: [0.2, 0]}]','[{agent: follower_2, yaw: 0.05}]','[{agent: follower_2, velocity: [0.05, 0]}]','[{position: [0.1, 0]}]' \
  --out "$out/odom-bias"
sweep --grid faults.agent_failures='[{agent: follower_2, at_s: 10, mode: silent}]','[{agent: follower_2, at_s: 10, mode: frozen}]','[{agent: leader, at_s: 10, mode: silent}]' \
  --out "$out/agent-failure"
