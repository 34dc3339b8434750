# The cotransport image: ROS 2 Jazzy from apt (system rclpy, the ros2 CLI, tf2_msgs, rosbag2,
# sros2) with the project installed on it, as the README's "system ROS" path says, and built
# as a ROS package with colcon. Build it from the repository root:
#   docker build -f docker/Dockerfile -t cotransport:jazzy .
# The command picks what runs (docker/entrypoint.sh): launch, sim, agent, or any command.
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive PYTHONUNBUFFERED=1 MPLBACKEND=Agg

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-yaml \
        ros-jazzy-rclpy ros-jazzy-launch-ros ros-jazzy-rmw-fastrtps-cpp ros-jazzy-sros2 \
        ros-jazzy-builtin-interfaces ros-jazzy-diagnostic-msgs ros-jazzy-geometry-msgs \
        ros-jazzy-nav-msgs ros-jazzy-rosgraph-msgs ros-jazzy-sensor-msgs ros-jazzy-std-msgs \
        ros-jazzy-std-srvs ros-jazzy-tf2-msgs ros-jazzy-visualization-msgs \
        ros-jazzy-rosbag2-storage-mcap ros-jazzy-simulation-interfaces \
    && rm -rf /var/lib/apt/lists/*

# pip keeps apt's numpy: the ROS message extensions are built against it.
RUN python3 -c 'import numpy; print(f"numpy=={numpy.__version__}")' > /etc/pip-constraints.txt
ENV PIP_CONSTRAINT=/etc/pip-constraints.txt PIP_NO_CACHE_DIR=1

WORKDIR /cotransport/src
COPY . .
# The README's system-ROS install (PyPI for what apt lacks or has too old: pydantic 2, numba,
# osqp, daqp, pymunk...); the ROS wheels (the `ros` extra) are not installed.
RUN pip install --break-system-packages -e ".[dev]"
# numba compiles the kernels into __pycache__ here, once, not in each container's first run
RUN python3 -m cotransport_sim.run --compile-only
# The ROS package (package.xml, setup.py data files, launch/): ros2 run and ros2 launch.
RUN source /opt/ros/jazzy/setup.bash \
    && colcon build --symlink-install --base-paths /cotransport/src \
        --build-base /cotransport/build --install-base /cotransport/install \
    && rm -rf log

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["launch"]
