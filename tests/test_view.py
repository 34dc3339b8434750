"""The live Foxglove view: a WebSocket client subscribes during a short in-process run and
checks the channels and that what arrives matches the run's record (the load where the state
says, the scans, the forces); without the extra, ``--view`` exits 2 with one line."""

from __future__ import annotations

import json
import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cotransport_sim import run
from cotransport_sim.scenario import DEFAULT_CONFIG, ConfigError, load_scenario
from tests.extras import need
from tests.ros_harness import wait_until

foxglove = need("view", "foxglove")
websockets_sync = need("dev", "websockets.sync.client")

from cotransport_sim.view import (  # noqa: E402
    VIEW_LOAD_CHANNEL,
    VIEW_SCENE_CHANNEL,
    LiveView,
    agent_topic,
    barrier_color,
    layout,
    point_clearances,
    scans_topic,
)

SUBPROTOCOL = "foxglove.sdk.v1"
"""The Foxglove WebSocket protocol as foxglove-sdk 0.30 names it."""
DURATION_S = 1.0
LAYOUT = Path(__file__).resolve().parents[1] / "config" / "foxglove_layout.json"


# -- a minimal protobuf wire reader (no protobuf package here) ---------------------------------
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return out, i


def _fields(buf: bytes) -> dict[int, list]:
    """Field number -> values (ints for varints, floats for doubles, bytes for the rest)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(buf, i)
        elif wire == 1:
            v, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            v, i = buf[i : i + n], i + n
        elif wire == 5:
            v, i = struct.unpack_from("<f", buf, i)[0], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(num, []).append(v)
    return out


def _only_field(encoded: bytes) -> int:
    """The field number of a message with one field set (to read field numbers from the SDK)."""
    (num,) = _fields(encoded)
    return num


@pytest.fixture(scope="module")
def streamed():
    """A 1 s run of the default scene with the view on and a client subscribed to every
    channel: (advertised channels, messages by topic as (log time, payload), record)."""
    sc = load_scenario(DEFAULT_CONFIG)
    view = LiveView(sc, port=0, duration_s=DURATION_S).start()
    try:
        with websockets_sync.connect(
            f"ws://127.0.0.1:{view.port}", subprotocols=[SUBPROTOCOL], open_timeout=30
        ) as ws:
            channels = {}
            deadline = time.monotonic() + 30
            while not channels and time.monotonic() < deadline:
                msg = json.loads(ws.recv(timeout=30))
                if msg["op"] == "advertise":
                    channels = {c["id"]: c for c in msg["channels"]}
            subs = [{"id": cid, "channelId": cid} for cid in channels]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            assert wait_until(view.load_ch.has_sinks, 30), "the subscription did not reach it"
            rec = run.run_scenario(sc, duration_s=DURATION_S, observer=view.publish)
            view.close()
            got: dict[str, list[tuple[int, bytes]]] = {}
            try:
                while True:
                    data = ws.recv(timeout=2)
                    if isinstance(data, bytes) and data[0] == 0x01:
                        sub, stamp = struct.unpack_from("<IQ", data, 1)
                        got.setdefault(channels[sub]["topic"], []).append((stamp, data[13:]))
            except (TimeoutError, Exception) as e:  # the server closed: everything is in
                if not isinstance(e, TimeoutError) and "Closed" not in type(e).__name__:
                    raise
    finally:
        view.close()
    return sc, channels, got, rec


def _step_of(rec, t: float) -> int:
    k = int(np.argmin(np.abs(np.asarray(rec.t) - t)))
    assert abs(rec.t[k] - t) < 1e-9
    return k


def test_every_channel_is_advertised_with_its_schema(streamed):
    sc, channels, _, _ = streamed
    by_topic = {c["topic"]: c for c in channels.values()}
    names = sc.agent_names()
    expected = {VIEW_SCENE_CHANNEL, VIEW_LOAD_CHANNEL}
    expected |= {agent_topic(n) for n in names} | {scans_topic(n) for n in names}
    assert set(by_topic) == expected
    assert by_topic[VIEW_SCENE_CHANNEL]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic[scans_topic("leader")]["schemaName"] == "foxglove.PointCloud"
    assert by_topic[VIEW_LOAD_CHANNEL]["encoding"] == "json"
    schema = json.loads(by_topic[agent_topic("follower_1")]["schema"])
    assert {"force_n", "psi", "fx", "fy", "mz"} <= set(schema["properties"])


def test_the_load_is_where_the_record_says_at_the_view_rate(streamed):
    _, _, got, rec = streamed
    frames = got[VIEW_LOAD_CHANNEL]
    assert len(frames) >= 0.9 * DURATION_S * 20
    stamps = np.array([s for s, _ in frames])
    assert np.all(np.diff(stamps)[:-1] >= 50_000_000 - 1)  # at most 20 Hz of sim time
    for stamp, payload in frames:
        msg = json.loads(payload)
        assert msg["t"] == pytest.approx(stamp * 1e-9, abs=1e-12)
        k = _step_of(rec, msg["t"])
        x, y, th = rec.states[k][:3]
        assert (msg["x"], msg["y"], msg["theta"]) == pytest.approx((x, y, th), abs=1e-12)
        assert msg["min_clearance_m"] == pytest.approx(rec.clearance[k], abs=1e-12)
    last = json.loads(frames[-1][1])
    assert last["t"] == pytest.approx(rec.t[-1])  # the last step is always sent
    assert last["x"] > 0.01  # the load moved during the run


def test_agents_carry_the_applied_wrench_and_trust(streamed):
    sc, _, got, rec = streamed
    for name in sc.agent_names():
        frames = got[agent_topic(name)]
        assert frames
        for _, payload in frames:
            msg = json.loads(payload)
            k = _step_of(rec, msg["t"])
            fx, fy, mz = rec.agents[name].forces[k]
            assert (msg["fx"], msg["fy"], msg["mz"]) == pytest.approx((fx, fy, mz), abs=1e-12)
            assert msg["force_n"] == pytest.approx(math.hypot(fx, fy), abs=1e-12)
            if msg["role"] == "follower":
                assert msg["psi"] == pytest.approx(rec.agents[name].trust[k], abs=1e-12)
        assert any(json.loads(p)["force_n"] > 0 for _, p in frames)


def test_scans_are_the_recorded_hits_in_the_world_frame(streamed):
    sc, _, got, rec = streamed
    m = foxglove.messages
    data_field = _only_field(m.PointCloud(data=b"x").encode())
    stamp = got[VIEW_LOAD_CHANNEL][len(got[VIEW_LOAD_CHANNEL]) // 2][0]
    k = _step_of(rec, stamp * 1e-9)
    clouds = []
    for name in sc.agent_names():
        payload = dict(got[scans_topic(name)])[stamp]
        raw = _fields(payload).get(data_field, [b""])[0]  # no hit: no data
        clouds.append(np.frombuffer(raw, dtype=np.float32).reshape(-1, 3)[:, :2])
    pts = np.concatenate(clouds)
    assert pts.shape[0] > 0
    np.testing.assert_allclose(pts, np.asarray(rec.hits[k]), atol=1e-5)


def test_scene_draws_the_load_outline_at_its_pose(streamed):
    sc, _, got, rec = streamed
    m = foxglove.messages
    entities_f = _only_field(m.SceneUpdate(entities=[m.SceneEntity()]).encode())
    id_f = _only_field(m.SceneEntity(id="a").encode())
    lines_f = _only_field(m.SceneEntity(lines=[m.LinePrimitive()]).encode())
    points_f = _only_field(m.LinePrimitive(points=[m.Point3()]).encode())
    x_f = _only_field(m.Point3(x=1.0).encode())
    y_f = _only_field(m.Point3(y=1.0).encode())
    stamp, payload = got[VIEW_SCENE_CHANNEL][-3]
    k = _step_of(rec, stamp * 1e-9)
    ents = {_fields(e)[id_f][0].decode(): _fields(e) for e in _fields(payload)[entities_f]}
    names = sc.agent_names()
    assert {"load", "obstacles/static", "desired_path", "protected_points"} <= set(ents)
    assert {f"agent/{n}" for n in names} <= set(ents)
    line = _fields(ents["load"][lines_f][0])
    pts = np.array(
        [[_fields(p).get(x_f, [0.0])[0], _fields(p).get(y_f, [0.0])[0]] for p in line[points_f]]
    )
    x, y, th = rec.states[k][:3]
    c, s = math.cos(th), math.sin(th)
    outline = np.asarray(sc.load.vertices()) @ np.array([[c, -s], [s, c]]).T + [x, y]
    np.testing.assert_allclose(pts, outline, atol=1e-9)


def test_the_view_does_not_change_the_run(streamed):
    sc, _, _, rec = streamed
    plain = run.run_scenario(sc, duration_s=DURATION_S)
    assert plain.states == rec.states
    assert [a.forces for a in plain.agents.values()] == [a.forces for a in rec.agents.values()]


def test_view_without_the_extra_exits_2_with_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError
    with pytest.raises(SystemExit) as e:
        run.main(["--view", "--duration", "0.05", "--no-report", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("config error: --view:") and ".[view]" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "key"), [(["--view-port", "0"], "--view-port"), (["--view-rate", "0"], "--view-rate")]
)
def test_bad_view_options_exit_2(argv, key, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        run.main(["--view", *argv, "--duration", "0.05", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert capsys.readouterr().err.startswith(f"config error: {key}:")


def test_a_busy_port_is_a_config_error():
    sc = load_scenario(DEFAULT_CONFIG)
    first = LiveView(sc, port=0).start()
    try:
        with pytest.raises(ConfigError, match="--view-port"):
            LiveView(sc, port=first.port).start()
    finally:
        first.close()


def test_point_clearances_hand_worked():
    segs = np.array([[[-1.0, 0.0], [1.0, 0.0]], [[3.0, -1.0], [3.0, 1.0]]])
    pts = np.array([[0.0, 2.0], [2.0, 0.0], [-2.0, 0.0], [3.0, 0.5]])
    np.testing.assert_allclose(point_clearances(pts, segs), [2.0, 1.0, 1.0, 0.0])
    assert np.all(np.isinf(point_clearances(pts, np.zeros((0, 2, 2)))))


def test_barrier_colours_follow_h_d():
    dp = 0.3
    red, orange, green = barrier_color(-0.01, dp), barrier_color(0.1, dp), barrier_color(1.0, dp)
    assert red[0] > 0.8 and red[1] < 0.2
    assert orange[0] == 1.0 and 0.3 < orange[1] < 0.8
    assert green[1] > 0.6 and green[0] < 0.2
    assert barrier_color(float("nan"), dp) == red  # unknown is shown as unsafe
    assert barrier_color(3.0 * dp**2 + 1e-9, dp) == green  # d = 2 delta_p is the boundary


def test_layout_file_is_current_and_names_the_channels():
    sc = load_scenario(DEFAULT_CONFIG)
    shipped = json.loads(LAYOUT.read_text())
    assert shipped == layout(sc)
    three_d = shipped["configById"]["3D!cotransport"]
    assert three_d["followTf"] == "world"
    scans = {scans_topic(n) for n in sc.agent_names()}
    assert set(three_d["topics"]) == {VIEW_SCENE_CHANNEL} | scans
    plotted = {
        p["value"]
        for k, c in shipped["configById"].items()
        if k.startswith("Plot!")
        for p in c["paths"]
    }
    assert {f"{agent_topic(n)}.force_n" for n in sc.agent_names()} <= plotted
    assert f"{agent_topic('follower_1')}.psi" in plotted
    assert shipped["configById"]["RawMessages!load"]["topicPath"] == VIEW_LOAD_CHANNEL


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.ros
@pytest.mark.slow
def test_a_ros_run_serves_the_same_view(processes, rclpy_context, tmp_path):
    """``launch --view --start-paused``: the simulator node serves the view, a client
    subscribes while the run is held at t = 0 (as a user attaches Foxglove first), and gets
    the frames of the run to the last, which is the last row of trajectory.csv."""
    from tests.ros_harness import Probe

    port, out = _free_port(), tmp_path / "out"
    proc = processes.start(
        [
            "-m",
            "cotransport_sim.launch",
            "--view",
            "--view-port",
            str(port),
            "--duration",
            "3",
            "--mode",
            "realtime",
            "--quiet",
            "--no-report",
            "--out",
            str(out),
            "--start-paused",
        ]
    )
    connected = []

    def connect() -> bool:
        try:
            connected.append(
                websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
            )
        except OSError:
            return proc.poll() is not None
        return True

    assert wait_until(connect, 90, 0.2) and connected, "the simulator never served the view"
    loads = []
    probe = Probe(rclpy_context)
    with connected[0] as ws:
        channels = {}
        while not channels:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels = {c["id"]: c["topic"] for c in msg["channels"]}
        assert VIEW_LOAD_CHANNEL in channels.values() and VIEW_SCENE_CHANNEL in channels.values()
        subs = [{"id": i, "channelId": i} for i in channels]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        assert ws.ping().wait(30)  # the server has read what came before the ping
        probe.resume_when_matched()
        probe.close()
        try:
            while True:
                data = ws.recv(timeout=30)
                if not isinstance(data, bytes) or data[0] != 0x01:  # 0x02: a time message
                    continue
                if channels[struct.unpack_from("<I", data, 1)[0]] == VIEW_LOAD_CHANNEL:
                    loads.append(json.loads(data[13:]))
        except Exception as e:  # the run ended and the server closed
            assert "Closed" in type(e).__name__, e
    assert proc.wait(timeout=120) == 0, proc.stderr.read()
    import csv

    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    last = rows[-1]
    assert len(loads) >= 0.9 * 3 * 20  # 3 s at 20 frames per simulated second
    assert loads[-1]["t"] == pytest.approx(float(last["t"]))
    assert (loads[-1]["x"], loads[-1]["y"]) == pytest.approx((float(last["x"]), float(last["y"])))


def test_a_watched_in_process_run_is_paced_and_otherwise_unchanged():
    """``paced`` (``--view-speed``): the observer sees every step, the loop waits for the wall
    clock (0.3 s simulated at speed 1 take at least 0.3 s) and the trajectory is the same."""
    from cotransport_sim.run import paced, run_scenario

    sc = load_scenario(DEFAULT_CONFIG)
    seen = []
    t0 = time.monotonic()
    rec = run_scenario(sc, duration_s=0.3, observer=paced(lambda ep: seen.append(ep.t_ns), 1.0))
    assert time.monotonic() - t0 >= 0.3
    assert seen == [10_000_000 * (k + 1) for k in range(30)]
    fast = run_scenario(sc, duration_s=0.3)
    np.testing.assert_array_equal(rec.states, fast.states)
