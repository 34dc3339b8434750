#!/usr/bin/env bash
# Print the tables of docs/robustness.md from the sweeps of robustness.sh.
# Usage: bash docs/sweeps/tables.sh [OUT_ROOT]   (default runs/robustness)
set -euo pipefail
out="${1:-runs/robustness}"
t() { python -m cotransport_sim.sweep_table "$@"; }
for lv in L0 L1 L2 L3; do echo "### default.yaml at $lv, per seed"; t --per-seed "$out/default-$lv"; done
for lv in L0 L2; do
  echo "### baselines at $lv"; t "$out/baselines-$lv"
  echo "### paper.yaml at $lv"; t --label "paper.yaml $lv" "$out/paper-$lv"
done
for s in teams-L0 teams-L2 mass-L0 mass-L2 c1c2 alpha rate rate-L2 noise-velocity noise-omega \
  noise-position noise-laser moving-crossing-L0 moving-crossing-L2 moving-head-on-L0 \
  moving-head-on-L2 free-mass; do
  echo "### $s"; t "$out/$s"
done
for lv in L0 L2 L3; do
  echo "### unseen scenes at $lv"; t "$out"/unseen-"$lv"/*
done
echo "### faults at L2"; t "$out"/fault-*
