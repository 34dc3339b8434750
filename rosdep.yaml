# rosdep keys that the public rosdep database lacks, for package.xml: each a pip package,
# because Ubuntu 24.04 (noble) has none or one too old for setup.cfg's floor. Add this file to
# rosdep's sources once (the README's colcon section shows how); every other key of
# package.xml is in the public database. The pip requirement of each key is setup.cfg's, floor
# included (tests/test_package_xml.py checks it), so that rosdep's pip installer, which finds a
# package already installed by its bare name, upgrades Ubuntu's pydantic 1 or matplotlib 3.6
# instead of taking it for installed. On noble, pip installs system-wide only with
# PIP_BREAK_SYSTEM_PACKAGES=1 (rosdep says so); docker/Dockerfile puts them in a venv instead.

python3-daqp-pip:  # the QP solver (DAQP); no Debian or Ubuntu package
  debian:
    pip:
      packages: [daqp>=0.6]
  ubuntu:
    pip:
      packages: [daqp>=0.6]
python3-matplotlib-pip:  # report.png, video; noble has 3.6.3
  debian:
    pip:
      packages: [matplotlib>=3.8]
  ubuntu:
    pip:
      packages: [matplotlib>=3.8]
python3-numba-pip:  # the compiled kernels; noble has 0.59
  debian:
    pip:
      packages: [numba>=0.60]
  ubuntu:
    pip:
      packages: [numba>=0.60]
python3-osqp-pip:  # the QP solver (OSQP 1.x); no Debian or Ubuntu package
  debian:
    pip:
      packages: [osqp>=1.0]
  ubuntu:
    pip:
      packages: [osqp>=1.0]
python3-pydantic-pip:  # the scenario schema needs pydantic 2; noble's python3-pydantic is 1.10
  debian:
    pip:
      packages: [pydantic>=2.6]
  ubuntu:
    pip:
      packages: [pydantic>=2.6]
python3-pymunk-pip:  # the physics (pymunk 7); no Debian or Ubuntu package
  debian:
    pip:
      packages: [pymunk>=7.0]
  ubuntu:
    pip:
      packages: [pymunk>=7.0]
