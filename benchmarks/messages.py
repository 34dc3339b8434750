"""A lockstep step's sensor and wrench messages on the wire: written and read as CDR bytes
(:mod:`cotransport_msgs_py.step_cdr`, what the nodes do), beside building and converting the
ROS message objects with rclpy's (de)serialization (the anchor).

The messages are those of one step of config/default.yaml: every agent's odometry and
``/load/odom``, the followers' scans (360 beams) and every agent's wrench. Simulator side: write
the odometries and scans, read the wrenches; agent side (all agents together): read their
odometry and scans, write their wrenches."""

from __future__ import annotations

from benchmarks.common import Row, faster, median_time
from cotransport_msgs_py.step_cdr import (
    laser_scan_bytes,
    odometry_bytes,
    read_laser_scan,
    read_odometry,
    read_wrench_stamped,
    wrench_bytes,
)
from cotransport_msgs_py.types import Wrench
from cotransport_sim.bag import StepMessages
from cotransport_sim.episode import Episode
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario


def run(quick: bool) -> list[Row]:
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import LaserScan

    from cotransport_msgs_py.convert import (
        laser_scan_to_scan,
        load_state_to_odometry,
        msg_to_wrench,
        odometry_to_load_state,
        scan_to_laser_scan,
        wrench_to_msg,
    )

    ep = Episode(load_scenario(DEFAULT_CONFIG))
    ep.step({})
    names = ep.scenario.agent_names()
    messages = StepMessages(ep)
    pv, tv, scan_time = messages.pose_var, messages.twist_var, messages.scan_time
    odoms = [(ep.readings[a].odom, ep.readings[a].stamp_ns) for a in names]
    truth = (ep.world.state(), ep.t_ns)
    scans = [s for a in names for s in ep.readings[a].scans]
    mounts = [s.mount for s in scans]
    wrenches = [Wrench(3.0 + k, -1.5, 0.25 * k, ep.t_ns) for k in range(len(names))]

    def sim_bytes() -> tuple[list[bytes], list[Wrench]]:
        out = [odometry_bytes(s, t, pose_variance=pv, twist_variance=tv) for s, t in odoms]
        out.append(odometry_bytes(*truth))
        out += [laser_scan_bytes(s, scan_time) for s in scans]
        return out, [read_wrench_stamped(w).wrench() for w in wire_wrenches]

    def sim_objects() -> tuple[list[bytes], list[Wrench]]:
        msgs = [load_state_to_odometry(s, t, pose_variance=pv, twist_variance=tv) for s, t in odoms]
        msgs.append(load_state_to_odometry(*truth))
        msgs += [scan_to_laser_scan(s, scan_time) for s in scans]
        return [serialize_message(m) for m in msgs], [
            msg_to_wrench(deserialize_message(w, WrenchStamped)) for w in wire_wrenches
        ]

    def agents_bytes() -> tuple[list, list, list[bytes]]:
        states = [read_odometry(o).load_state() for o in wire_odoms]
        got = [read_laser_scan(s).scan(m) for s, m in zip(wire_scans, mounts, strict=True)]
        return states, got, [wrench_bytes(w) for w in wrenches]

    def agents_objects() -> tuple[list, list, list[bytes]]:
        states = [odometry_to_load_state(deserialize_message(o, Odometry))[0] for o in wire_odoms]
        got = [
            laser_scan_to_scan(deserialize_message(s, LaserScan), m)
            for s, m in zip(wire_scans, mounts, strict=True)
        ]
        return states, got, [serialize_message(wrench_to_msg(w)) for w in wrenches]

    wire_wrenches = [serialize_message(wrench_to_msg(w)) for w in wrenches]
    sent, taken = sim_bytes()
    wire_odoms, wire_scans = sent[: len(names)], sent[len(names) + 1 :]
    typed = [Odometry] * (len(names) + 1) + [LaserScan] * len(scans)
    if [deserialize_message(b, t) for b, t in zip(sent, typed, strict=True)] != [
        deserialize_message(b, t) for b, t in zip(sim_objects()[0], typed, strict=True)
    ] or taken != sim_objects()[1]:
        raise AssertionError("the CDR codec and rclpy disagree on the simulator's messages")
    ours, anchor = agents_bytes(), agents_objects()
    if ours[:2] != anchor[:2] or [deserialize_message(b, WrenchStamped) for b in ours[2]] != [
        deserialize_message(b, WrenchStamped) for b in anchor[2]
    ]:
        raise AssertionError("the CDR codec and rclpy disagree on the agents' messages")

    repeats, inner = (5, 20) if quick else (30, 50)
    n, k = len(names), len(scans)
    rows = []
    for side, fast, slow, what in (
        (
            "simulator",
            sim_bytes,
            sim_objects,
            f"writes {n + 1} odometries, {k} scans, reads {n} wrenches",
        ),
        (
            "agents (all together)",
            agents_bytes,
            agents_objects,
            f"read {n} odometries, {k} scans, write {n} wrenches",
        ),
    ):
        t_ours = median_time(fast, repeats, inner) * 1e6
        t_anchor = median_time(slow, repeats, inner) * 1e6
        rows.append(
            Row(
                f"sensor and wrench messages, {side}: one step as CDR bytes (step_cdr)",
                t_ours,
                "µs",
                anchor="message objects and rclpy's (de)serialization",
                anchor_value=t_anchor,
                note=f"{faster(t_anchor / t_ours)}; {what} (default.yaml); the same "
                "messages and values",
                extra={"speedup": t_anchor / t_ours},
            )
        )
    return rows
