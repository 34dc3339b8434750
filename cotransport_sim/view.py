"""A live view of a run in Foxglove: a WebSocket server on localhost (``foxglove-sdk``, the
``view`` extra) publishing each run's scene, scans and per-agent signals as it goes.

Both shells call the same :meth:`LiveView.publish` with their :class:`Episode` after each step
(the in-process runner through its ``observer`` hook, the simulator node after ``ep.step``), so
in-process and ROS runs show the same thing. The view only reads the episode: it never draws a
random number or steps anything. Frames go out at most ``rate_hz`` per simulated second, and a
channel nobody subscribes to costs nothing.

Channels (everything in frame ``world``, so no TF is needed; log time = simulation time):

- ``/view/scene`` (``foxglove.SceneUpdate``): the load outline, the leader (triangle) and the
  followers (spheres) at their attachment midpoints with the force each applies (arrows), the
  obstacles (static black, moving grey, at their current pose), the leader's desired path
  (green) and its current target, and the load's protected points coloured by their barrier
  h_d = d^2 - delta_p^2 (27) measured on the ground truth: red h_d < 0, orange d < 2 delta_p,
  green otherwise. (Followers report only their smallest h_d, not one per point: that is
  ``h_d_min`` on their agent channel.)
- ``/view/scans/<agent>`` (``foxglove.PointCloud``): that agent's laser hits, placed with the
  load pose it senses (as in report.png).
- ``/view/agents/<agent>`` (JSON): the wrench it applied (``fx``, ``fy``, ``mz``, ``force_n``)
  and, from its diagnostics, ``psi`` (trust), ``h_d_min``, ``h_v``, ``h_omega``, ``qp_status``.
- ``/view/load`` (JSON): the true load state, speed, clearance, collisions and run status.

``python -m cotransport_sim.view [--config PATH]`` prints the Foxglove layout for a scenario's
agents (``config/foxglove_layout.json`` is the one of ``config/default.yaml``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np
from matplotlib.colors import to_hex, to_rgba

from cotransport_msgs_py.topics import WORLD_FRAME
from cotransport_sim.episode import Episode
from cotransport_sim.geometry import to_world
from cotransport_sim.report import (
    DESIRED_COLOR,
    FOLLOWER_COLORS,
    HIT_COLOR,
    LEADER_COLOR,
    LOAD_COLOR,
)
from cotransport_sim.scenario import DEFAULT_CONFIG, ConfigError, Scenario, load_scenario
from cotransport_sim.scene import FORCE_SCALE_M_PER_N, SceneBuilder

DEFAULT_PORT = 8765
DEFAULT_RATE_HZ = 20.0
HOST = "127.0.0.1"
VIEW_SCENE_CHANNEL = "/view/scene"
VIEW_LOAD_CHANNEL = "/view/load"
FRAME = WORLD_FRAME
FLUSH_S = 0.25
"""Wait after the last frame before the server stops (it drops what it has not sent)."""
INSTALL_HINT = "the live view needs foxglove-sdk: pip install -e '.[view]'"


def agent_topic(agent: str) -> str:
    return f"/view/agents/{agent}"


def scans_topic(agent: str) -> str:
    return f"/view/scans/{agent}"


def check_view_options(port: int, rate_hz: float = DEFAULT_RATE_HZ, option: str = "--view") -> None:
    """Raise :class:`ConfigError` for a port or rate the view cannot use, or without the
    ``view`` extra."""
    if not 0 <= port <= 65535:
        raise ConfigError(f"{option}-port", "must be a TCP port in [0, 65535] (0: any free one)")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"{option}-rate", "must be a positive number of frames per second")
    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise ConfigError(option, INSTALL_HINT) from None


def check_view_args(args: argparse.Namespace) -> None:
    """Validate ``--view``, ``--view-port`` and ``--view-rate`` (:func:`add_view_arguments`)
    before a run starts; raises :class:`ConfigError`."""
    if not 1 <= args.view_port <= 65535:
        raise ConfigError("--view-port", "must be a TCP port in [1, 65535]")
    if args.view:
        check_view_options(args.view_port, args.view_rate)


def open_view(args: argparse.Namespace, scenario: Scenario, duration_s: float) -> LiveView | None:
    """The started :class:`LiveView` of ``--view`` (``None`` without it); prints where to
    connect on stderr."""
    if not args.view:
        return None
    view = LiveView(scenario, port=args.view_port, rate_hz=args.view_rate, duration_s=duration_s)
    view.start()
    print(f"view: Foxglove -> Open connection -> {view.url}", file=sys.stderr)
    return view


def _finite(v: Any) -> float | None:
    """A JSON-safe number: ``None`` for a missing or non-finite value."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


_NUM = {"type": ["number", "null"]}
AGENT_SCHEMA = {
    "type": "object",
    "title": "cotransport.AgentView",
    "properties": {
        "t": {"type": "number", "description": "simulation time [s]"},
        "role": {"type": "string"},
        "fx": {**_NUM, "description": "applied force, world x [N]"},
        "fy": {**_NUM, "description": "applied force, world y [N]"},
        "mz": {**_NUM, "description": "applied moment about the COM [N m]"},
        "force_n": {**_NUM, "description": "|F| [N]"},
        "psi": {**_NUM, "description": "trust sum psi (followers)"},
        "h_d_min": {**_NUM, "description": "smallest distance barrier h_d [m^2] (followers)"},
        "h_v": {**_NUM, "description": "speed barrier h_v (followers)"},
        "h_omega": {**_NUM, "description": "spin barrier h_omega (followers)"},
        "qp_status": {"type": ["string", "null"]},
    },
}
LOAD_SCHEMA = {
    "type": "object",
    "title": "cotransport.LoadView",
    "properties": {
        "t": {"type": "number", "description": "simulation time [s]"},
        **{k: _NUM for k in ("x", "y", "theta", "vx", "vy", "omega", "speed")},
        "min_clearance_m": _NUM,
        "min_protected_h_d": {**_NUM, "description": "smallest ground-truth h_d [m^2]"},
        "collisions": {"type": "integer"},
        "in_contact": {"type": "boolean"},
        "status": {"type": "string"},
    },
}


def point_clearances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance of each point (P, 2) to the nearest segment (S, 2, 2); ``inf`` without any."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    segs = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    if segs.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    a, e = segs[:, 0], segs[:, 1] - segs[:, 0]
    ee = np.maximum(np.einsum("sk,sk->s", e, e), 1e-24)
    rel = points[:, None, :] - a[None]
    s = np.clip(np.einsum("psk,sk->ps", rel, e) / ee, 0.0, 1.0)
    d = rel - s[..., None] * e[None]
    return np.sqrt(np.min(np.einsum("psk,psk->ps", d, d), axis=1))


def barrier_color(h_d: float, delta_p: float) -> tuple[float, float, float, float]:
    """Red inside the margin (h_d < 0), orange within 2 delta_p, green beyond."""
    if not h_d >= 0.0:
        return (0.85, 0.1, 0.1, 1.0)
    if h_d < 3.0 * delta_p**2:  # d < 2 delta_p
        return (1.0, 0.6, 0.0, 1.0)
    return (0.1, 0.7, 0.2, 1.0)


class LiveView:
    """``start()``, then ``publish(episode)`` after each step, then ``close()``."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        port: int = DEFAULT_PORT,
        rate_hz: float = DEFAULT_RATE_HZ,
        duration_s: float | None = None,
        host: str = HOST,
    ) -> None:
        check_view_options(port, rate_hz)
        self.scenario = scenario
        self.requested_port = port
        self.host = host
        self.period_ns = max(1, round(1e9 / rate_hz))
        self.names = scenario.agent_names()
        self.roles = {n: a.role for n, a in zip(self.names, scenario.agents, strict=True)}
        self.builder = SceneBuilder(scenario, duration_s or scenario.timing.duration_s)
        self.protected = np.asarray(scenario.load.protected(), dtype=float).reshape(-1, 2)
        self.delta_p = float(scenario.controller.follower.delta_p)
        self.colors: dict[str, tuple[float, ...]] = {}
        k = 0
        for n in self.names:
            if self.roles[n] == "leader":
                self.colors[n] = to_rgba(LEADER_COLOR)
            else:
                self.colors[n] = to_rgba(FOLLOWER_COLORS[k % len(FOLLOWER_COLORS)])
                k += 1
        self._next_ns = 0
        self._last_sent_ns: int | None = None
        self.server = None
        self._episode: Episode | None = None
        self.frames = 0

    # -- server --------------------------------------------------------------------------------
    def start(self) -> LiveView:
        """Start the WebSocket server and advertise every channel; raises :class:`ConfigError`
        when the port cannot be used."""
        import foxglove
        from foxglove.channels import PointCloudChannel, SceneUpdateChannel
        from foxglove.websocket import Capability

        self._fg = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f"cotransport: {self.scenario.name}",
                host=self.host,
                port=self.requested_port,
                capabilities=[Capability.Time],
                context=self.context,
            )
        except Exception as e:  # the SDK raises a plain RuntimeError for a busy port
            raise ConfigError(
                "--view-port", f"cannot serve on {self.host}:{self.requested_port} ({e})"
            ) from None
        ctx = self.context
        self.scene_ch = SceneUpdateChannel(VIEW_SCENE_CHANNEL, context=ctx)
        self.load_ch = foxglove.Channel(VIEW_LOAD_CHANNEL, schema=LOAD_SCHEMA, context=ctx)
        self.agent_ch = {
            n: foxglove.Channel(agent_topic(n), schema=AGENT_SCHEMA, context=ctx)
            for n in self.names
        }
        self.scan_ch = {n: PointCloudChannel(scans_topic(n), context=ctx) for n in self.names}
        return self

    @property
    def port(self) -> int:
        """The port served on (the one picked when 0 was asked for)."""
        return self.server.port if self.server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"ws://{'localhost' if self.host == HOST else self.host}:{self.port}"

    def close(self) -> None:
        """Publish the last step seen (if not yet sent) and stop the server."""
        if self.server is None:
            return
        if self._episode is not None and self._episode.steps:
            if self.publish(self._episode, force=True):
                time.sleep(FLUSH_S)
        self.server.stop()
        self.server = None

    # -- frames --------------------------------------------------------------------------------
    def publish(self, episode: Episode, force: bool = False) -> bool:
        """Send the episode's current step if a frame is due (every ``1 / rate_hz`` of
        simulated time, and with ``force``); returns whether it was sent."""
        if self.server is None:
            return False
        self._episode = episode
        t_ns = episode.t_ns
        if self._last_sent_ns is not None and t_ns < self._last_sent_ns:  # the episode was reset
            self._next_ns, self._last_sent_ns = 0, None
        if t_ns == self._last_sent_ns or (not force and t_ns < self._next_ns):
            return False
        self._next_ns = t_ns + self.period_ns
        self._last_sent_ns = t_ns
        self.frames += 1
        self.server.broadcast_time(t_ns)
        scene = self.builder.view(episode.world, episode.readings)
        truth = episode.steps[-1].truth if episode.steps else episode.world.truth()
        s = truth.state
        world_pts = to_world((s.x, s.y, s.theta), self.protected)
        d = point_clearances(world_pts, episode.world.obstacle_segments())
        h_d = d**2 - self.delta_p**2
        if self.load_ch.has_sinks():
            self.load_ch.log(self._load_json(episode, truth, h_d), log_time=t_ns)
        for a in scene.agents:
            ch = self.agent_ch[a.name]
            if ch.has_sinks():
                ch.log(self._agent_json(episode, a.name, t_ns), log_time=t_ns)
        for n, hits in scene.hits.items():
            ch = self.scan_ch.get(n)
            if ch is not None and ch.has_sinks():
                ch.log(self._cloud(hits, t_ns), log_time=t_ns)
        if self.scene_ch.has_sinks():
            self.scene_ch.log(self._scene(episode, scene, world_pts, h_d, t_ns), log_time=t_ns)
        return True

    @staticmethod
    def _newest(episode: Episode, name: str) -> dict[str, Any]:
        """``name``'s newest diagnostics (over ROS they arrive after their step, in batches)."""
        newest = episode.latest_diagnostics.get(name)
        return newest[1] if newest is not None else {}

    def _load_json(self, episode: Episode, truth, h_d: np.ndarray) -> dict[str, Any]:
        s = truth.state
        return {
            "t": truth.t_ns * 1e-9,
            "x": _finite(s.x),
            "y": _finite(s.y),
            "theta": _finite(s.theta),
            "vx": _finite(s.vx),
            "vy": _finite(s.vy),
            "omega": _finite(s.omega),
            "speed": _finite(truth.speed),
            "min_clearance_m": _finite(truth.min_clearance),
            "min_protected_h_d": _finite(np.min(h_d)) if h_d.size else None,
            "collisions": int(truth.collisions),
            "in_contact": bool(truth.in_contact),
            "status": episode.status,
        }

    def _agent_json(self, episode: Episode, name: str, t_ns: int) -> dict[str, Any]:
        w = episode.world.applied().get(name)
        d = self._newest(episode, name)
        fx, fy, mz = (w.fx, w.fy, w.mz) if w is not None else (0.0, 0.0, 0.0)
        out = {
            "t": t_ns * 1e-9,
            "role": self.roles[name],
            "fx": _finite(fx),
            "fy": _finite(fy),
            "mz": _finite(mz),
            "force_n": _finite(math.hypot(fx, fy)),
        }
        if self.roles[name] == "follower":
            out |= {k: _finite(d.get(k)) for k in ("psi", "h_d_min", "h_v", "h_omega")}
            out["qp_status"] = d.get("qp_status")
        return out

    def _cloud(self, hits: np.ndarray, t_ns: int):
        m = self._fg.messages
        pts = np.asarray(hits, dtype=np.float32).reshape(-1, 2)
        xyz = np.zeros((pts.shape[0], 3), dtype=np.float32)
        xyz[:, :2] = pts
        xyz[:, 2] = 0.02
        f32 = m.PackedElementFieldNumericType.Float32
        return m.PointCloud(
            timestamp=_stamp(m, t_ns),
            frame_id=FRAME,
            pose=_pose(m, 0.0, 0.0, 0.0),
            point_stride=12,
            fields=[
                m.PackedElementField(name=k, offset=4 * i, type=f32) for i, k in enumerate("xyz")
            ],
            data=xyz.tobytes(),
        )

    def _scene(self, episode: Episode, scene, world_pts, h_d, t_ns: int):
        m = self._fg.messages
        ts = _stamp(m, t_ns)
        line = m.LinePrimitiveLineType
        ents = []

        def entity(eid: str, **prims) -> None:
            ents.append(m.SceneEntity(timestamp=ts, frame_id=FRAME, id=eid, **prims))

        s = episode.world.state()
        outline = np.asarray(scene.load, dtype=float).reshape(-1, 2)
        entity(
            "load",
            lines=[
                m.LinePrimitive(
                    type=line.LineLoop,
                    pose=_pose(m, 0, 0, 0),
                    thickness=0.03,
                    points=_points(m, outline),
                    color=_color(m, to_rgba(LOAD_COLOR)),
                )
            ],
            triangles=[
                m.TriangleListPrimitive(
                    pose=_pose(m, 0, 0, 0),
                    points=_fan(m, outline),
                    color=_color(m, to_rgba(LOAD_COLOR, 0.2)),
                )
            ],
        )
        for a in scene.agents:
            p = np.asarray(a.position, dtype=float)
            color = _color(m, self.colors[a.name])
            prims: dict[str, list] = {}
            if a.role == "leader":
                r = 0.09
                tri = [
                    (
                        p[0] + r * math.cos(s.theta + k * 2.0944),
                        p[1] + r * math.sin(s.theta + k * 2.0944),
                    )
                    for k in range(3)
                ]
                prims["triangles"] = [
                    m.TriangleListPrimitive(
                        pose=_pose(m, 0, 0, 0), points=_points(m, np.array(tri), 0.05), color=color
                    )
                ]
            else:
                prims["spheres"] = [
                    m.SpherePrimitive(
                        pose=_pose(m, p[0], p[1], 0.0, 0.05),
                        size=m.Vector3(x=0.1, y=0.1, z=0.1),
                        color=color,
                    )
                ]
            f = np.asarray(a.force, dtype=float)
            fn = float(np.hypot(*f))
            if math.isfinite(fn) and fn > 1e-6:
                length = fn * FORCE_SCALE_M_PER_N
                prims["arrows"] = [
                    m.ArrowPrimitive(
                        pose=_pose(m, p[0], p[1], math.atan2(f[1], f[0]), 0.06),
                        shaft_length=0.8 * length,
                        shaft_diameter=0.02,
                        head_length=0.2 * length,
                        head_diameter=0.05,
                        color=color,
                    )
                ]
            prims["texts"] = [
                m.TextPrimitive(
                    pose=_pose(m, p[0], p[1] + 0.12, 0.0, 0.1),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=color,
                    text=a.name,
                )
            ]
            entity(f"agent/{a.name}", **prims)
        field = episode.world.obstacles
        for eid, segs, rgba in (
            ("obstacles/static", field.static_segments, (0.0, 0.0, 0.0, 1.0)),
            ("obstacles/moving", field.moving_segments(episode.world.t), (0.35, 0.35, 0.35, 1.0)),
        ):
            segs = np.asarray(segs, dtype=float).reshape(-1, 2, 2)
            if segs.size:
                entity(
                    eid,
                    lines=[
                        m.LinePrimitive(
                            type=line.LineList,
                            pose=_pose(m, 0, 0, 0),
                            thickness=0.05,
                            points=_points(m, segs.reshape(-1, 2)),
                            color=_color(m, rgba),
                        )
                    ],
                )
        desired = np.asarray(scene.desired, dtype=float).reshape(-1, 2)
        path_prims: dict[str, list] = {}
        if desired.shape[0] >= 2:
            path_prims["lines"] = [
                m.LinePrimitive(
                    type=line.LineStrip,
                    pose=_pose(m, 0, 0, 0),
                    thickness=0.02,
                    points=_points(m, desired, 0.005),
                    color=_color(m, to_rgba(DESIRED_COLOR)),
                )
            ]
        target = next(
            (
                self._newest(episode, n).get("p_d")
                for n in self.names
                if self.roles[n] == "leader" and n in episode.latest_diagnostics
            ),
            None,
        )
        if target is not None and all(_finite(v) is not None for v in target):
            path_prims["spheres"] = [
                m.SpherePrimitive(
                    pose=_pose(m, target[0], target[1], 0.0, 0.02),
                    size=m.Vector3(x=0.07, y=0.07, z=0.07),
                    color=_color(m, to_rgba(DESIRED_COLOR)),
                )
            ]
        if path_prims:
            entity("desired_path", **path_prims)
        entity(
            "protected_points",
            spheres=[
                m.SpherePrimitive(
                    pose=_pose(m, q[0], q[1], 0.0, 0.03),
                    size=m.Vector3(x=0.06, y=0.06, z=0.06),
                    color=_color(m, barrier_color(float(h), self.delta_p)),
                )
                for q, h in zip(world_pts, h_d, strict=True)
            ],
        )
        return m.SceneUpdate(entities=ents)


def _stamp(m, t_ns: int):
    return m.Timestamp(int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000))


def _pose(m, x: float, y: float, yaw: float, z: float = 0.0):
    return m.Pose(
        position=m.Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw)),
    )


def _points(m, xy: np.ndarray, z: float = 0.0) -> list:
    return [m.Point3(x=float(x), y=float(y), z=z) for x, y in np.asarray(xy).reshape(-1, 2)]


def _fan(m, polygon: np.ndarray) -> list:
    """Triangles of a polygon fanned from its first vertex (exact for a convex outline)."""
    p = np.asarray(polygon, dtype=float).reshape(-1, 2)
    tris = [p[k] for i in range(1, p.shape[0] - 1) for k in (0, i, i + 1)]
    return _points(m, np.array(tris).reshape(-1, 2), -0.01) if tris else []


def _color(m, rgba) -> Any:
    r, g, b, a = (float(v) for v in rgba)
    return m.Color(r=r, g=g, b=b, a=a)


# -- the layout ------------------------------------------------------------------------------
def layout(scenario: Scenario) -> dict[str, Any]:
    """A Foxglove layout (Layouts -> Import from file) for ``scenario``'s agents: a 3D panel on
    the scene and scans in frame ``world``, plots of every agent's |F| and the followers' psi,
    and the load's raw messages."""
    names = scenario.agent_names()
    followers = [n for n, a in zip(names, scenario.agents, strict=True) if a.role == "follower"]

    def series(topic: str, field: str, label: str) -> dict[str, Any]:
        return {
            "value": f"{topic}.{field}",
            "enabled": True,
            "timestampMethod": "receiveTime",
            "label": label,
        }

    def plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "title": title,
            "paths": paths,
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "isSynced": True,
            "xAxisVal": "timestamp",
        }

    topics = {VIEW_SCENE_CHANNEL: {"visible": True}}
    for n in names:
        topics[scans_topic(n)] = {
            "visible": True,
            "pointSize": 3,
            "colorMode": "flat",
            "flatColor": to_hex(HIT_COLOR),
        }
    three_d = {
        "followTf": FRAME,
        "followMode": "follow-none",
        "scene": {"transforms": {"showLabel": False}},
        "cameraState": {
            "perspective": False,
            "distance": 14,
            "phi": 0,
            "thetaOffset": 0,
            "target": [0, 0, 0],
            "targetOffset": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.5,
            "far": 5000,
        },
        "topics": topics,
        "layers": {
            "grid": {
                "visible": True,
                "layerId": "foxglove.Grid",
                "instanceId": "grid",
                "frameId": FRAME,
                "size": 20,
                "divisions": 20,
            }
        },
    }
    return {
        "configById": {
            "3D!cotransport": three_d,
            "Plot!forces": plot(
                "|F| per agent [N]", [series(agent_topic(n), "force_n", n) for n in names]
            ),
            "Plot!psi": plot(
                "trust psi per follower", [series(agent_topic(n), "psi", n) for n in followers]
            ),
            "RawMessages!load": {
                "topicPath": VIEW_LOAD_CHANNEL,
                "diffEnabled": False,
                "diffMethod": "custom",
                "diffTopicPath": "",
                "showFullMessageForDiff": False,
            },
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": "3D!cotransport",
            "second": {
                "direction": "column",
                "first": {
                    "direction": "column",
                    "first": "Plot!forces",
                    "second": "Plot!psi",
                    "splitPercentage": 50,
                },
                "second": "RawMessages!load",
                "splitPercentage": 70,
            },
            "splitPercentage": 60,
        },
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.view",
        description="Print the Foxglove layout of a scenario.",
    )
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="scenario YAML")
    args = p.parse_args(argv)
    try:
        sc = load_scenario(args.config)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(layout(sc), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
