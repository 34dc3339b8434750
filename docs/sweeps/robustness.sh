#!/usr/bin/env bash
# The sweeps behind docs/robustness.md. Each is resumable: rerun after an interruption.
# Usage: bash docs/sweeps/robustness.sh [OUT_ROOT]   (default runs/robustness); about 90 min
# on 2 cores. The ablation of the defaults is docs/sweeps/ablation.sh.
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
# 3. generated teams of 2, 3, 4, 6, 8, 10, 12 and 16 followers, noise-free and at L2
sweep --config config/team.yaml --grid team.followers=2,3,4,6,8,10,12,16 --seeds 2 \
  --out "$out/teams-L0"
# shellcheck disable=SC2086
sweep --config config/team.yaml --grid team.followers=2,3,4,6,8,10,12,16 --seeds 2 $L2 \
  --out "$out/teams-L2"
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
# shellcheck disable=SC2086
sweep --grid timing.control_hz=20,50 --set timing.physics_hz=1000 --seeds 10 $L2 \
  --out "$out/rate-L2"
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
# 8. moving obstacles (docs/sweeps/moving): a box crossing the course at 0.2-0.8 m/s from three
#    headings, and one coming head-on, noise-free and at L2
for lv in L0 L2; do
  # shellcheck disable=SC2086
  sweep --config docs/sweeps/moving/crossing.yaml \
    --grid world.moving_obstacles.0.motion.speed=0.2,0.35,0.5,0.65,0.8 \
    --grid world.moving_obstacles.0.motion.heading_deg=45,90,135 ${!lv:-} \
    --out "$out/moving-crossing-$lv"
  # shellcheck disable=SC2086
  sweep --config docs/sweeps/moving/head_on.yaml \
    --grid world.moving_obstacles.0.motion.speed=0.2,0.35,0.5,0.65,0.8 ${!lv:-} \
    --out "$out/moving-head-on-$lv"
done
# 9. a follower going silent or frozen at 5, 10 or 15 s, at L2 (each follower in turn)
for who in follower_1 follower_2 follower_3; do
  for mode in silent frozen; do
    for at in 5 10 15; do
      # shellcheck disable=SC2086
      sweep $L2 --set "faults.agent_failures=[{agent: $who, at_s: $at, mode: $mode}]" \
        --seeds 1 --out "$out/fault-$who-$mode-$at"
    done
  done
done
# 10. the obstacle-free circle at 5, 20 and 60 kg, noise-free
sweep --grid load.mass=5,20,60 --set "world.obstacles=[]" --set "world.moving_obstacles=[]" \
  --seeds 1 --out "$out/free-mass"
