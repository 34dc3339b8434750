"""``--help`` of the node executables (``ros2 run cotransport cotransport-sim --help``,
``cotransport-agent --help``): the node's documentation, without starting ROS."""

from __future__ import annotations

import sys

ROS_ARGS = "[--ros-args [-r __ns:=NAMESPACE] [--params-file FILE] [-p NAME:=VALUE] ...]"


def print_help_if_asked(argv: list[str], prog: str, doc: str | None) -> bool:
    """Print the usage line and ``doc`` when ``-h`` or ``--help`` comes before any
    ``--ros-args`` in ``argv`` (``argv[0]`` is the program); returns whether it did."""
    args = argv[1:]
    mine = args[: args.index("--ros-args")] if "--ros-args" in args else args
    if not {"-h", "--help"} & set(mine):
        return False
    print(f"usage: {prog} {ROS_ARGS}\n\n{(doc or '').strip()}", file=sys.stdout)
    return True
