#!/usr/bin/env bash
# The ablation of docs/robustness.md: each default that differs from the paper's literal reading
# (config/paper.yaml) turned back to the paper's value, one at a time, over a suite of scenes.
# Usage: bash docs/sweeps/ablation.sh [OUT_ROOT]   (default runs/ablation); resumable.
#        bash docs/sweeps/ablation.sh OUT_ROOT --quick   (default.yaml at L0/L2 only)
# Tables: python -m cotransport_sim.sweep_table OUT_ROOT/<variant>/* (one folder per scene).
set -euo pipefail
out="${1:-runs/ablation}"
quick="${2:-}"
sweep() { python -m cotransport_sim.sweep --no-plots "$@"; }
L2="--set noise.odom.position_std=0.01 --set noise.odom.yaw_std=0.005 --set noise.odom.velocity_std=0.02 --set noise.odom.omega_std=0.02 --set noise.laser_range_std=0.02"
F=controller.follower
# variant name -> the --set arguments that turn one default back to the paper's value
declare -A V=(
  [default]=""
  [leader-paper]="--set controller.leader.law=paper --set controller.leader.kp=[15,15] --set controller.leader.kd=[20,20] --set controller.leader.k_theta=20 --set controller.leader.k_omega=15"
  [assist-newtons]="--set $F.assist_accel_mps2=null --set $F.k_a=10"
  [finite-difference]="--set $F.estimator.kind=finite_difference"
  [no-margins]="--set $F.robust.kappa=0"
  [no-obstacle-margin]="--set $F.robust.obstacle_margin_m=0"
  [trust-paper-update]="--set $F.trust.update=paper"
  [trust-input]="--set $F.trust.apply_to=input"
  [points-nearest]="--set $F.perception.nearest=points"
  [points-geometry]="--set $F.perception.geometry=points"
  [no-point-filter]="--set $F.perception.point_filter_s=0"
  [no-fusion]="--set $F.perception.fusion_s=0"
  [static-obstacles]="--set $F.perception.obstacle_motion=static"
  [no-circulation]="--set $F.circulation_mps2=0"
  [pole-rule-paper]="--set $F.pole_rule=paper"
)
for name in "${!V[@]}"; do
  set_args="${V[$name]}"
  d="$out/$name"
  # shellcheck disable=SC2086
  sweep --seeds 3 $set_args --out "$d/default-L0"
  # shellcheck disable=SC2086
  sweep --seeds 3 $set_args $L2 --out "$d/default-L2"
  [ "$quick" = "--quick" ] && continue
  # shellcheck disable=SC2086
  sweep --config config/team.yaml --grid team.followers=2,6,12,16 --seeds 1 $set_args \
    --out "$d/teams-L0"
  # shellcheck disable=SC2086
  sweep --grid load.mass=5,60 --seeds 1 $set_args --out "$d/mass-L0"
  # shellcheck disable=SC2086
  sweep --grid timing.control_hz=20 --set timing.physics_hz=1000 --seeds 2 $set_args $L2 \
    --out "$d/rate20-L2"
  for scene in docs/sweeps/scenes/*.yaml; do
    # shellcheck disable=SC2086
    sweep --config "$scene" --seeds 1 $set_args $L2 --out "$d/unseen-L2/$(basename "$scene" .yaml)"
  done
  # shellcheck disable=SC2086
  sweep --config docs/sweeps/moving/crossing.yaml \
    --grid world.moving_obstacles.0.motion.speed=0.35,0.65 \
    --grid world.moving_obstacles.0.motion.heading_deg=45,135 $set_args --out "$d/moving"
done
