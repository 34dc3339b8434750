# The cotransport image: ROS 2 Jazzy from apt with the project built as a ROS package (colcon)
# on a Python venv. Build it from the repository root:
#   docker build -f docker/Dockerfile -t cotransport:jazzy .
# The command picks what runs (docker/entrypoint.sh): launch, sim, agent, or any command.
#
# Two stages. `build` (ros-base: colcon, rosdep, compilers) resolves package.xml with rosdep,
# installs the Python dependencies into the venv and builds the package. The final stage
# (ros-core) gets only what runs: the apt packages package.xml names, the venv and the install
# tree. Neither the dev extra (pytest, ruff...) nor the build tools reach it.
#
# Why a venv with --system-site-packages: it sees apt's rclpy, messages, numpy and scipy (the
# ROS message modules are built against apt's numpy, which requirements.py pins), and pip
# installs what apt lacks or has too old (pydantic 2, numba, osqp, daqp, pymunk, matplotlib
# 3.8) into the venv only. pip never touches a Debian package: installed over apt's Python with
# --break-system-packages, pip must uninstall Debian's copy of anything it upgrades and cannot
# (Debian ships no RECORD file: "Cannot uninstall pytest ... RECORD file not found").
#
# Layers: the files that name the dependencies (package.xml, rosdep.yaml, setup.cfg) come in
# before the code, so that a change of the code rebuilds only the colcon step and what follows.

ARG ROS_DISTRO=jazzy

FROM ros:${ROS_DISTRO}-ros-base AS build
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /opt/cotransport

# The apt packages of package.xml, as rosdep resolves them (rosdep.yaml adds the pip keys that
# the public database lacks; those are left to pip below). Installed here too, so that pip
# sees and pins the same apt packages the final stage has.
COPY package.xml rosdep.yaml setup.cfg src/
COPY docker/rosdep-apt-packages.sh docker/requirements.py docker/
RUN echo "yaml file:///opt/cotransport/src/rosdep.yaml" \
        > /etc/ros/rosdep/sources.list.d/10-cotransport.list \
    && rosdep update --rosdistro "${ROS_DISTRO}" \
    && docker/rosdep-apt-packages.sh src > apt-packages.txt \
    && grep -qx "ros-${ROS_DISTRO}-rclpy" apt-packages.txt \
    && apt-get update \
    && xargs -a apt-packages.txt apt-get install -y --no-install-recommends python3-venv \
    && rm -rf /var/lib/apt/lists/*

# setup.cfg's requirements (and the record extra: bags) into the venv, apt's versions pinned
RUN python3 -m venv --system-site-packages venv \
    && python3 docker/requirements.py --constraints src/setup.cfg record > constraints.txt \
    && python3 docker/requirements.py src/setup.cfg record > requirements.txt \
    && venv/bin/pip install --constraint constraints.txt --requirement requirements.txt

# The package, built by colcon run from the venv's Python (so the executables in
# lib/cotransport start the venv's), as a plain install: the image holds no source tree.
COPY . src/
RUN . "/opt/ros/${ROS_DISTRO}/setup.sh" \
    && venv/bin/python -m colcon --log-base /tmp/colcon-log build --base-paths src \
        --build-base /tmp/colcon-build --install-base install --event-handlers console_direct+ \
    && test -x install/cotransport/lib/cotransport/cotransport-sim


FROM ros:${ROS_DISTRO}-ros-core
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ARG USER_UID=1000
ENV DEBIAN_FRONTEND=noninteractive
COPY --from=build /opt/cotransport/apt-packages.txt /opt/cotransport/
# package.xml's apt packages, and the tools docs/deploy.md uses (ros2 bag with MCAP)
RUN apt-get update \
    && xargs -a /opt/cotransport/apt-packages.txt apt-get install -y --no-install-recommends \
        "ros-${ROS_DISTRO}-ros2bag" "ros-${ROS_DISTRO}-rosbag2-storage-mcap" \
    && rm -rf /var/lib/apt/lists/*
# noble's image has a user 1000 (ubuntu); ours takes its uid, the compose files' default
RUN (userdel --remove ubuntu 2>/dev/null || true) \
    && groupadd --gid "${USER_UID}" cotransport \
    && useradd --uid "${USER_UID}" --gid "${USER_UID}" --create-home --shell /bin/bash cotransport

ENV VIRTUAL_ENV=/opt/cotransport/venv \
    PATH=/opt/cotransport/venv/bin:${PATH} \
    NUMBA_CACHE_DIR=/opt/cotransport/numba-cache \
    MPLBACKEND=Agg MPLCONFIGDIR=/tmp/matplotlib ROS_LOG_DIR=/tmp/ros-log PYTHONUNBUFFERED=1
COPY --from=build /opt/cotransport/venv /opt/cotransport/venv
# ros2 run and ros2 launch from the venv's Python: the launch file imports the project (its
# params files come from the scenario), whose pip dependencies only the venv has. Sourcing
# ROS puts /opt/ros/jazzy/bin first on PATH, so the venv's goes back in front after it.
RUN sed "1s|.*|#!${VIRTUAL_ENV}/bin/python3|" "/opt/ros/${ROS_DISTRO}/bin/ros2" \
        > "${VIRTUAL_ENV}/bin/ros2" \
    && chmod 755 "${VIRTUAL_ENV}/bin/ros2" \
    && install -d -o cotransport -g cotransport "${NUMBA_CACHE_DIR}"
COPY --from=build /opt/cotransport/install /opt/cotransport/install
# colcon's install does not byte-compile, and the nodes' user cannot write there: compile now,
# or every node start compiles the package again
RUN python3 -m compileall -q /opt/cotransport/install
COPY docker/entrypoint.sh /entrypoint.sh

USER ${USER_UID}:${USER_UID}
WORKDIR /home/cotransport
# Checked at build time, as the user that runs it: numba compiles the kernels into
# NUMBA_CACHE_DIR once, not in each container's first run (opened to every uid afterwards, for
# compose's COTRANSPORT_UID); the launch file loads under the real ros2 launch (--print
# evaluates it: no process starts, no file is written); ros2 run finds both executables. The
# log and matplotlib folders these leave in /tmp go, so that any uid makes its own.
RUN . "/opt/ros/${ROS_DISTRO}/setup.sh" && . /opt/cotransport/install/setup.sh \
    && export PATH="${VIRTUAL_ENV}/bin:${PATH}" \
    && test "$(command -v ros2)" = "${VIRTUAL_ENV}/bin/ros2" \
    && python3 -m cotransport_sim.run --compile-only \
    && chmod -R a+rwX "${NUMBA_CACHE_DIR}" \
    && ros2 launch cotransport bringup.launch.py --print > /dev/null \
    && ros2 launch cotransport bringup.launch.py --show-args \
    && ros2 run cotransport cotransport-sim --help > /dev/null \
    && ros2 run cotransport cotransport-agent --help > /dev/null \
    && rm -rf "${ROS_LOG_DIR}" "${MPLCONFIGDIR}"

ENTRYPOINT ["/entrypoint.sh"]
CMD ["launch"]
