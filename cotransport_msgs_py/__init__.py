"""The wire contract between the simulator and the agents.

Pure modules (no ROS import): :mod:`.types` (plain data types), :mod:`.topics` (names, frames),
:mod:`.wire` (the numeric encodings both shells share: quaternions, stamps), and the
per-message encodings :mod:`.odom_wire`, :mod:`.scan_wire`, :mod:`.obstacle_wire`,
:mod:`.diagnostics_wire`, and :mod:`.diagnostics_cdr` (a diagnostics batch as CDR bytes,
written and read without message objects).
ROS modules: :mod:`.qos` (QoS profiles) and :mod:`.convert` (message <-> plain type).
"""

from cotransport_msgs_py.types import LoadState, Scan, Wrench

__all__ = ["LoadState", "Scan", "Wrench"]
