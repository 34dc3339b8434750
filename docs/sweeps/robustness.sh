#!/usr/bin/env bash
# The sweeps behind docs/robustness.md. Each is resumable: rerun after an interruption.
# Usage: bash docs/sweeps/robustness.sh [OUT_ROOT]   (default runs/robustness); about 50 min
# on 2 cores.
set -euo pipefail
out="${1:-runs/robustness}"
sweep() { python -m cotransport_sim.sweep --no-plots "$@"; }
L1="--set noise.odom.position_std=0.005 --set noise.odom.yaw_std=0.0025 --set noise.odom.velocity_std=0.01 --set noise.odom.omega_std=0.01 --set noise.laser_range_std=0.01"
L2="--set noise.odom.position_std=0.01 --set noise.odom.yaw_std=0.005 --set noise.odom.velocity_std=0.02 --set noise.odom.omega_std=0.02 --set noise.laser_range_std=0.02"
L3="--set noise.odom.position_std=0.02 --set noise.odom.yaw_std=0.01 --set noise.odom.velocity_std=0.03 --set noise.odom.omega_std=0.03 --set noise.laser_range_std=0.03"
# 1. the default scene at each noise level, seeds 1-10
for lv in L0 L1 L2 L3; do
  # shellcheck disable=SC2086
  sweep --seeds 10 ${!lv:-} --out "$out/default-$lv"
done
# 2. the baselines beside it, and the literal paper (config/paper.yaml), noise-free and at L2
for lv in L0 L2; do
  # shellcheck disable=SC2086
  sweep --grid controller.kind=no_trust,no_safety,centralized_oracle --seeds 3 ${!lv:-} \
    --out "$out/baselines-$lv"
  # shellcheck disable=SC2086
  sweep --config config/paper.yaml --seeds 3 ${!lv:-} --out "$out/paper-$lv"
done
# 3. generated teams of n = 2..16 agents, noise-free and at L2
sweep --grid team.followers=1,2,3,5,7,11,15 --seeds 3 --out "$out/teams-L0"
# shellcheck disable=SC2086
sweep --grid team.followers=1,2,3,5,7,11,15 --seeds 3 $L2 --out "$out/teams-L2"
# 4. load mass
sweep --grid load.mass=5,20,60 --seeds 3 --out "$out/mass-L0"
# shellcheck disable=SC2086
sweep --grid load.mass=5,20,60 --seeds 3 $L2 --out "$out/mass-L2"
# 5. design parameters: (c1, c2), (alpha_v, alpha_omega), control frequency
sweep --grid controller.follower.c1=1,4,16 --grid controller.follower.c2=2,8,32 --seeds 2 \
  --out "$out/c1c2"
sweep --grid controller.follower.alpha_v=0.5,2,8 --grid controller.follower.alpha_omega=0.5,2,8 \
  --seeds 2 --out "$out/alpha"
sweep --grid timing.control_hz=5,10,20,50,100,200 --set timing.physics_hz=1000 --seeds 2 \
  --out "$out/rate"
# 6. each odometry / laser noise alone, at the levels the issue measured
sweep --grid noise.odom.velocity_std=0.005,0.01,0.02,0.04 --seeds 2 --out "$out/noise-velocity"
sweep --grid noise.odom.omega_std=0.005,0.01,0.02,0.04 --seeds 2 --out "$out/noise-omega"
sweep --grid noise.odom.position_std=0.005,0.01,0.02,0.04 --seeds 2 --out "$out/noise-position"
sweep --grid noise.laser_range_std=0.01,0.02,0.04,0.08 --seeds 2 --out "$out/noise-laser"
# 7. scenes the method was never tuned on (docs/sweeps/scenes): other loads, masses, team sizes
#    and obstacle layouts, at L0, L2 and L3
for lv in L0 L2 L3; do
  for scene in docs/sweeps/scenes/*.yaml; do
    # shellcheck disable=SC2086
    sweep --config "$scene" --seeds 3 ${!lv:-} --out "$out/unseen-$lv/$(basename "$scene" .yaml)"
  done
done
