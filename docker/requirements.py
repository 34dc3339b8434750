"""The pip requirements of setup.cfg, for the image's venv (docker/Dockerfile), without the
code (so that the dependency layers are built before the code is copied in).

    python3 docker/requirements.py SETUP_CFG [EXTRA ...]                # install_requires + extras
    python3 docker/requirements.py --constraints SETUP_CFG [EXTRA ...]  # NAME==VERSION pins

``--constraints`` pins each of those requirements that this interpreter already has installed
at a version that meets the requirement's floor (apt's numpy, scipy, PyYAML, Pillow, tqdm,
seen through ``--system-site-packages``) to that version: pip then installs no second copy
into the venv (apt's ROS message modules are built against apt's numpy), and fails loudly if a
dependency wants another. One that apt has too old is left to pip, which installs a newer one
into the venv, leaving apt's alone.
"""

from __future__ import annotations

import configparser
import re
import sys
from importlib import metadata


def requirements(setup_cfg: str, extras: list[str]) -> list[str]:
    cfg = configparser.ConfigParser()
    cfg.read(setup_cfg)
    blocks = [cfg["options"]["install_requires"]]
    blocks += [cfg["options.extras_require"][extra] for extra in extras]
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def _release(version: str) -> tuple[int, ...]:
    """The leading release numbers of a version (``1.26.4+ds`` -> (1, 26, 4))."""
    match = re.match(r"\d+(\.\d+)*", version)
    if match is None:
        raise ValueError(f"not a version: {version!r}")
    return tuple(int(part) for part in match.group().split("."))


def constraints(reqs: list[str]) -> list[str]:
    pins = []
    for req in reqs:
        match = re.fullmatch(r"([A-Za-z0-9_.-]+)(\[[^\]]*\])?>=([0-9.]+)", req.replace(" ", ""))
        if match is None:
            raise ValueError(f"{req!r}: setup.cfg's requirements are NAME>=FLOOR")
        name, _, floor = match.groups()
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
        if _release(installed) >= _release(floor):
            pins.append(f"{name}=={installed}")
    return pins


def main(argv: list[str]) -> int:
    pin = argv[:1] == ["--constraints"]
    args = argv[1:] if pin else argv
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    reqs = requirements(args[0], args[1:])
    print("\n".join(constraints(reqs) if pin else reqs))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
