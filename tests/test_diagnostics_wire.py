"""Controller diagnostics on the wire: the pure JSON KeyValue encoding
(cotransport_msgs_py.diagnostics_wire) and the diagnostic_msgs converters in convert.py."""

from __future__ import annotations

import json
import math
import re
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_agent.controller import FollowerController, LeaderController
from cotransport_agent.observation import Observation
from cotransport_msgs_py.diagnostics_cdr import BatchWriter, read_batch, steps_from_cdr
from cotransport_msgs_py.diagnostics_wire import (
    ERROR,
    OK,
    WARN,
    decode_value,
    decode_values,
    encode_value,
    encode_values,
    level_of,
    status_fields,
)
from cotransport_msgs_py.types import LoadState
from cotransport_sim.lidar import Laser
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

try:  # the message converters need the ROS message packages (no DDS is started)
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Header

    from cotransport_msgs_py.convert import (
        diagnostics_batch_to_msg,
        diagnostics_to_msg,
        msg_to_diagnostics,
        msg_to_diagnostics_batch,
    )

    HAVE_ROS = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_ROS = False

needs_ros = pytest.mark.skipif(not HAVE_ROS, reason="rclpy / diagnostic_msgs not importable")
SECOND = 1_000_000_000


def same(a: Any, b: Any) -> bool:
    """Structural equality with exact float bits; any NaN matches any NaN (JSON has one)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        if math.isnan(a):
            return math.isnan(b)
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b


def normalise(v: Any) -> Any:
    """What JSON makes of plain data: tuples become lists, numpy values plain Python."""
    if isinstance(v, dict):
        return {str(k): normalise(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [normalise(x) for x in v]
    if isinstance(v, np.ndarray | np.generic):
        return normalise(v.tolist())
    return v


def through_message(agent: str, stamp_ns: int, diag: dict[str, Any]):
    msg = diagnostics_to_msg(agent, stamp_ns, diag)
    back = deserialize_message(serialize_message(msg), DiagnosticArray)
    return msg, back, msg_to_diagnostics(back)


finite = st.floats(allow_nan=False, allow_infinity=False)
special = st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308])
# no NUL: ROS strings are C strings (see test_nul_in_key_is_truncated_by_ros)
keys = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"))
scalars = st.none() | st.booleans() | st.integers() | finite | special | keys
json_values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(keys, inner, max_size=5),
    max_leaves=20,
)
diagnostics = st.dictionaries(keys, json_values, max_size=8)


# -- encode / decode -------------------------------------------------------------------------------
@given(diagnostics)
def test_encode_decode_round_trip(diag: dict[str, Any]) -> None:
    pairs = encode_values(diag)
    assert [k for k, _ in pairs] == list(diag)
    assert all(isinstance(v, str) for _, v in pairs)
    assert same(decode_values(pairs), diag)


@given(st.lists(finite | special, max_size=20))
def test_float_bits_preserved(values: list[float]) -> None:
    back = decode_values(encode_values({"x": values, "y": {"z": values}}))
    assert same(back["x"], values) and same(back["y"]["z"], values)
    for a, b in zip(back["x"], values, strict=True):
        if not math.isnan(b):
            assert a.hex() == b.hex()


def test_non_finite_json_spelling() -> None:
    pairs = dict(encode_values({"a": math.nan, "b": math.inf, "c": -math.inf, "d": -0.0}))
    assert pairs == {"a": "NaN", "b": "Infinity", "c": "-Infinity", "d": "-0.0"}
    back = decode_values(pairs.items())
    assert math.isnan(back["a"]) and back["b"] == math.inf and back["c"] == -math.inf
    assert math.copysign(1.0, back["d"]) == -1.0


def test_tuples_become_lists() -> None:
    back = decode_values(encode_values({"p": (1.0, 2), "q": [(0.5,), ()]}))
    assert back == {"p": [1.0, 2], "q": [[0.5], []]}
    assert type(back["p"][0]) is float and type(back["p"][1]) is int


def test_numpy_values_encode_to_plain_json() -> None:
    diag = {
        "f64": np.float64(0.1),
        "f32": np.float32(0.1),
        "i64": np.int64(-7),
        "u8": np.uint8(200),
        "yes": np.bool_(True),
        "no": np.bool_(False),
        "vec": np.array([1.5, -0.0, np.inf]),
        "mat": np.arange(6, dtype=np.int32).reshape(2, 3),
        "mask": np.array([True, False]),
        "nested": [np.float32(2.5), {"k": np.int16(3)}],
        "zero_d": np.array(4.25),
    }
    pairs = dict(encode_values(diag))
    assert pairs["yes"] == "true" and pairs["no"] == "false"
    assert pairs["i64"] == "-7" and pairs["u8"] == "200"
    assert pairs["mat"] == "[[0, 1, 2], [3, 4, 5]]"
    assert pairs["mask"] == "[true, false]"
    for text in pairs.values():
        assert "np." not in text and "numpy" not in text and "array" not in text
    back = decode_values(pairs.items())
    assert back["f64"].hex() == (0.1).hex()
    assert back["f32"] == float(np.float32(0.1))  # the float32 value exactly, as a double
    assert type(back["i64"]) is int and type(back["yes"]) is bool and back["yes"] is True
    assert back["vec"][0] == 1.5 and math.copysign(1, back["vec"][1]) < 0
    assert back["vec"][2] == math.inf
    assert back["nested"] == [2.5, {"k": 3}]
    assert back["zero_d"] == 4.25
    assert same(back, normalise(diag))


def test_unknown_objects_encode_as_their_str() -> None:
    class Thing:
        def __str__(self) -> str:
            return "thing!"

    assert decode_values(encode_values({"t": Thing()})) == {"t": "thing!"}


def test_decode_keeps_non_json_as_string() -> None:
    assert decode_values([("a", "not json"), ("b", "[1, 2]"), ("c", "")]) == {
        "a": "not json",
        "b": [1, 2],
        "c": "",
    }


def test_keys_are_strings() -> None:
    pairs = encode_values({1: "one", "two": 2})
    assert pairs == [("1", '"one"'), ("two", "2")]


# -- level_of --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("diag", "level", "message"),
    [
        ({"status": "ok", "qp_status": "nominal"}, OK, "qp nominal"),
        ({"status": "ok", "qp_status": "solved"}, OK, "qp solved"),
        ({"status": "ok"}, OK, "ok"),
        ({}, OK, "ok"),
        ({"status": "ok", "qp_status": "relaxed"}, WARN, "qp relaxed"),
        ({"status": "ok", "qp_status": "failed"}, ERROR, "qp failed"),
        ({"status": "invalid_observation"}, ERROR, "invalid_observation"),
        ({"status": "invalid_observation", "qp_status": "nominal"}, ERROR, "invalid_observation"),
        ({"status": "stale", "qp_status": "failed"}, ERROR, "stale"),
    ],
)
def test_level_of(diag: dict[str, Any], level: int, message: str) -> None:
    assert level_of(diag) == (level, message)


def test_levels_are_diagnostic_status_levels() -> None:
    assert (OK, WARN, ERROR) == (0, 1, 2)
    if HAVE_ROS:
        assert DiagnosticStatus.OK == bytes([OK])
        assert DiagnosticStatus.WARN == bytes([WARN])
        assert DiagnosticStatus.ERROR == bytes([ERROR])


# -- the message -----------------------------------------------------------------------------------
@needs_ros
@settings(max_examples=40, deadline=None)
@given(diagnostics, st.integers(0, (2**31 - 1) * SECOND + SECOND - 1))
def test_message_round_trip(diag: dict[str, Any], stamp_ns: int) -> None:
    _, _, (agent, stamp, back) = through_message("follower_7", stamp_ns, diag)
    assert agent == "follower_7"
    assert stamp == stamp_ns
    assert same(back, normalise(diag))


@needs_ros
@pytest.mark.parametrize(
    ("diag", "level", "message"),
    [
        ({"status": "ok", "qp_status": "nominal", "psi": 3.0}, OK, "qp nominal"),
        ({"status": "ok", "qp_status": "relaxed"}, WARN, "qp relaxed"),
        ({"status": "ok", "qp_status": "failed"}, ERROR, "qp failed"),
        ({"status": "invalid_observation"}, ERROR, "invalid_observation"),
    ],
)
def test_message_fields(diag: dict[str, Any], level: int, message: str) -> None:
    stamp_ns = 1234 * SECOND + 567_890_123
    msg, back, _ = through_message("leader", stamp_ns, diag)
    for m in (msg, back):
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1234, 567_890_123)
        assert m.header.frame_id == ""
        assert len(m.status) == 1
        st_ = m.status[0]
        assert st_.name == "leader" and st_.hardware_id == "leader"
        assert st_.level == bytes([level])
        assert st_.message == message
        # every key as JSON, then the step's sensor time (ns) as the last KeyValue
        assert [kv.key for kv in st_.values] == [*diag, "stamp_ns"]
        assert [kv.value for kv in st_.values] == [
            *(json.dumps(v) for v in diag.values()),
            str(stamp_ns),
        ]


@needs_ros
def test_message_stamp_out_of_range() -> None:
    with pytest.raises(ValueError):
        diagnostics_to_msg("leader", 2**31 * SECOND, {"status": "ok"})


@needs_ros
@pytest.mark.parametrize("n", [0, 2])
def test_msg_to_diagnostics_needs_exactly_one_status(n: int) -> None:
    one = diagnostics_to_msg("a", 5, {"status": "ok"}).status[0]
    msg = DiagnosticArray(status=[one] * n)
    with pytest.raises(ValueError, match="exactly one"):
        msg_to_diagnostics(msg)
    back = deserialize_message(serialize_message(msg), DiagnosticArray)
    with pytest.raises(ValueError):
        msg_to_diagnostics(back)


@needs_ros
def test_nul_in_key_is_truncated_by_ros() -> None:
    """Documented behaviour, not a guarantee: keys travel raw (values are JSON-escaped), and a
    ROS string ends at NUL."""
    _, _, (_, _, back) = through_message("a", 0, {"k\x00x": 1, "v": "a\x00b"})
    assert back == {"k": 1, "v": "a\x00b"}


# -- a real controller's diagnostics ---------------------------------------------------------------
@pytest.fixture(scope="module")
def configs():
    return load_scenario(DEFAULT_CONFIG).agent_configs()


WALL = np.array([[[-1.0, 1.2], [1.0, 1.2]], [[-0.9, -1.0], [0.9, -1.1]]])


def follower_command(cfg, scans: bool):
    ctrl = FollowerController(cfg)
    odom = LoadState(0, 0, 0, 0.1, 0, 0)
    shots: tuple = ()
    if scans:
        shots = tuple(
            Laser(spec, f"{cfg.name}/laser_{k}", 0.0, np.random.default_rng(k)).scan(
                (0.0, 0.0, 0.0), WALL, 3 * SECOND
            )
            for k, spec in enumerate(cfg.lasers)
        )
    obs = Observation(cfg.name, 3 * SECOND, odom, shots)
    cmd = ctrl.step(obs)
    cmd = ctrl.step(Observation(cfg.name, 3 * SECOND + 10_000_000, odom, shots, cmd.wrench))
    return cmd


@pytest.mark.parametrize("scans", [True, False], ids=["obstacles", "no_scans"])
def test_follower_diagnostics_survive_json(configs, scans: bool) -> None:
    cmd = follower_command(configs["follower_1"], scans)
    plain = cmd.plain_diagnostics()
    assert plain["status"] == "ok"
    if scans:
        assert any(b["kind"] == "d" for b in plain["barriers"])
        assert math.isfinite(plain["h_d_min"])
    else:
        assert plain["h_d_min"] == math.inf and len(plain["barriers"]) == 2
    assert same(decode_values(encode_values(plain)), normalise(plain))


@needs_ros
@pytest.mark.parametrize("scans", [True, False], ids=["obstacles", "no_scans"])
def test_follower_diagnostics_survive_message(configs, scans: bool) -> None:
    cfg = configs["follower_1"]
    cmd = follower_command(cfg, scans)
    plain = cmd.plain_diagnostics()
    msg, _, (agent, stamp, back) = through_message(cfg.name, cmd.wrench.stamp_ns, plain)
    assert agent == "follower_1" and stamp == cmd.wrench.stamp_ns
    assert same(back, normalise(plain))
    assert back["barriers"][0] == {
        "key": "v",
        "kind": "v",
        "h": plain["barriers"][0]["h"],
        "trust": plain["barriers"][0]["trust"],
    }
    expected_level, _ = level_of(plain)
    assert msg.status[0].level == bytes([expected_level])


@needs_ros
def test_leader_and_idle_diagnostics_survive_message(configs) -> None:
    leader = LeaderController(configs["leader"])
    cmd = leader.step(Observation("leader", 2 * SECOND, LoadState(0.1, 0, 0, 0, 0, 0)))
    plain = cmd.plain_diagnostics()
    msg, _, (_, _, back) = through_message("leader", 2 * SECOND, plain)
    assert same(back, normalise(plain)) and back["p_d"] == plain["p_d"]
    assert msg.status[0].level == bytes([OK]) and msg.status[0].message == "ok"
    idle = FollowerController(configs["follower_2"]).step(
        Observation("follower_2", 0, LoadState(math.nan, 0, 0, 0, 0, 0))
    )
    msg, _, (_, _, back) = through_message("follower_2", 0, idle.plain_diagnostics())
    assert back == {"status": "invalid_observation"}
    assert msg.status[0].level == bytes([ERROR])
    assert msg.status[0].message == "invalid_observation"


# -- batches: several steps per message (what an agent node publishes) -------------------------
@needs_ros
@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 2**31 * SECOND - 1),
            st.dictionaries(keys | st.just("stamp_ns"), scalars, max_size=4),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_a_batch_round_trips_every_step_in_order_with_its_own_stamp(steps) -> None:
    """A controller's own ``stamp_ns`` key survives: only the last KeyValue is the stamp."""
    msg = diagnostics_batch_to_msg("follower_2", steps)
    back = deserialize_message(serialize_message(msg), DiagnosticArray)
    assert back.header.stamp.sec * SECOND + back.header.stamp.nanosec == steps[-1][0]
    got = msg_to_diagnostics_batch(back)
    assert [(a, stamp) for a, stamp, _ in got] == [("follower_2", t) for t, _ in steps]
    for (_, _, diag), (_, want) in zip(got, steps, strict=True):
        assert same(diag, normalise(want))


@needs_ros
def test_a_single_step_message_reads_as_a_batch_of_one_at_the_header_time() -> None:
    msg = diagnostics_to_msg("leader", 7 * SECOND, {"status": "ok", "psi": 2.5})
    assert msg_to_diagnostics_batch(msg) == [("leader", 7 * SECOND, {"status": "ok", "psi": 2.5})]
    msg.status[0].values = msg.status[0].values[:-1]  # another node's, with no stamp_ns
    msg.header.stamp.sec = 9
    assert msg_to_diagnostics_batch(msg) == [("leader", 9 * SECOND, {"status": "ok", "psi": 2.5})]


@needs_ros
def test_malformed_batches_are_refused() -> None:
    with pytest.raises(ValueError, match="at least one"):
        diagnostics_batch_to_msg("a", [])
    with pytest.raises(ValueError, match="no DiagnosticStatus"):
        msg_to_diagnostics_batch(DiagnosticArray())
    unstamped = diagnostics_to_msg("a", 5, {"status": "ok"}).status[0]
    unstamped.values = unstamped.values[:-1]  # as another node might send it
    with pytest.raises(ValueError, match="without 'stamp_ns'"):
        msg_to_diagnostics_batch(DiagnosticArray(status=[unstamped, unstamped]))
    for bad in ("-1", "1.5", "true", "x"):
        msg = diagnostics_batch_to_msg("a", [(5, {"status": "ok"})])
        msg.status[0].values[-1].value = bad
        with pytest.raises(ValueError, match="non-negative integer"):
            msg_to_diagnostics_batch(msg)


# -- the fast value codec: the very text and values of json ---------------------------------------
def _json_or_text(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


@given(json_values)
def test_encode_value_is_json_dumps(v: Any) -> None:
    assert encode_value(v) == json.dumps(v)


@given(
    st.lists(st.floats() | st.integers(), max_size=4).map(np.array) | st.floats().map(np.float64)
)
def test_encode_value_of_numpy_is_json_dumps_of_the_python_value(v: Any) -> None:
    assert encode_value(v) == json.dumps(v.tolist())


@given(
    st.text(st.sampled_from("0123456789-+.eE aINfinityNtruefalsenul[]{}\"'_\u0663x"), max_size=12)
    | json_values.map(json.dumps)
)
def test_decode_value_is_json_loads_or_the_text(text: str) -> None:
    assert same(decode_value(text), _json_or_text(text))


@pytest.mark.parametrize(
    "text", ["1", "-0", "1.5", "-2.5e-3", "1E+400", "01", "1.", ".5", "+1", "1_000", " 1",
             "\u0663", "Infinity", "-Infinity", "NaN", "nan", "inf", "true", "True", "null",
             "9" * 5000]
)  # fmt: skip
def test_decode_value_on_the_edges_of_json_numbers(text: str) -> None:
    assert same(decode_value(text), _json_or_text(text))


# -- a batch written and read as CDR bytes, without message objects --------------------------------
names = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=6
)
statuses = st.lists(
    st.tuples(
        st.integers(0, 255),
        names,
        names,
        names,
        st.lists(st.tuples(names, names), max_size=4),
    ),
    min_size=0,
    max_size=5,
)
stamps = st.integers(0, 2**31 * SECOND - 1)


def typed_array(stamp_ns: int, batch) -> Any:
    return DiagnosticArray(
        header=Header(stamp=Time(sec=stamp_ns // SECOND, nanosec=stamp_ns % SECOND)),
        status=[
            DiagnosticStatus(
                level=bytes([lv]),
                name=n,
                message=m,
                hardware_id=h,
                values=[KeyValue(key=k, value=v) for k, v in kvs],
            )
            for lv, n, m, h, kvs in batch
        ],
    )


def written(stamp_ns: int, batch) -> bytes:
    w = BatchWriter()
    for status in batch:
        w.add(*status)
    assert len(w) == len(batch)
    return w.take(stamp_ns)


def padding_is_zero(data: bytes, batch) -> bool:
    """Every byte the layout does not fill (the alignment before each uint32) is zero."""
    off = 4 + 8  # encapsulation, stamp
    filled = bytearray(b"\x01" * len(data))

    def skip_to_u32(off: int) -> int:
        while (off - 4) % 4:
            filled[off] = 0
            off += 1
        return off + 4

    def string(off: int, s: str) -> int:
        return skip_to_u32(off) + len(s.encode()) + 1

    off = skip_to_u32(string(off, ""))
    for _, n, m, h, kvs in batch:
        off += 1
        off = string(string(string(off, n), m), h)
        off = skip_to_u32(off)
        for k, v in kvs:
            off = string(string(off, k), v)
    assert off == len(data)
    return all(b == 0 for b, f in zip(data, filled, strict=True) if f == 0)


@needs_ros
@settings(max_examples=60, deadline=None)
@given(stamps, statuses)
def test_a_written_batch_is_the_message_rclpy_serializes(stamp_ns: int, batch) -> None:
    data = written(stamp_ns, batch)
    reference = serialize_message(typed_array(stamp_ns, batch))
    assert len(data) == len(reference)  # the same layout; rclpy leaves its padding unset
    assert deserialize_message(data, DiagnosticArray) == typed_array(stamp_ns, batch)
    assert padding_is_zero(data, batch)
    assert read_batch(reference) == (stamp_ns, batch)
    assert read_batch(data) == (stamp_ns, batch)


@needs_ros
@settings(max_examples=60, deadline=None)
@given(stamps, st.lists(st.tuples(stamps, diagnostics), min_size=1, max_size=4), st.booleans())
def test_the_simulator_reads_the_steps_that_the_typed_converter_reads(stamp_ns, steps, stamped):
    """An agent's batch, or another node's status (no ``stamp_ns`` value): the same steps, or
    the same error, from the serialized bytes as from the deserialized message."""
    w = BatchWriter()
    for t, diag in steps:
        w.add(*status_fields("follower_1", diag, t if stamped else None))
    data = w.take(stamp_ns)
    try:
        expected = msg_to_diagnostics_batch(deserialize_message(data, DiagnosticArray))
    except ValueError as e:
        with pytest.raises(ValueError, match=re.escape(str(e))):
            steps_from_cdr(data)
        return
    assert same([list(s) for s in steps_from_cdr(data)], [list(s) for s in expected])


@needs_ros
@settings(max_examples=40, deadline=None)
@given(stamps, statuses.filter(bool), st.data())
def test_cut_or_corrupted_bytes_are_a_value_error(stamp_ns, batch, data) -> None:
    good = written(stamp_ns, batch)
    cut = good[: data.draw(st.integers(0, len(good) - 1))]
    with pytest.raises(ValueError):
        read_batch(cut)
    at = data.draw(st.integers(4, len(good) - 1))
    corrupted = good[:at] + bytes([good[at] ^ data.draw(st.integers(1, 255))]) + good[at + 1 :]
    try:
        read_batch(corrupted)  # may still be a (different) valid message
    except ValueError:
        pass


@given(st.binary(max_size=200))
def test_any_bytes_read_as_a_batch_or_a_value_error(data: bytes) -> None:
    try:
        stamp, batch = read_batch(data)
    except ValueError:
        return
    assert isinstance(stamp, int) and isinstance(batch, list)


def test_a_big_endian_message_is_refused() -> None:
    data = bytearray(written(5, [(0, "a", "", "a", [("k", "1")])]))
    data[1] = 0  # CDR_BE
    with pytest.raises(ValueError, match="little-endian"):
        read_batch(bytes(data))


def test_a_status_level_is_one_octet() -> None:
    with pytest.raises(ValueError, match="octet"):
        BatchWriter().add(256, "a", "", "a", [])


def test_the_writer_is_empty_after_a_take() -> None:
    w = BatchWriter()
    w.add(0, "a", "ok", "a", [("k", "1")])
    first = w.take(10)
    assert not w
    w.add(0, "a", "ok", "a", [("k", "1")])
    assert w.take(10) == first
