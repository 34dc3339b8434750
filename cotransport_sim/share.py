"""Where the package's data files are: the share directory of a ROS install, else the checkout.

colcon installs ``config/`` and ``launch/`` into ``<prefix>/share/cotransport/`` and registers
the package in the ament index (``<prefix>/share/ament_index/resource_index/packages/
cotransport``). :func:`share_dir` finds it along ``AMENT_PREFIX_PATH`` as
``ament_index_python.get_package_share_directory`` does (that module is not on the package
index, and this is all of it that we need). Without a ROS install (pip, an editable checkout)
the files are found in the source tree next to the packages.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = "cotransport"
SOURCE_ROOT = Path(__file__).resolve().parent.parent
"""The checkout holding this module (an editable install, ``--symlink-install``, the tests)."""
RESOURCE_INDEX = Path("share") / "ament_index" / "resource_index" / "packages"


def share_dir(package: str = PACKAGE) -> Path | None:
    """``<prefix>/share/<package>`` of the first prefix in ``AMENT_PREFIX_PATH`` whose ament
    index lists the package (the overlay that comes first wins), or None."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / RESOURCE_INDEX / package).is_file():
            return Path(prefix) / "share" / package
    return None


def data_dir(name: str) -> Path:
    """The package's data folder ``name`` (``config``, ``launch``): in the installed share
    directory if there is one that holds it, else in the source tree."""
    share = share_dir()
    if share is not None and (share / name).is_dir():
        return share / name
    return SOURCE_ROOT / name
