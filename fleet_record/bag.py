"""What ``fleet_recorder`` records and how, without rclpy: a rosbag2 directory in MCAP format.

* **Topics.**  Whatever the ROS graph shows under the fleet's names (:func:`is_fleet_topic`:
  ``/clock``, ``/fleet/...``, ``/uav_<i>/...`` for the mission's vehicles), each with the type
  the graph gives, so a topic added to the fleet (``/fleet/markers``, a renamed per-vehicle
  topic) is recorded without a change here; no list of names or types to keep in step.
  The fleet's start-up checks name their readers (``FleetNode.readers_among``), so the
  recorder can subscribe at once without standing in for a fleet node; with
  ``run_fleet.py --record`` the simulator also waits for it (``wait_for_nodes``), so the bag
  starts at tick 0.
* **Timestamps** (:class:`MissionBag`, :func:`cdr_stamp_ns`).  rosbag2 stores one receive
  time per message, and ``ros2 bag play --clock`` replays along it.  The fleet is lockstep,
  so every message already says which tick it belongs to: a message that opens with a stamp
  (a ``std_msgs/Header`` or, for ``/clock``, a ``builtin_interfaces/Time``) is stored at that
  sim time; one without (the ``*MultiArray`` topics) at the sim time of the latest
  ``/clock`` recorded, which is what rosbag2 itself stores with ``--use-sim-time``.  Wall
  receive times would say how fast this machine ran, not when things happened in the
  mission, and the recorder's own ``/clock`` would stamp tick k's odometry k - 1 whenever it
  arrives before tick k's clock.  The stamp is read from the first 8 bytes of the CDR
  payload: the callback never deserialises.
* **QoS metadata** (:func:`bag_qos`).  Each topic carries the profiles its publishers
  offered, as rosbag2 writes them (metadata version 9, Jazzy), so ``ros2 bag play``
  republishes the latched topics transient local.
"""
from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

from rosbags.interfaces import (Nodetype, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from uav_msgs_py import topics

BAG_VERSION = 9                     # what rosbag2 writes on Jazzy (QoS profiles as a YAML list)
TIME_TYPE = "builtin_interfaces/msg/Time"
_NS = 1_000_000_000
_VEHICLE_TOPIC = re.compile(r"/uav_(\d+)/[^/].*")


def is_fleet_topic(name: str, n_vehicles: int) -> bool:
    """Whether a topic seen on the graph belongs to this mission (vehicle ids beyond the fleet
    and ROS's own ``/rosout`` and ``/parameter_events`` do not)."""
    if name == topics.CLOCK or name.startswith("/fleet/"):
        return True
    m = _VEHICLE_TOPIC.fullmatch(name)
    return m is not None and int(m.group(1)) < n_vehicles


def cdr_stamp_ns(data: bytes) -> int:
    """The time that opens a CDR-serialised message, in ns (0 for a negative one).

    After the 4-byte encapsulation header (whose second byte's low bit says little endian)
    come int32 sec and uint32 nanosec, aligned.  Raises ValueError on a message too short
    to hold them."""
    if len(data) < 12:
        raise ValueError(f"a serialised message of {len(data)} bytes holds no stamp")
    sec, nanosec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return max(sec * _NS + nanosec, 0)


def opens_with_stamp(typestore, msgtype: str) -> bool:
    """Whether the first field of ``msgtype`` (or of its first nested message) is a Time:
    true for every Header-first type and for rosgraph_msgs/Clock."""
    seen = set()
    while msgtype not in seen:
        if msgtype == TIME_TYPE:
            return True
        seen.add(msgtype)
        fields = typestore.fielddefs[msgtype][1]
        if not fields or fields[0][1][0] != Nodetype.NAME:
            return False
        msgtype = fields[0][1][1]
    return False


def _enum(cls, value: int):
    try:
        return cls(value)
    except ValueError:
        return cls.UNKNOWN


def bag_qos(history: int, depth: int, reliability: int, durability: int, deadline_ns: int, lifespan_ns: int,
            liveliness: int, liveliness_lease_ns: int, avoid_ros_namespace_conventions: bool) -> Qos:
    """One offered profile as rosbag2 stores it (rmw enum values, durations split in sec and
    nsec; the infinite duration stays 2^63 - 1 ns, as rosbag2 writes it)."""
    def t(ns: int) -> QosTime:
        return QosTime(*divmod(int(ns), _NS))
    return Qos(_enum(QosHistory, history), int(depth), _enum(QosReliability, reliability),
               _enum(QosDurability, durability), t(deadline_ns), t(lifespan_ns),
               _enum(QosLiveliness, liveliness), t(liveliness_lease_ns), bool(avoid_ros_namespace_conventions))


def reader_kind(offered: list[Qos]) -> str | None:
    """How to subscribe to a discovered topic so that every publisher matches: ``latched``
    (transient local) if all of them are, ``reliable`` if all are reliable, else None (a
    best-effort publisher would not match a reliable reader; no such fleet topic exists)."""
    if not offered or any(q.reliability != QosReliability.RELIABLE for q in offered):
        return None
    return "latched" if all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered) else "reliable"


def _is_old_bag(path: Path) -> bool:
    return path.is_dir() and all(f.is_file() and (f.name == "metadata.yaml" or f.suffix == ".mcap")
                                 for f in path.iterdir())


class MissionBag:
    """A rosbag2 directory (MCAP storage) written from serialised messages.

    ``path`` must not exist, or hold an earlier bag (only ``metadata.yaml`` and ``.mcap``
    files), which is replaced like the rest of a mission's output directory; anything else
    there raises ValueError.  Topics are added with their offered QoS profiles, then
    :meth:`write` stores each message at its mission time (see the module docstring).
    """

    def __init__(self, path: str | Path, custom_data: dict[str, str] | None = None):
        self.path = Path(path)
        if self.path.exists():
            if not _is_old_bag(self.path):
                raise ValueError(f"{self.path} exists and is not a rosbag2 directory: not overwriting it")
            shutil.rmtree(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        # zstd inside the MCAP file, chunk by chunk (1 MiB): a third of the size for about
        # 0.1 s of CPU over a 4-UAV, 300 s mission; ros2 bag and Foxglove read it as is
        self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in (custom_data or {}).items():
            self.writer.set_custom_data(k, v)
        self.writer.open()
        self._topics: dict[str, tuple] = {}          # name -> (connection, opens with a stamp)
        self.counts: dict[str, int] = {}
        self.sim_ns = 0                              # sim time of the latest /clock recorded
        self.closed = False

    def knows(self, msgtype: str) -> bool:
        return msgtype in self.typestore.fielddefs

    def type_hash(self, msgtype: str) -> str:
        return self.typestore.hash_rihs01(msgtype)

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    def add_topic(self, name: str, msgtype: str, offered: list[Qos]) -> None:
        """Register a topic; its definition comes from rosbags' Jazzy typestore (KeyError if
        the type is not in it), so Foxglove and ``ros2 bag`` can decode it."""
        if not self.knows(msgtype):
            raise KeyError(f"{msgtype} is not a ROS 2 Jazzy type known to rosbags")
        conn = self.writer.add_connection(name, msgtype, typestore=self.typestore, offered_qos_profiles=offered)
        self._topics[name] = (conn, opens_with_stamp(self.typestore, msgtype))
        self.counts[name] = 0

    def write(self, name: str, data: bytes) -> int:
        """Store one serialised message of a registered topic; returns its timestamp (ns)."""
        conn, stamped = self._topics[name]
        t = self.sim_ns
        if stamped:
            try:
                t = cdr_stamp_ns(data)
            except ValueError:
                pass                                  # malformed: recorded at the current sim time
            if name == topics.CLOCK:
                self.sim_ns = t
        self.writer.write(conn, t, data)
        self.counts[name] += 1
        return t

    def close(self) -> None:
        """Write the MCAP summary and metadata.yaml (idempotent)."""
        if not self.closed:
            self.closed = True
            self.writer.close()
