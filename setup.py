"""The ament_python side of the package (colcon, ``ros2 launch cotransport bringup.launch.py``):
the files a ROS install needs under share/. Everything else is in pyproject.toml."""

from glob import glob

from setuptools import setup

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/cotransport"]),
        ("share/cotransport", ["package.xml"]),
        ("share/cotransport/launch", glob("launch/*.launch.py")),
        ("share/cotransport/config", glob("config/*.yaml") + glob("config/*.rviz")),
    ],
    # ros2 run looks for a package's executables in lib/<package>/
    options={
        "install": {"install_scripts": "$base/lib/cotransport"},
        "develop": {"script_dir": "$base/lib/cotransport"},
    },
)
