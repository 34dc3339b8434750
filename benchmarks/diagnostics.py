"""Per-step diagnostics on the wire: written and read as CDR bytes (what the nodes do), beside
building and converting ``diagnostic_msgs`` message objects (the anchor), per agent and step.

The diagnostics are a follower's own, from a short in-process run of config/default.yaml, sent
in batches of ``diagnostics_batch`` (10) steps as the agent node sends them."""

from __future__ import annotations

from benchmarks.common import Row, faster, median_time
from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import make_controller
from cotransport_msgs_py.diagnostics_cdr import BatchWriter, steps_from_cdr
from cotransport_msgs_py.diagnostics_wire import status_fields
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

BATCH = 10
AGENT = "follower_1"


def follower_diagnostics(steps: int) -> list[tuple[int, dict]]:
    """``(stamp_ns, summary diagnostics)`` of ``AGENT``'s first ``steps`` steps of the closed
    loop (:func:`~cotransport_sim.run.run_scenario`), as the agent node sends them."""
    scenario = load_scenario(DEFAULT_CONFIG)
    out: list[tuple[int, dict]] = []

    def factory(cfg: AgentConfig):
        controller = make_controller(cfg)
        if cfg.name != AGENT:
            return controller
        step = controller.step

        def noted(obs):
            cmd = step(obs)
            out.append((obs.stamp_ns, {**cmd.summary_diagnostics(), "rejected_inputs": 0}))
            return cmd

        controller.step = noted
        return controller

    run_scenario(scenario, duration_s=steps / scenario.timing.control_hz, factory=factory)
    return out[:steps]


def run(quick: bool) -> list[Row]:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    from cotransport_msgs_py.convert import (
        diagnostics_array,
        diagnostics_status,
        msg_to_diagnostics_batch,
    )

    steps = follower_diagnostics(BATCH * (3 if quick else 20))
    batches = [steps[i : i + BATCH] for i in range(0, len(steps), BATCH)]
    writer = BatchWriter()

    def write_bytes() -> list[bytes]:
        out = []
        for batch in batches:
            for stamp, diag in batch:
                writer.add(*status_fields(AGENT, diag, stamp))
            out.append(writer.take(batch[-1][0]))
        return out

    def write_objects() -> list[bytes]:
        return [
            serialize_message(
                diagnostics_array(b[-1][0], [diagnostics_status(AGENT, d, t) for t, d in b])
            )
            for b in batches
        ]

    wire = write_bytes()
    if [deserialize_message(w, DiagnosticArray) for w in wire] != [
        deserialize_message(w, DiagnosticArray) for w in write_objects()
    ]:
        raise AssertionError("the CDR writer and rclpy disagree on a message")
    if [steps_from_cdr(w) for w in wire] != [
        msg_to_diagnostics_batch(deserialize_message(w, DiagnosticArray)) for w in wire
    ]:
        raise AssertionError("the CDR reader and the message converter disagree")

    def read_bytes() -> None:
        for w in wire:
            steps_from_cdr(w)

    def read_objects() -> None:
        for w in wire:
            msg_to_diagnostics_batch(deserialize_message(w, DiagnosticArray))

    repeats = 5 if quick else 30
    per_step = 1e6 / len(steps)
    rows = []
    for side, ours, anchor, what in (
        ("agent", write_bytes, write_objects, "status_fields + BatchWriter"),
        ("simulator", read_bytes, read_objects, "steps_from_cdr"),
    ):
        t_ours = median_time(ours, repeats) * per_step
        t_anchor = median_time(anchor, repeats) * per_step
        rows.append(
            Row(
                f"diagnostics, {side} side: one step's status as CDR bytes ({what})",
                t_ours,
                "µs",
                anchor="message objects and rclpy's (de)serialization",
                anchor_value=t_anchor,
                note=f"{faster(t_anchor / t_ours)}; batches of {BATCH}, a follower's "
                f"summary ({len(steps[0][1])} values); the same messages and steps",
                extra={"speedup": t_anchor / t_ours},
            )
        )
    return rows
