"""Where the package finds its data files (cotransport_sim.share): the share directory that the
ament index along AMENT_PREFIX_PATH names, else the checkout; and the nodes' --help."""

from __future__ import annotations

from pathlib import Path

from cotransport_agent.cli import print_help_if_asked
from cotransport_sim import share

REPO = Path(__file__).resolve().parents[1]


def _prefix(root: Path, name: str, *, indexed: bool, config: bool = True) -> Path:
    prefix = root / name
    (prefix / "share" / "cotransport").mkdir(parents=True)
    if config:
        (prefix / "share" / "cotransport" / "config").mkdir()
    if indexed:
        marker = prefix / share.RESOURCE_INDEX / "cotransport"
        marker.parent.mkdir(parents=True)
        marker.touch()
    return prefix


def test_the_first_prefix_whose_index_lists_the_package_wins(tmp_path, monkeypatch):
    bare = _prefix(tmp_path, "bare", indexed=False)  # a share folder without the index marker
    overlay = _prefix(tmp_path, "overlay", indexed=True)
    underlay = _prefix(tmp_path, "underlay", indexed=True)
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{bare}::{overlay}:{underlay}")
    assert share.share_dir() == overlay / "share" / "cotransport"
    assert share.data_dir("config") == overlay / "share" / "cotransport" / "config"


def test_without_an_install_the_files_are_the_checkouts(tmp_path, monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    assert share.share_dir() is None
    assert share.data_dir("config") == REPO / "config"
    # an installed package without that folder falls back to the checkout too
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(_prefix(tmp_path, "p", indexed=True, config=False)))
    assert share.data_dir("config") == REPO / "config"


def test_help_is_asked_before_the_ros_arguments_only(capsys):
    assert print_help_if_asked(["exe", "--help"], "exe", "Doc.\n")
    assert capsys.readouterr().out.startswith("usage: exe [--ros-args")
    assert print_help_if_asked(["exe", "-h", "--ros-args", "-r", "__ns:=/a"], "exe", None)
    capsys.readouterr()
    assert not print_help_if_asked(["exe", "--ros-args", "--help"], "exe", "Doc.")
    assert not print_help_if_asked(["exe"], "exe", "Doc.")
    assert capsys.readouterr().out == ""
