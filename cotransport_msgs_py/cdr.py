"""The CDR primitives of the hand-written message codecs (pure, no ROS).

rmw_fastrtps writes a ROS 2 message as XCDR1 ("classic" CDR), little endian on every usual host:
a 4-byte encapsulation header, then the fields in order, each primitive aligned to its own size
(at most 8) counted from the end of that header; a string is its uint32 length with the NUL,
then its UTF-8 bytes and the NUL; a sequence is its uint32 count, then its elements; a fixed
array is its elements only. rclpy leaves the alignment padding unset, these codecs zero it.
:mod:`.diagnostics_cdr` and :mod:`.step_cdr` are built on these.
"""

from __future__ import annotations

import functools
import struct

ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR, little endian, no options (what rmw_fastrtps writes on every usual host)."""
HEADER = 4
"""Bytes of the encapsulation header; alignment counts from its end."""
U32 = struct.Struct("<I")
STAMP = struct.Struct("<iI")
"""``builtin_interfaces/Time``: int32 sec, uint32 nanosec (at body offset 0 of a header)."""
PAD = (b"", b"\0\0\0", b"\0\0", b"\0")
"""The zero padding that brings a body length ``n`` to a multiple of 4: ``PAD[n & 3]``."""


def pad8(n: int) -> bytes:
    """The zero padding that brings a body length ``n`` to a multiple of 8."""
    return b"\0" * (-n & 7)


def string_chunk(s: str) -> bytes:
    """A string's bytes: its uint32 length with the NUL, its UTF-8 bytes and the NUL."""
    data = s.encode()
    return U32.pack(len(data) + 1) + data + b"\0"


name_chunk = functools.lru_cache(maxsize=1024)(string_chunk)
""":func:`string_chunk` of a frame id, a name or a key: few distinct ones, used every step."""


def check_encapsulation(data: bytes, type_name: str) -> None:
    """``ValueError`` unless ``data`` starts with little-endian XCDR1 (a big-endian or XCDR2
    message included: no usual ROS 2 host writes one)."""
    if data[:2] != ENCAPSULATION[:2]:
        raise ValueError(
            f"a {type_name} that is not little-endian CDR (encapsulation {data[:4].hex()})"
        )


def read_string(data: bytes, off: int) -> tuple[str, int]:
    """``(string, offset after it)`` of the string whose length is at ``off`` or at the next
    offset 4-aligned in the body (``data`` with its encapsulation header)."""
    off += -off & 3  # 4-aligned after the 4-byte header: the same as from 0
    (n,) = U32.unpack_from(data, off)
    nul = off + 3 + n
    if n < 1 or nul >= len(data):
        raise ValueError(f"a string of length {n} at offset {off} overruns the message")
    if data[nul]:
        raise ValueError(f"the string at offset {off} has no terminating NUL")
    return data[off + 4 : nul].decode(), nul + 1


def align8(off: int) -> int:
    """``off`` (in ``data``, header included) moved to the next offset 8-aligned in the body."""
    return off + (-(off - HEADER) & 7)
