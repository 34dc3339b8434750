"""A step's messages as CDR bytes (cotransport_msgs_py.step_cdr): the bytes are the messages
that rclpy serializes, the readers read rclpy's bytes, and both give the typed converters'
values bit for bit."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_msgs_py.odom_wire import through_odometry
from cotransport_msgs_py.scan_wire import through_laser_scan
from cotransport_msgs_py.step_cdr import (
    clock_bytes,
    laser_scan_bytes,
    odometry_bytes,
    read_clock,
    read_laser_scan,
    read_odometry,
    read_wrench_stamped,
    stamp_of,
    wrench_bytes,
)
from cotransport_msgs_py.types import LoadState, Scan, Wrench

try:  # the typed converters need the ROS message packages (no DDS is started)
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import LaserScan

    from cotransport_msgs_py.convert import (
        clock_msg,
        laser_scan_to_scan,
        load_state_to_odometry,
        msg_to_wrench,
        odometry_to_load_state,
        scan_to_laser_scan,
        wrench_to_msg,
    )

    HAVE_ROS = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_ROS = False

needs_ros = pytest.mark.skipif(not HAVE_ROS, reason="rclpy / the message packages missing")

stamps = st.integers(0, 2**31 * 10**9 - 1)
frames = st.text(
    st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=12
)
finite = st.floats(-1e9, 1e9, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)
states = st.builds(LoadState, finite, finite, st.floats(-10, 10), finite, finite, finite)
variances = st.none() | st.lists(st.floats(0, 1e3), min_size=6, max_size=6)
mounts = st.tuples(finite, finite, st.floats(-4, 4))


def bits(values) -> list[str]:
    return [float(v).hex() for v in values]


def state_bits(s: LoadState) -> list[str]:
    return bits(s.as_array())


def only_padding_differs(ours: bytes, reference: bytes) -> bool:
    """rclpy leaves the alignment padding unset: where the bytes differ, ours are zero (the
    rest of the layout is checked by rclpy reading ours as the message)."""
    return len(ours) == len(reference) and all(
        o == 0 for o, r in zip(ours, reference, strict=True) if o != r
    )


@needs_ros
@settings(max_examples=80, deadline=None)
@given(states, stamps, frames, frames, variances, variances)
def test_odometry_bytes_are_the_message_rclpy_serializes(state, t, frame, child, pv, tv):
    ours = odometry_bytes(state, t, frame, child, pv, tv)
    typed = load_state_to_odometry(state, t, frame, child, pv, tv)
    reference = serialize_message(typed)
    assert deserialize_message(ours, Odometry) == typed
    assert only_padding_differs(ours, reference)
    for data in (ours, reference):
        f = read_odometry(data)
        assert (f.stamp_ns, f.frame_id, f.child_frame_id) == (t, frame, child)
        p, tw = typed.pose.pose, typed.twist.twist
        o = p.orientation
        assert bits(f.pose) == bits([p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w])
        assert bits(f.twist) == bits(
            [tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z]
        )
        assert bits(f.pose_covariance) == bits(typed.pose.covariance)
        assert bits(f.twist_covariance) == bits(typed.twist.covariance)
        state_out, stamp_out = odometry_to_load_state(typed)
        assert state_bits(f.load_state()) == state_bits(state_out) and stamp_out == t


@settings(max_examples=80, deadline=None)
@given(anything, anything, st.floats(-10, 10), anything, anything, anything, stamps)
def test_the_agent_reads_the_state_that_the_in_process_runner_hands_over(x, y, th, vx, vy, w, t):
    """Bytes written and read: bit for bit ``through_odometry``, what the in-process runner
    gives its controllers, non-finite values included (the agent refuses those)."""
    state = LoadState(x, y, th, vx, vy, w)
    assert state_bits(read_odometry(odometry_bytes(state, t)).load_state()) == state_bits(
        through_odometry(state)
    )


float32s = st.floats(width=32, allow_nan=True, allow_infinity=True)
scans = st.builds(
    Scan,
    frames,
    stamps,
    st.lists(float32s, max_size=40).map(lambda v: np.array(v, dtype=np.float32)),
    st.floats(-4, 4),
    st.floats(0, 0.1),
    st.floats(0, 1),
    st.floats(0, 1e3) | st.just(math.inf),
    mounts,
)


def same_scan(a: Scan, b: Scan) -> bool:
    """Equal, the ranges bit for bit (NaN included)."""

    def rest(x: Scan) -> tuple:
        return tuple(getattr(x, k) for k in x.__slots__ if k != "ranges")

    return a.ranges.tobytes() == b.ranges.tobytes() and rest(a) == rest(b)


@needs_ros
@settings(max_examples=80, deadline=None)
@given(scans, st.floats(0, 1))
def test_laser_scan_bytes_are_the_message_rclpy_serializes(scan, scan_time):
    ours = laser_scan_bytes(scan, scan_time)
    typed = scan_to_laser_scan(scan, scan_time)
    reference = serialize_message(typed)
    assert only_padding_differs(ours, reference)
    back = deserialize_message(ours, LaserScan)
    assert np.asarray(back.ranges, np.float32).tobytes() == scan.ranges.tobytes()
    back.ranges, typed.ranges = [], []
    assert back == typed
    expected = laser_scan_to_scan(deserialize_message(reference, LaserScan), scan.mount)
    for data in (ours, reference):
        f = read_laser_scan(data)
        assert f.intensities.size == 0
        assert bits([f.angle_max, f.scan_time, f.time_increment]) == bits(
            [typed.angle_max, typed.scan_time, 0.0]
        )
        got = f.scan(scan.mount)
        assert same_scan(got, expected)
        assert got.ranges.flags.writeable and got.ranges.dtype == np.float32


@settings(max_examples=80, deadline=None)
@given(scans, st.floats(0, 1))
def test_the_agent_reads_the_scan_that_the_in_process_runner_hands_over(scan, scan_time):
    got = read_laser_scan(laser_scan_bytes(scan, scan_time)).scan(scan.mount)
    assert same_scan(got, through_laser_scan(scan))


@needs_ros
def test_a_scan_with_intensities_is_read_as_rclpy_writes_it():
    typed = LaserScan(ranges=[1.0, 2.5], intensities=[7.0, 0.5, 3.0])
    typed.header.frame_id = "other/laser"
    f = read_laser_scan(serialize_message(typed))
    assert f.frame_id == "other/laser"
    assert f.ranges.tolist() == [1.0, 2.5] and f.intensities.tolist() == [7.0, 0.5, 3.0]


@needs_ros
@settings(max_examples=80, deadline=None)
@given(st.builds(Wrench, finite, finite, finite, stamps), frames)
def test_wrench_bytes_are_the_message_rclpy_serializes(w, frame):
    ours = wrench_bytes(w, frame)
    typed = wrench_to_msg(w, frame)
    assert deserialize_message(ours, WrenchStamped) == typed
    assert only_padding_differs(ours, serialize_message(typed))
    for data in (ours, serialize_message(typed)):
        f = read_wrench_stamped(data)
        assert f.frame_id == frame and f.wrench() == msg_to_wrench(typed) == w


@needs_ros
@settings(max_examples=80, deadline=None)
@given(stamps)
def test_clock_bytes_are_the_message_rclpy_serializes(t):
    """``/clock`` as the simulator sends it and every agent's time source takes it."""
    from rosgraph_msgs.msg import Clock

    ours = clock_bytes(t)
    assert ours == serialize_message(clock_msg(t))  # a Clock has no padding
    assert deserialize_message(ours, Clock) == clock_msg(t)
    assert read_clock(ours) == t


@needs_ros
def test_a_full_wrench_from_another_node_is_read_whole():
    typed = WrenchStamped()
    typed.header.frame_id = "load_aligned"
    typed.header.stamp.sec, typed.header.stamp.nanosec = 3, 40_000_000
    f = typed.wrench.force
    f.x, f.y, f.z = 1.0, 2.0, 3.0
    t = typed.wrench.torque
    t.x, t.y, t.z = 4.0, 5.0, 6.0
    got = read_wrench_stamped(serialize_message(typed))
    assert got.force == (1.0, 2.0, 3.0) and got.torque == (4.0, 5.0, 6.0)
    assert got.wrench() == Wrench(1.0, 2.0, 6.0, 3_040_000_000)


def examples() -> list[bytes]:
    return [
        odometry_bytes(LoadState(1, 2, 0.3, 0.4, 0.5, 0.6), 7, pose_variance=[1] * 6),
        laser_scan_bytes(Scan("f/laser_0", 7, np.ones(9, np.float32), -1, 0.1, 0.05, 4, (0, 0, 0))),
        wrench_bytes(Wrench(1, 2, 3, 7)),
        clock_bytes(7),
    ]


READERS = (read_odometry, read_laser_scan, read_wrench_stamped, read_clock)


@pytest.mark.parametrize("k", range(len(READERS)))
def test_a_cut_message_is_a_value_error(k):
    good = examples()[k]
    READERS[k](good)
    for n in range(len(good)):
        with pytest.raises(ValueError):
            READERS[k](good[:n])


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(range(len(READERS))), st.data())
def test_corrupted_or_random_bytes_read_or_are_a_value_error(k, data):
    good = examples()[k]
    at = data.draw(st.integers(4, len(good) - 1))
    corrupted = good[:at] + bytes([good[at] ^ data.draw(st.integers(1, 255))]) + good[at + 1 :]
    noise = data.draw(st.binary(max_size=120))
    for candidate in (corrupted, b"\x00\x01\x00\x00" + noise, noise):
        try:
            READERS[k](candidate)  # may still be a (different) valid message
        except ValueError:
            pass


@pytest.mark.parametrize("k", range(len(READERS)))
def test_a_big_endian_or_xcdr2_message_is_refused(k):
    for encapsulation in (b"\x00\x00", b"\x00\x07"):
        data = encapsulation + examples()[k][2:]
        with pytest.raises(ValueError, match="little-endian"):
            READERS[k](data)


def test_the_stamp_of_a_malformed_message_is_read_when_it_is_there():
    """What an agent answers a malformed sensor message with: its step, if it has a stamp."""
    good = examples()[0]
    assert stamp_of(good) == stamp_of(good[:12]) == 7
    assert stamp_of(good[:11]) is None
    assert stamp_of(b"\x00\x00" + good[2:]) is None
    assert stamp_of(good[:4] + struct.pack("<iI", -1, 0)) is None


def test_a_time_beyond_int32_seconds_is_refused():
    with pytest.raises(ValueError, match="int32"):
        wrench_bytes(Wrench(0, 0, 0, 2**31 * 10**9))
