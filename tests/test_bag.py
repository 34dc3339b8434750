"""rosbag2 (MCAP) records: one message per step on every sensor and wrench topic, one status per
step on every diagnostics topic, and the recorded ground truth equal to trajectory.csv."""

from __future__ import annotations

import collections
import csv
from pathlib import Path

import numpy as np
import pytest

from cotransport_sim.recording import write_outputs
from cotransport_sim.run import main as run_main
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, ConfigError, load_scenario
from tests.extras import need

need("ros", "rclpy")
rosbag2 = need("record", "rosbags.rosbag2")
typesys = need("record", "rosbags.typesys")

AGENTS = load_scenario(DEFAULT_CONFIG).agent_names()
FOLLOWERS = [a for a in AGENTS if a != "leader"]


def read_bag(path: Path):
    """Per-topic message counts (for a ``diagnostics`` topic: its statuses, one per step, however
    batched), and the /load/odom messages as (t, x, y) rows (the twist is in the body frame,
    REP-105, so it is not compared here)."""
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    counts: collections.Counter[str] = collections.Counter()
    truth = []
    meta = (path / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in meta
    with rosbag2.Reader(path) as reader:
        # message definitions are in the bag (ros2 bag and Foxglove decode without the types)
        assert all(c.msgdef.data for c in reader.connections)
        for conn, t, raw in reader.messages():
            if conn.topic.endswith("/diagnostics"):
                counts[conn.topic] += len(store.deserialize_cdr(raw, conn.msgtype).status)
            else:
                counts[conn.topic] += 1
            if conn.topic == "/load/odom":
                m = store.deserialize_cdr(raw, conn.msgtype)
                p = m.pose.pose.position
                truth.append((t * 1e-9, p.x, p.y))
    return counts, np.array(truth)


def per_step_topics() -> list[str]:
    topics = [f"/{a}/{kind}" for a in AGENTS for kind in ("odom", "wrench", "diagnostics")]
    return topics + [f"/{a}/scan" for a in FOLLOWERS]


def check_counts(counts, steps: int) -> None:
    for topic in per_step_topics():
        assert counts[topic] == steps, topic
    assert counts["/load/odom"] == counts["/clock"] == steps + 1  # and the end of the last step


def read_trajectory(path: Path) -> np.ndarray:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r[k]) for k in ("t", "x", "y")] for r in rows])


def test_an_in_process_bag_has_one_message_per_step_and_the_trajectory(tmp_path):
    bag = tmp_path / "bag"
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=1.0, bag=bag)
    write_outputs(rec, tmp_path / "out", report=False)
    counts, truth = read_bag(bag)
    check_counts(counts, 100)
    assert counts["/obstacles"] == 10  # a moving obstacle: re-published at 10 Hz
    assert counts["/scene_markers"] == 5  # the RViz scene at 5 Hz
    np.testing.assert_array_equal(truth[1:], read_trajectory(tmp_path / "out" / "trajectory.csv"))


def offered_qos(bag: Path) -> dict[str, list]:
    """Each topic's offered QoS profiles as the bag's metadata holds them (rosbags)."""
    with rosbag2.Reader(bag) as reader:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in reader.connections}


def check_offered_qos(bag: Path) -> None:
    """rosbag2's ``offered_qos_profiles`` for what a replay into RViz needs: ``/obstacles``
    and ``/tf_static`` transient local (a late display still gets them), ``/clock`` and the
    sensors reliable and volatile, the wrenches with their liveliness lease."""
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

    qos = offered_qos(bag)
    assert all(len(q) == 1 for q in qos.values()), qos
    for topic in ("/obstacles", "/tf_static"):
        (q,) = qos[topic]
        assert (q.reliability, q.durability) == (
            QosReliability.RELIABLE,
            QosDurability.TRANSIENT_LOCAL,
        ), topic
        assert (q.history, q.depth) == (QosHistory.KEEP_LAST, 1), topic
    for topic in ("/clock", "/load/odom", "/follower_1/odom", "/follower_1/scan", "/tf"):
        (q,) = qos[topic]
        assert (q.reliability, q.durability) == (QosReliability.RELIABLE, QosDurability.VOLATILE)
        assert q.history == QosHistory.KEEP_LAST and q.depth >= 10, topic
    (w,) = qos["/follower_1/wrench"]
    assert w.liveliness == QosLiveliness.AUTOMATIC
    assert (w.liveliness_lease_duration.sec, w.liveliness_lease_duration.nsec) == (1, 500_000_000)
    assert (w.deadline.sec, w.deadline.nsec) == (9223372036, 854775807)  # infinite, as rosbag2


def test_an_in_process_bag_holds_tf_and_each_topics_offered_qos(tmp_path):
    bag = tmp_path / "bag"
    run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=0.5, bag=bag)
    check_offered_qos(bag)
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    tf, static = [], []
    with rosbag2.Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic in ("/tf", "/tf_static"):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                (static if conn.topic == "/tf_static" else tf).append(msg)
    assert len(tf) == 51 and len(static) == 1
    assert {(t.header.frame_id, t.child_frame_id) for t in tf[0].transforms} == {
        ("world", "load"),
        ("world", "load_aligned"),
    }
    children = {t.child_frame_id: t.header.frame_id for t in static[0].transforms}
    assert {children[f"{a}/odom"] for a in AGENTS} == {"world"}
    assert {children[f"{a}/laser_0"] for a in FOLLOWERS} == {"load"}
    # the odometry of each agent in frames of its own, covariances never zero
    with rosbag2.Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/follower_2/odom"]
        conn, _, raw = next(iter(reader.messages(connections=conns)))
    odom = store.deserialize_cdr(raw, conn.msgtype)
    assert (odom.header.frame_id, odom.child_frame_id) == ("follower_2/odom", "follower_2/load")
    diag = odom.pose.covariance.reshape(6, 6).diagonal()
    assert np.all(diag >= 1e-6) and np.all(odom.twist.covariance.reshape(6, 6).diagonal() > 0)


def test_recording_into_an_existing_folder_is_a_one_line_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match="exists already"):
        run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=0.1, bag=tmp_path)
    with pytest.raises(SystemExit) as e:
        run_main(["--duration", "0.1", "--record", str(tmp_path), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("config error: --record:")


def test_transforms_of_a_step_place_the_load_and_the_lasers():
    """``world -> load`` is the true pose, ``world -> load_aligned`` the COM with world axes,
    and ``load -> <agent>/laser_<k>`` each laser's mount (what /tf and /tf_static carry where
    tf2_msgs exists)."""
    from cotransport_msgs_py.wire import quaternion_to_yaw
    from cotransport_sim.bag import StepMessages
    from cotransport_sim.episode import Episode

    sc = load_scenario(DEFAULT_CONFIG, {"load.initial": {"x": 1.0, "y": -2.0, "theta": 0.4}})
    ep = Episode(sc)
    msgs = StepMessages(ep)
    load, aligned = msgs.transforms()
    s = ep.world.state()

    def planar(t):
        r = t.transform.rotation
        return (
            t.transform.translation.x,
            t.transform.translation.y,
            quaternion_to_yaw(r.x, r.y, r.z, r.w),
        )

    assert (load.header.frame_id, load.child_frame_id) == ("world", "load")
    np.testing.assert_allclose(planar(load), (s.x, s.y, s.theta), atol=1e-12)
    assert (aligned.header.frame_id, aligned.child_frame_id) == ("world", "load_aligned")
    np.testing.assert_allclose(planar(aligned), (s.x, s.y, 0.0), atol=1e-12)
    static = {t.child_frame_id: t for t in msgs.static_transforms()}
    assert set(static) == {f"{a}/laser_0" for a in FOLLOWERS} | {f"{a}/odom" for a in AGENTS}
    for a in AGENTS:  # each agent's odometry frame (REP-105 odom) coincides with the world
        assert static[f"{a}/odom"].header.frame_id == "world"
        assert planar(static[f"{a}/odom"]) == (0.0, 0.0, 0.0)
    for a, spec in zip(AGENTS, sc.agents, strict=True):
        for k, las in enumerate(spec.lasers):
            t = static[f"{a}/laser_{k}"]
            assert t.header.frame_id == "load"
            np.testing.assert_allclose(planar(t), las.mount, atol=1e-12)


def test_scene_markers_place_the_load_the_agents_their_forces_hits_and_the_path():
    """/scene_markers of a step, hand-worked: the load outline at the true pose, each agent at
    its attachment midpoint, its force arrow 0.02 m per newton, its laser hits where the
    report puts them, and the desired circle (centre (0, 3), radius 3)."""
    from cotransport_msgs_py.types import Wrench
    from cotransport_sim.bag import StepMessages
    from cotransport_sim.episode import Episode

    sc = load_scenario(DEFAULT_CONFIG, {"load.initial": {"x": 0.0, "y": 0.0, "theta": 0.4}})
    ep = Episode(sc)
    for _ in range(30):
        ep.step({"follower_1": Wrench(10.0, 0.0, 0.0, ep.t_ns)})
    topic, msg = StepMessages(ep).scene()
    assert topic == "/scene_markers"
    by = {(m.ns, m.id): m for m in msg.markers}
    assert all(m.header.frame_id == "world" for m in msg.markers)
    s = ep.world.state()
    c, si = np.cos(s.theta), np.sin(s.theta)
    rot = np.array([[c, -si], [si, c]])
    outline = np.array(sc.load.vertices()) @ rot.T + [s.x, s.y]
    pts = np.array([(p.x, p.y) for p in by[("load", 0)].points])
    np.testing.assert_allclose(pts, np.vstack([outline, outline[:1]]), atol=1e-12)
    names = sc.agent_names()
    for i, (name, spec) in enumerate(zip(names, sc.agents, strict=True)):
        mid = 0.5 * (np.array(spec.attachments[0]) + np.array(spec.attachments[1]))
        want = rot @ mid + [s.x, s.y]
        dot = by[(f"agents/{spec.role}", i)]
        np.testing.assert_allclose([dot.pose.position.x, dot.pose.position.y], want, atol=1e-12)
        assert by[("names", i)].text == name
        tail, tip = by[("forces", i)].points
        force = (10.0, 0.0) if name == "follower_1" else (0.0, 0.0)
        np.testing.assert_allclose([tip.x - tail.x, tip.y - tail.y], 0.02 * np.array(force))
    hits = np.concatenate(
        [np.array([(p.x, p.y) for p in by[("hits", i)].points]).reshape(-1, 2) for i in range(4)]
    )
    assert hits.shape[0] >= 5
    np.testing.assert_allclose(hits, ep.steps[-1].hits, atol=1e-12)
    path = np.array([(p.x, p.y) for p in by[("desired", 0)].points])
    assert path.shape[0] == 301  # every 0.1 s over the 30 s run
    np.testing.assert_allclose(np.hypot(path[:, 0], path[:, 1] - 3.0), 3.0, atol=1e-9)
