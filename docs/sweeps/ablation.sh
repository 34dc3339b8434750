#!/usr/bin/env bash
# The ablation of docs/robustness.md: each default that differs from the paper's literal reading
# (config/paper.yaml) turned back to the paper's value, one at a time, over the short suite of
# docs/sweeps/verdicts.py's ``ablation`` family (default.yaml at L0 and L2, two seeds each, a box
# crossing the course, one head-on, the hexagon at L2).
# Usage: bash docs/sweeps/ablation.sh [OUT_ROOT]   (default runs/ablation); about 12 min on 2
# cores. Each variant's table is OUT_ROOT/<variant>.md, its rows OUT_ROOT/<variant>.json.
set -euo pipefail
out="${1:-runs/ablation}"
mkdir -p "$out"
F=controller.follower
# variant name -> the KEY=VALUE overrides that turn one default back to the paper's value
declare -A V=(
  [default]=""
  [leader-paper]="controller.leader.law=paper controller.leader.kp=[15,15] controller.leader.kd=[20,20] controller.leader.k_theta=20 controller.leader.k_omega=15"
  [assist-newtons]="$F.assist_accel_mps2=null $F.k_a=10"
  [finite-difference]="$F.estimator.kind=finite_difference"
  [no-margins]="$F.robust.kappa=0"
  [no-obstacle-margin]="$F.robust.obstacle_margin_m=0"
  [trust-paper-update]="$F.trust.update=paper"
  [trust-input]="$F.trust.apply_to=input"
  [trust-start-team]="$F.trust.start=team"
  [points-nearest]="$F.perception.nearest=points"
  [points-geometry]="$F.perception.geometry=points"
  [no-point-filter]="$F.perception.point_filter_s=0"
  [no-fusion]="$F.perception.fusion_s=0"
  [static-obstacles]="$F.perception.obstacle_motion=static"
  [no-circulation]="$F.circulation_mps2=0"
  [pole-rule-paper]="$F.pole_rule=paper"
  [no-yield]="controller.leader.yield_to_team.enabled=false"
  [per-point-saturation]="controller.leader.saturation=per_point"
)
for name in $(printf '%s\n' "${!V[@]}" | sort); do
  [ -s "$out/$name.md" ] && continue  # resumable
  # shellcheck disable=SC2086
  python docs/sweeps/verdicts.py ablation ${V[$name]} --json "$out/$name.json" > "$out/$name.md.tmp"
  mv "$out/$name.md.tmp" "$out/$name.md"
done
