"""The ament_python package (colcon, ``ros2 run cotransport ...``, ``ros2 launch cotransport
bringup.launch.py``) and the pip distribution: the metadata is in setup.cfg, the version is
package.xml's, and the files a ROS install needs under share/ are listed here."""

from glob import glob
from pathlib import Path
from xml.etree import ElementTree

from setuptools import setup

HERE = Path(__file__).parent
PACKAGE = "cotransport"
CONFIG_FILES = sorted(f for ext in ("yaml", "rviz", "json") for f in glob(f"config/*.{ext}"))
"""The scenarios, the RViz config and the Foxglove layout."""


def _version() -> str:
    """package.xml's <version>: the one place the version is written."""
    return ElementTree.parse(HERE / "package.xml").getroot().findtext("version").strip()


setup(
    version=_version(),
    # here, not in setup.cfg: setuptools turns setup.cfg's into a SpecifierSet, whose repr
    # colcon's introspection of setup.py cannot parse ("Failed <<< cotransport")
    python_requires=">=3.11",
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/config", CONFIG_FILES),
    ],
)
