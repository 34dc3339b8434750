"""A batch of per-step diagnostics as the CDR bytes of a ``diagnostic_msgs/DiagnosticArray``,
written and read without building ROS message objects (pure, no ROS).

Building the ~150 Python objects of a 10-step batch and converting them to and from C took an
agent about 55 µs per step and the simulator about 55 (docs/performance.md). The bytes here are
those that rclpy's ``serialize_message`` makes of the same message (XCDR1, little endian), but
for the alignment padding, which rclpy leaves unset and these zero; tests/test_diagnostics_wire.py
checks the layout and that rclpy reads them as that message. So an agent sends them with
``Publisher.publish(bytes)`` and every ROS 2 tool sees ordinary ``DiagnosticArray`` messages;
the simulator takes them with a raw subscription and :func:`read_batch`.

Layout (offsets count from after the 4-byte encapsulation header; a string is its uint32 length
with the NUL, 4-aligned, then its UTF-8 bytes and the NUL): ``header.stamp`` (int32 sec, uint32
nanosec), ``header.frame_id`` (empty), the uint32 count of statuses, then each status: ``level``
(one octet), ``name``, ``message``, ``hardware_id``, the uint32 count of its values and each
value's ``key`` and ``value``.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import Any

from cotransport_msgs_py.cdr import (
    ENCAPSULATION,
    PAD,
    U32,
    check_encapsulation,
    name_chunk,
    read_string,
    string_chunk,
)
from cotransport_msgs_py.diagnostics_wire import STAMP_KEY, decode_value
from cotransport_msgs_py.wire import ns_to_stamp, stamp_to_ns

TYPE_NAME = "diagnostic_msgs/msg/DiagnosticArray"
_BODY = 20
"""Offset of the first status: stamp (8), empty frame_id (4 + 1), padding (3), count (4)."""
_HEAD = struct.Struct("<iIIB3xI")

Status = tuple[int, str, str, str, list[tuple[str, str]]]
"""``(level, name, message, hardware_id, [(key, value), ...])`` of one DiagnosticStatus."""


class BatchWriter:
    """Statuses appended one by one, taken as one message's bytes (:meth:`take`)."""

    def __init__(self) -> None:
        self._body = bytearray()
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def add(
        self,
        level: int,
        name: str,
        message: str,
        hardware_id: str,
        values: Sequence[tuple[str, str]],
    ) -> None:
        """Append one status (``level`` 0-255; ``values`` as ``(key, value)`` strings)."""
        if not 0 <= level <= 255:
            raise ValueError(f"a status level is one octet, not {level}")
        b = self._body
        b.append(level)
        for s in (name, message, hardware_id):
            b += PAD[(_BODY + len(b)) & 3]
            b += name_chunk(s)
        b += PAD[(_BODY + len(b)) & 3]
        b += U32.pack(len(values))
        for k, v in values:
            b += PAD[(_BODY + len(b)) & 3]
            b += name_chunk(k)
            b += PAD[(_BODY + len(b)) & 3]
            b += string_chunk(v)
        self.count += 1

    def take(self, stamp_ns: int) -> bytes:
        """The message of the statuses added since the last take, its header at ``stamp_ns``;
        the writer is empty again."""
        sec, nanosec = ns_to_stamp(stamp_ns)
        out = ENCAPSULATION + _HEAD.pack(sec, nanosec, 1, 0, self.count) + self._body
        self._body = bytearray()
        self.count = 0
        return out


def read_batch(data: bytes) -> tuple[int, list[Status]]:
    """``(header stamp [ns], statuses)`` of a serialized ``DiagnosticArray``; ``ValueError``
    for bytes that are not one (a big-endian message included: no usual host writes one)."""
    data = bytes(data)
    size = len(data)
    unpack = U32.unpack_from
    string = functools.partial(read_string, data)
    try:
        check_encapsulation(data, "DiagnosticArray")
        sec, nanosec = struct.unpack_from("<iI", data, 4)
        _, off = string(12)
        off += -off & 3
        (count,) = unpack(data, off)
        off += 4
        if count > size:
            raise ValueError(f"{count} statuses cannot fit in {size} bytes")
        statuses: list[Status] = []
        for _ in range(count):
            level = data[off]
            name, off = string(off + 1)
            message, off = string(off)
            hardware_id, off = string(off)
            off += -off & 3
            (n,) = unpack(data, off)
            off += 4
            if n > size:
                raise ValueError(f"{n} values cannot fit in {size} bytes")
            values = []
            for _ in range(n):  # read_string inlined: the batch is mostly these strings
                off += -off & 3
                (m,) = unpack(data, off)
                nul = off + 3 + m
                if m < 1 or nul >= size or data[nul]:
                    string(off)  # raises its error
                k = data[off + 4 : nul].decode()
                off = nul + 1
                off += -off & 3
                (m,) = unpack(data, off)
                nul = off + 3 + m
                if m < 1 or nul >= size or data[nul]:
                    string(off)
                values.append((k, data[off + 4 : nul].decode()))
                off = nul + 1
            statuses.append((level, name, message, hardware_id, values))
    except (struct.error, IndexError) as e:
        raise ValueError(f"a truncated DiagnosticArray: {e}") from None
    return stamp_to_ns(sec, nanosec), statuses


def batch_steps(header_ns: int, statuses: Sequence[tuple[str, Sequence[tuple[str, str]]]]):
    """``[(agent, stamp_ns, diagnostics)]``, oldest first, of a batch's ``(name, values)``
    statuses (see ``convert.msg_to_diagnostics_batch``, which shares it): each status's last
    value ``stamp_ns`` is its step's time; a lone status without it takes ``header_ns``.
    ``ValueError`` for no status, a status of several without its ``stamp_ns``, or a stamp that
    is not a non-negative integer."""
    if not statuses:
        raise ValueError("no DiagnosticStatus")
    out: list[tuple[str, int, dict[str, Any]]] = []
    for name, values in statuses:
        values = list(values)
        if values and values[-1][0] == STAMP_KEY:
            stamp = decode_value(values.pop()[1])
            if type(stamp) is not int or stamp < 0:
                raise ValueError(f"{STAMP_KEY!r} must be a non-negative integer, not {stamp!r}")
        elif len(statuses) == 1:
            stamp = header_ns
        else:
            raise ValueError(f"a status of a batch without {STAMP_KEY!r}")
        out.append((name, stamp, {k: decode_value(v) for k, v in values}))
    return out


def steps_from_cdr(data: bytes) -> list[tuple[str, int, dict[str, Any]]]:
    """:func:`batch_steps` of a serialized ``DiagnosticArray`` (:func:`read_batch`)."""
    header_ns, statuses = read_batch(data)
    return batch_steps(header_ns, [(s[1], s[4]) for s in statuses])
