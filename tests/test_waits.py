"""No test waits for a message, a process or a file with a fixed sleep, nor reads a process's
output without a deadline: it waits for a condition with a deadline
(``tests.ros_harness.wait_until``, ``Probe.until``, ``delivered``, ``Output.wait_for``). Each
sleep that is not such a wait is allowed below, by file and call, with the reason."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent

ALLOWED_SLEEPS = {
    ("ros_harness.py", "time.sleep(interval_s)"): "wait_until's poll of its condition, under its "
    "deadline: the one wait every other goes through",
    ("test_ros_system.py", "time.sleep(4.0)"): "the 4 s stall of an agent (SIGSTOP) that the "
    "test is about: the behaviour under test, not a wait for something to arrive",
    ("test_ros_system.py", "time.sleep(0.0005)"): "the pace of a burst of signals, the "
    "behaviour under test",
    ("test_sweep.py", "time.sleep(0.02)"): "a poll for the sweep's outputs in a loop under a "
    "60 s deadline",
    ("test_launch.py", "time.sleep(60)"): "the forked stand-in for a node that runs until it is "
    "signalled (as STUBBORN, the executed one): the behaviour under test",
}
"""(file in tests/, the call as written): why it is not a wait for delivery."""


def _spin_as_sleep(call: ast.Call) -> bool:
    """``probe.until(lambda: False, s)``, ``spin_until(ex, lambda: False, s)``: a spin for a
    fixed time, i.e. a sleep."""
    return ast.unparse(call.func).endswith("until") and any(
        isinstance(a, ast.Lambda) and isinstance(a.body, ast.Constant) and a.body.value is False
        for a in call.args
    )


def violations(path: Path, source: str) -> list[str]:
    """What in ``source`` (the file ``path``) waits without a condition: a ``time.sleep`` not
    allowed, a spin for a fixed time, or a read of a process's output line by line outside
    :class:`tests.ros_harness.Output` (whose reads have deadlines)."""
    out = []
    name = path.name
    tree = ast.parse(source)
    sleeps = {"time.sleep"}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "time":
            sleeps |= {a.asname or a.name for a in node.names if a.name == "sleep"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            call = ast.unparse(node.func)
            if call in sleeps and (name, ast.unparse(node)) not in ALLOWED_SLEEPS:
                out.append(f"{name}:{node.lineno}: {ast.unparse(node)}")
            if _spin_as_sleep(node):
                out.append(f"{name}:{node.lineno}: a spin for a fixed time: {ast.unparse(node)}")
            if call.endswith(".readline") and name != "ros_harness.py":
                out.append(f"{name}:{node.lineno}: {call}() without a deadline")
        if isinstance(node, ast.For) and name != "ros_harness.py":
            stream = ast.unparse(node.iter)
            if stream.endswith((".stdout", ".stderr")):
                out.append(f"{name}:{node.lineno}: for ... in {stream} without a deadline")
    return out


def test_no_test_waits_with_a_fixed_sleep_or_reads_output_without_a_deadline():
    found = []
    used = set()
    for path in sorted(TESTS.glob("*.py")):
        source = path.read_text()
        found += violations(path, source)
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Call):
                used.add((path.name, ast.unparse(node)))
    assert found == [], "\n".join(found)
    assert set(ALLOWED_SLEEPS) <= used, set(ALLOWED_SLEEPS) - used  # no stale exception


def test_the_check_finds_what_it_forbids():
    """It can fail: each kind of wait it forbids, in a made-up test file."""
    source = (
        "import time\n"
        "from time import sleep as nap\n"
        "def test_x(probe, proc):\n"
        "    time.sleep(0.1)\n"
        "    nap(1)\n"
        "    probe.until(lambda: False, 0.3)\n"
        "    line = proc.stderr.readline()\n"
        "    for line in proc.stdout:\n"
        "        pass\n"
    )
    found = violations(Path("test_made_up.py"), source)
    assert sorted(int(f.split(":")[1]) for f in found) == [4, 5, 6, 7, 8], found
