#!/usr/bin/env bash
# The apt packages of the exec_depends of the package.xml under DIR, as rosdep resolves them
# here, one per line: what docker/Dockerfile installs in both stages. The pip keys are left
# out (the image installs setup.cfg's requirements with pip, into its venv). Needs rosdep's
# sources updated, rosdep.yaml among them. Extra arguments go to rosdep (--os, --rosdistro).
#   docker/rosdep-apt-packages.sh DIR [ROSDEP ARGS...]
set -euo pipefail
dir="$1"
shift
# rosdep refuses to plan pip installs on an externally managed Python (PEP 668) without this;
# nothing is installed here (--simulate)
PIP_BREAK_SYSTEM_PACKAGES=1 rosdep install --from-paths "$dir" --ignore-src \
    --dependency-types exec --simulate --reinstall -y "$@" \
    | sed -n 's/^ *\(sudo -H \)\{0,1\}apt-get install -y //p' | sort -u
