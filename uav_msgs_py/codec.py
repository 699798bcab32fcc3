"""Conversions between domain values (numpy arrays, ints) and standard ROS messages.

Every ``decode_*`` validates what it reads (sizes, finite numbers, known vehicle ids, tick
stamps) and raises :class:`MessageError` with the reason; a node logs that and drops the
message.  Encodings of the multi-array topics (all indices 0-based):

* cooperation update (what a vehicle shares each tick), ``Float64MultiArray``:
  ``data = [vehicle, tick, s, x_0 .. x_{s-1}, y_0 .. y_{s-1}, idx_0, level_0, idx_1, ...]``,
  ``layout.data_offset = 3``; dims ``plan_xy`` (2 s) and ``cells_index_level`` (2 n).  The
  plan is the predicted positions from the current one (s = Hp + 1), the cells the grid
  delta of the tick: idx is the flat row-major cell index (``row * n_side + col``, as in
  ``nav_msgs/OccupancyGrid``), level the exploration level in [0, 1] as float64, so copies
  of the map agree exactly.  One flat message instead of a ``nav_msgs/Path`` plus a delta:
  rclpy builds a Python object per pose when it deserialises a Path (0.39 ms for 22 poses,
  measured) and a flat float64 array in 8 us, and each peer's update is read by every
  other agent every tick.
* exit costs (eq. 10 row), ``Float64MultiArray``: ``[vehicle, round, x, y, r_0 .. r_{m-1}]``,
  ``data_offset = 4``.  ``round`` is the tick of the allocation round, ``(x, y)`` the vehicle's
  position at that tick (m, ``map`` frame), what the allocator tests reachability with.
* assignment, ``Int32MultiArray``: ``[round, exit_of_vehicle_0 .. exit_of_vehicle_{n-1}]``,
  ``data_offset = 1``; -1 for a vehicle without an exit (lost).
* exits, ``Float64MultiArray``: rows ``(x, y, capacity)``; dims ``exits`` x ``x_y_capacity``.
* initial states, ``Float64MultiArray``: rows ``(x, y, v, psi, omega)``, one per vehicle; dims
  ``vehicles`` x ``x_y_v_psi_omega``.
* status, ``Int32MultiArray``: ``[tick, phase, live_id ...]``, ``data_offset = 2``; phase is
  :data:`RUNNING`, :data:`ENDED` (the final tick, no command expected) or :data:`ABORTED`.
* departure, ``Int32MultiArray``: ``[role, index, exit_status]`` or, from a sender that knows
  its mission, ``[role, index, exit_status, id_high, id_low]``, ``data_offset = 0``; role
  :data:`AGENT` (index = vehicle), :data:`SIMULATOR` or :data:`ALLOCATOR` (index 0); the exit
  status as a shell gives it (128 + n for signal n; 0 for a clean leave); ``id_high``,
  ``id_low`` the mission's id (its simulator's ``id``, below) as two 32-bit halves, each read
  as a signed int32 (:func:`mission_words`): a fleet node ignores a departure of another mission.
* simulator identity, ``std_msgs/String`` (readable with ``ros2 topic echo``):
  ``fleet_sim id=<16 hex digits> host=<hostname> pid=<pid> started=<UTC time>``; ``id`` is
  the mission's: given by the orchestrator that starts the simulator (``mission_id``), else
  drawn at random by the simulator, so two missions on one domain tell each other apart.

Times are sim time: tick k is stamped ``k * dt``.

The four per-tick topics (odometry, command, status, cooperation update) also travel as
serialized bytes (:mod:`uav_msgs_py.cdr`): their ``encode_*_cdr`` write the bytes of the
message their ``encode_*`` builds, and their ``decode_*`` take either the message or the bytes
a ``raw=True`` subscription delivers (bytes in another representation raise
:class:`OtherRepresentation`, which ``uav_msgs_py.fleet_node.decode_payload`` resolves).
"""
from __future__ import annotations

import math
import re

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from std_msgs.msg import Float64MultiArray, Int32MultiArray, MultiArrayDimension, String

from fleet_core.dynamics import yaw_quaternion

from . import cdr, topics

RUNNING, ENDED, ABORTED = 0, 1, 2
AGENT, SIMULATOR, ALLOCATOR = 0, 1, 2
ROLE_NAMES = {AGENT: "agent", SIMULATOR: "simulator", ALLOCATOR: "allocator"}
_NS = 1_000_000_000


class MessageError(ValueError):
    """A message that fails validation; the receiving node drops it."""


class OtherRepresentation(MessageError):
    """Bytes in a representation uav_msgs_py.cdr does not read (XCDR2, parameter lists: another
    vendor's participant may send one); ``msg_type`` is what they should hold.  The node layer
    (uav_msgs_py.fleet_node.decode_payload) then has rclpy deserialise them and decodes the
    message."""

    def __init__(self, msg_type):
        super().__init__(f"a {msg_type.__name__} payload in a representation other than plain CDR")
        self.msg_type = msg_type


def _read(reader, buf: bytes, msg_type, *args):
    """``reader(buf, *args)`` of uav_msgs_py.cdr; MessageError for a malformed payload,
    OtherRepresentation for one this module does not read."""
    try:
        got = reader(buf, *args)
    except cdr.CdrError as exc:
        raise MessageError(f"malformed {msg_type.__name__} payload: {exc}") from exc
    if got is None:
        raise OtherRepresentation(msg_type)
    return got


# --- time ---------------------------------------------------------------------------------
def _stamp_of(tick: int, dt: float) -> tuple[int, int]:
    ns = int(round(tick * dt * _NS))
    return ns // _NS, ns % _NS


def tick_to_stamp(tick: int, dt: float) -> Time:
    sec, nanosec = _stamp_of(tick, dt)
    return Time(sec=sec, nanosec=nanosec)


def encode_clock_cdr(tick: int, dt: float) -> bytes:
    """``/clock`` at tick ``tick`` (a rosgraph_msgs/Clock) as its serialized bytes."""
    return cdr.write_clock(*_stamp_of(tick, dt))


def stamp_to_tick(stamp: Time, dt: float) -> int:
    return _tick_of(stamp.sec, stamp.nanosec, dt)


def _tick_of(sec: int, nanosec: int, dt: float) -> int:
    ns = int(sec) * _NS + int(nanosec)
    tick = int(round(ns / (dt * _NS)))
    if tick < 0 or abs(tick * dt * _NS - ns) > 1000:
        raise MessageError(f"stamp {sec}.{nanosec:09d} is not a tick of dt={dt}")
    return tick


def _finite(values, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise MessageError(f"{what} holds a non-finite number")
    return arr


def _finite_floats(values, what: str) -> list[float]:
    """A few numbers as Python floats, or MessageError if one is not finite (``_finite`` for
    the handful of a state or a command)."""
    out = [float(v) for v in values]
    if not all(map(math.isfinite, out)):
        raise MessageError(f"{what} holds a non-finite number")
    return out


def yaw_of(q) -> float:
    return _yaw(q.x, q.y, q.z, q.w)


def _yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _set_yaw(q, yaw: float) -> None:
    q.x, q.y, q.z, q.w = yaw_quaternion(yaw)


# --- state and command --------------------------------------------------------------------
def encode_odom(vehicle: int, tick: int, state: np.ndarray, dt: float) -> Odometry:
    """State (x, y, v, psi, omega) as Odometry; twist in the body frame (v along +x)."""
    msg = Odometry()
    msg.header.stamp = tick_to_stamp(tick, dt)
    msg.header.frame_id = topics.MAP_FRAME
    msg.child_frame_id = topics.base_frame(vehicle)
    msg.pose.pose.position.x = float(state[0])
    msg.pose.pose.position.y = float(state[1])
    _set_yaw(msg.pose.pose.orientation, float(state[3]))
    msg.twist.twist.linear.x = float(state[2])
    msg.twist.twist.angular.z = float(state[4])
    return msg


def encode_odom_cdr(vehicle: int, tick: int, state: np.ndarray, dt: float) -> bytes:
    """:func:`encode_odom`'s message as its serialized bytes."""
    return cdr.write_odometry(*_stamp_of(tick, dt), topics.MAP_FRAME, topics.base_frame(vehicle),
                              (float(state[0]), float(state[1])), yaw_quaternion(float(state[3])),
                              float(state[2]), float(state[4]))


def decode_odom(msg: Odometry | bytes, vehicle: int, dt: float) -> tuple[int, np.ndarray]:
    if isinstance(msg, bytes):
        sec, nanosec, _, child, pose, twist = _read(cdr.read_odometry, msg, Odometry)
        return _odom(child, sec, nanosec, [pose[0], pose[1], twist[0], *pose[3:7], twist[5]], vehicle, dt)
    q = msg.pose.pose.orientation
    return _odom(msg.child_frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec,
                 [msg.pose.pose.position.x, msg.pose.pose.position.y, msg.twist.twist.linear.x,
                  q.x, q.y, q.z, q.w, msg.twist.twist.angular.z], vehicle, dt)


def _odom(child: str, sec: int, nanosec: int, values: list, vehicle: int, dt: float) -> tuple[int, np.ndarray]:
    """decode_odom's checks on (x, y, v, qx, qy, qz, qw, omega), however they were read."""
    if child != topics.base_frame(vehicle):
        raise MessageError(f"odometry child frame {child!r} is not {topics.base_frame(vehicle)!r}")
    # in Python floats, eight of them (no numpy set-up): a forged huge quaternion gives inf, not
    # numpy's overflow warning
    x, y, v, qx, qy, qz, qw, omega = _finite_floats(values, "odometry")
    if abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) > 1e-3:
        raise MessageError("odometry orientation is not a unit quaternion")
    return _tick_of(sec, nanosec, dt), np.array([x, y, v, _yaw(qx, qy, qz, qw), omega])


def encode_cmd(vehicle: int, tick: int, u: np.ndarray, dt: float) -> AccelStamped:
    """Inputs (u_v, u_omega) of tick ``tick`` in the body frame."""
    msg = AccelStamped()
    msg.header.stamp = tick_to_stamp(tick, dt)
    msg.header.frame_id = topics.base_frame(vehicle)
    msg.accel.linear.x = float(u[0])
    msg.accel.angular.z = float(u[1])
    return msg


def encode_cmd_cdr(vehicle: int, tick: int, u: np.ndarray, dt: float) -> bytes:
    """:func:`encode_cmd`'s message as its serialized bytes."""
    return cdr.write_accel_stamped(*_stamp_of(tick, dt), topics.base_frame(vehicle), float(u[0]), float(u[1]))


def decode_cmd(msg: AccelStamped | bytes, vehicle: int, dt: float) -> tuple[int, np.ndarray]:
    if isinstance(msg, bytes):
        sec, nanosec, frame, accel = _read(cdr.read_accel_stamped, msg, AccelStamped)
        return _cmd(frame, sec, nanosec, [accel[0], accel[5]], vehicle, dt)
    return _cmd(msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec,
                [msg.accel.linear.x, msg.accel.angular.z], vehicle, dt)


def _cmd(frame: str, sec: int, nanosec: int, values: list, vehicle: int, dt: float) -> tuple[int, np.ndarray]:
    if frame != topics.base_frame(vehicle):
        raise MessageError(f"command frame {frame!r} is not {topics.base_frame(vehicle)!r}")
    return _tick_of(sec, nanosec, dt), np.array(_finite_floats(values, "command"))


# --- predicted trajectory -----------------------------------------------------------------
def encode_path(tick: int, states: np.ndarray, dt: float) -> Path:
    """Predicted states (H+1, 5), current first, as a Path with one stamped pose per tick."""
    msg = Path()
    msg.header.stamp = tick_to_stamp(tick, dt)
    msg.header.frame_id = topics.MAP_FRAME
    for k, s in enumerate(np.asarray(states)):
        ps = PoseStamped()
        ps.header.stamp = tick_to_stamp(tick + k, dt)
        ps.header.frame_id = topics.MAP_FRAME
        ps.pose.position.x = float(s[0])
        ps.pose.position.y = float(s[1])
        _set_yaw(ps.pose.orientation, float(s[3]))
        msg.poses.append(ps)
    return msg


def decode_path(msg: Path, dt: float, length: int) -> tuple[int, np.ndarray]:
    """Tick and positions (length, 2) of a predicted path."""
    if len(msg.poses) != length:
        raise MessageError(f"path has {len(msg.poses)} poses, expected {length}")
    if msg.header.frame_id != topics.MAP_FRAME:
        raise MessageError(f"path frame {msg.header.frame_id!r} is not {topics.MAP_FRAME!r}")
    xy = _finite([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses], "path")
    return stamp_to_tick(msg.header.stamp, dt), xy.reshape(length, 2)


# --- multi-array helpers ------------------------------------------------------------------
def _strided(dims: list[tuple[str, int]]) -> list[tuple[str, int, int]]:
    """Row-major (label, size, stride) of a multi-array's dimensions (label, size)."""
    stride = 1
    out = []
    for label, size in reversed(dims):
        stride *= size
        out.append((label, size, stride))
    return list(reversed(out))


def _set_layout(msg, dims: list[tuple[str, int, int]], offset: int) -> None:
    """``msg.layout`` from (label, size, stride) triples, the form uav_msgs_py.cdr writes too."""
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in dims]
    msg.layout.data_offset = offset


def _layout(msg, dims: list[tuple[str, int]], offset: int) -> None:
    _set_layout(msg, _strided(dims), offset)


def _whole(arr: np.ndarray, what: str, upper: int) -> np.ndarray:
    """Finite ``arr`` as int64, or MessageError unless every value is a whole number in [0, upper)."""
    if ((arr < 0) | (arr >= upper) | (arr != np.floor(arr))).any():
        raise MessageError(f"{what} must be whole numbers in [0, {upper})")
    return arr.astype(np.int64)


def _ids(values, what: str, upper: int) -> np.ndarray:
    return _whole(_finite(values, what), what, upper)


def _coop_parts(vehicle: int, tick: int, plan_xy: np.ndarray, idx: np.ndarray, levels: np.ndarray):
    """A cooperation update's layout (label, size, stride) and data, for either encoding:
    vehicle, tick, the s steps, the s x then the s y, then index, level pairs."""
    xy = np.asarray(plan_xy, dtype=float)
    s, n = len(xy), len(idx)
    data = np.empty(3 + 2 * s + 2 * n)
    data[:3] = vehicle, tick, s
    data[3:3 + s] = xy[:, 0]
    data[3 + s:3 + 2 * s] = xy[:, 1]
    data[3 + 2 * s::2] = idx
    data[4 + 2 * s::2] = levels
    dims = [("plan_xy", 2 * s, 2 * s), ("cells_index_level", 2 * n, 2 * n)]
    return dims, data


def encode_coop_update(vehicle: int, tick: int, plan_xy: np.ndarray, idx: np.ndarray,
                       levels: np.ndarray) -> Float64MultiArray:
    """A vehicle's tick share: predicted positions (s, 2), current first, and its grid delta."""
    dims, data = _coop_parts(vehicle, tick, plan_xy, idx, levels)
    msg = Float64MultiArray()
    _set_layout(msg, dims, 3)
    msg.data = data.tolist()
    return msg


def encode_coop_update_cdr(vehicle: int, tick: int, plan_xy: np.ndarray, idx: np.ndarray,
                           levels: np.ndarray) -> bytes:
    """:func:`encode_coop_update`'s message as its serialized bytes."""
    dims, data = _coop_parts(vehicle, tick, plan_xy, idx, levels)
    return cdr.write_multiarray(dims, 3, data)


def _multiarray_data(msg, dtype: str, msg_type) -> np.ndarray:
    """The data of a multi-array message or of its serialized bytes."""
    if isinstance(msg, bytes):
        return _read(cdr.read_multiarray, msg, msg_type, dtype)
    return np.asarray(msg.data, dtype=float if dtype == "f8" else np.int64)


def _whole_in(x: float, upper: int) -> bool:
    return 0.0 <= x < upper and x == math.floor(x)


def decode_coop_update(msg: Float64MultiArray | bytes, n_vehicles: int, steps: int, n_cells: int):
    """(vehicle, tick, plan_xy (steps, 2), idx, levels) of a cooperation update.

    Every agent decodes every peer's update each tick (n - 1 of them), so the checks are one
    pass over the numbers (finite, then the indices and levels in one vectorised test each)
    rather than one call per field: 0.1 ms per message was the largest share of the fleet-size
    dependent cost in a profile of a 32-vehicle in-process mission.
    """
    data = _multiarray_data(msg, "f8", Float64MultiArray)
    head = 3 + 2 * steps
    if data.size < head or (data.size - head) % 2 or data.size > head + 2 * n_cells:
        raise MessageError(f"cooperation update of {data.size} numbers is malformed "
                           f"(expected 3 + 2 x {steps} plan numbers and index/level pairs)")
    if not np.isfinite(data).all():
        raise MessageError("cooperation update holds a non-finite number")
    v, t = float(data[0]), float(data[1])
    if not _whole_in(v, n_vehicles):
        raise MessageError(f"cooperation update vehicle must be a whole number in [0, {n_vehicles})")
    if not _whole_in(t, 2**31):
        raise MessageError("cooperation update tick must be a whole number in [0, 2147483648)")
    if data[2] != steps:
        raise MessageError(f"cooperation update plan has {data[2]:g} steps, expected {steps}")
    xy = data[3:head].reshape(2, steps).T
    cells = data[head:]
    idx = _whole(cells[0::2], "cooperation update cell index", n_cells)
    levels = cells[1::2]
    if ((levels < 0.0) | (levels > 1.0)).any():
        raise MessageError("cooperation update level outside [0, 1]")
    return int(v), int(t), xy, idx, levels


def encode_cost_row(vehicle: int, round_tick: int, position: np.ndarray, row: np.ndarray) -> Float64MultiArray:
    """``[vehicle, round, x, y, r_i0 ...]``: an eq. 10 row with the position (m, ENU) it was
    computed at, the vehicle's odometry at the round's tick.  The allocator's reachability test
    needs that position; carried here, the allocator needs no odometry of its own (n readers
    fewer on the simulator's per-tick topics)."""
    msg = Float64MultiArray()
    _layout(msg, [("exits", len(row))], 4)
    msg.data = [float(vehicle), float(round_tick), float(position[0]), float(position[1])] + [float(r) for r in row]
    return msg


def decode_cost_row(msg: Float64MultiArray, n_vehicles: int, n_exits: int):
    """(vehicle, round, position (2,), row (n_exits,)) of an eq. 10 cost row."""
    data = np.asarray(msg.data, dtype=float)
    if data.size != 4 + n_exits:
        raise MessageError(f"cost row of {data.size} numbers, expected {4 + n_exits}")
    vehicle = int(_ids(data[:1], "cost row vehicle", n_vehicles)[0])
    rnd = int(_ids(data[1:2], "cost row round", 2**31)[0])
    return vehicle, rnd, _finite(data[2:4], "cost row position"), _finite(data[4:], "cost row")


def encode_assignment(round_tick: int, exit_of: np.ndarray) -> Int32MultiArray:
    msg = Int32MultiArray()
    _layout(msg, [("vehicles", len(exit_of))], 1)
    msg.data = [int(round_tick)] + [int(e) for e in exit_of]
    return msg


def decode_assignment(msg: Int32MultiArray, n_vehicles: int, n_exits: int):
    """(round, exit_of (n_vehicles,)) with -1 for an unassigned vehicle."""
    data = np.asarray(msg.data, dtype=np.int64)
    if data.size != 1 + n_vehicles:
        raise MessageError(f"assignment of {data.size} numbers, expected {1 + n_vehicles}")
    if data[0] < 0 or np.any(data[1:] < -1) or np.any(data[1:] >= n_exits):
        raise MessageError("assignment holds an unknown exit or a negative round")
    return int(data[0]), data[1:].copy()


def encode_exits(exits: np.ndarray, capacities: np.ndarray) -> Float64MultiArray:
    msg = Float64MultiArray()
    _layout(msg, [("exits", len(exits)), ("x_y_capacity", 3)], 0)
    msg.data = np.column_stack([exits, capacities]).astype(float).ravel().tolist()
    return msg


def decode_exits(msg: Float64MultiArray, n_exits: int) -> tuple[np.ndarray, np.ndarray]:
    """The mission's ``n_exits`` exits (positions (n_exits, 2), capacities)."""
    data = _finite(msg.data, "exits")
    if data.size == 0 or data.size % 3:
        raise MessageError(f"exits message of {data.size} numbers is not rows of (x, y, capacity)")
    if data.size != 3 * n_exits:
        raise MessageError(f"{data.size // 3} exits, expected {n_exits}")
    rows = data.reshape(-1, 3)
    caps = rows[:, 2]
    if np.any(caps < 1) or np.any(caps != np.round(caps)):
        raise MessageError("exit capacities must be whole numbers >= 1")
    return rows[:, :2].copy(), caps.astype(np.int64)


def encode_states(states: np.ndarray) -> Float64MultiArray:
    msg = Float64MultiArray()
    _layout(msg, [("vehicles", len(states)), ("x_y_v_psi_omega", 5)], 0)
    msg.data = np.asarray(states, dtype=float).ravel().tolist()
    return msg


def decode_states(msg: Float64MultiArray, n_vehicles: int) -> np.ndarray:
    """Every vehicle's state (n, 5) at the start of the mission."""
    data = _finite(msg.data, "initial states")
    if data.size != 5 * n_vehicles:
        raise MessageError(f"initial states of {data.size} numbers, expected 5 x {n_vehicles} vehicles")
    return data.reshape(n_vehicles, 5)


def _status_parts(tick: int, phase: int, live: list[int]) -> tuple[list, list[int]]:
    return _strided([("live", len(live))]), [int(tick), int(phase)] + [int(i) for i in live]


def encode_status(tick: int, phase: int, live: list[int]) -> Int32MultiArray:
    dims, data = _status_parts(tick, phase, live)
    msg = Int32MultiArray()
    _set_layout(msg, dims, 2)
    msg.data = data
    return msg


def encode_status_cdr(tick: int, phase: int, live: list[int]) -> bytes:
    """:func:`encode_status`'s message as its serialized bytes."""
    dims, data = _status_parts(tick, phase, live)
    return cdr.write_multiarray(dims, 2, np.array(data, dtype="<i4"))


def decode_status(msg: Int32MultiArray | bytes, n_vehicles: int) -> tuple[int, int, list[int]]:
    # a handful of ints every tick for every node: plain Python checks them in a tenth of the time
    # numpy's array set-up takes (116 against about 10 us a message, measured)
    if isinstance(msg, bytes):
        data = _multiarray_data(msg, "i4", Int32MultiArray).tolist()
    else:
        data = [int(x) for x in msg.data]
    if len(data) < 2 or len(data) > 2 + n_vehicles:
        raise MessageError(f"status of {len(data)} numbers is malformed")
    tick, phase, live = data[0], data[1], data[2:]
    if tick < 0 or phase not in (RUNNING, ENDED, ABORTED) or any(not 0 <= i < n_vehicles for i in live) or \
            len(set(live)) != len(live):
        raise MessageError("status holds a negative tick, an unknown phase or bad vehicle ids")
    return tick, phase, sorted(live)


MISSION_ID = re.compile(r"[0-9a-f]{16}")


def mission_words(mission_id: str) -> tuple[int, int]:
    """A mission id (16 hex digits: 64 bits) as the two signed int32 of a departure, high half
    first: ``0123456789abcdef`` is (0x01234567, 0x89abcdef - 2**32)."""
    if not MISSION_ID.fullmatch(mission_id):
        raise ValueError(f"mission id {mission_id!r} is not 16 lowercase hex digits")
    return tuple(int.from_bytes(bytes.fromhex(mission_id[k:k + 8]), "big", signed=True) for k in (0, 8))


def encode_departure(role: int, index: int, status: int, mission_id: str | None = None) -> Int32MultiArray:
    """A departure, stamped with ``mission_id`` when the sender knows its mission."""
    words = [] if mission_id is None else list(mission_words(mission_id))
    msg = Int32MultiArray()
    _layout(msg, [("role_index_status" + ("_mission" if words else ""), 3 + len(words))], 0)
    msg.data = [int(role), int(index), int(status), *words]
    return msg


def decode_departure(msg: Int32MultiArray, n_vehicles: int) -> tuple[int, int, int, str | None]:
    """(role, index, exit status, mission id or None for an unstamped departure)."""
    data = np.asarray(msg.data, dtype=np.int64)
    if data.size not in (3, 5):
        raise MessageError(f"departure of {data.size} numbers, expected 3 (or 5 with the mission's id)")
    role, index, status = (int(x) for x in data[:3])
    if role not in ROLE_NAMES or not (0 <= index < (n_vehicles if role == AGENT else 1)) or \
            not -255 <= status <= 255:
        raise MessageError(f"departure {data[:3].tolist()} names an unknown role, index or exit status")
    mission = None if data.size == 3 else "".join(f"{int(w) & 0xFFFFFFFF:08x}" for w in data[3:])
    return role, index, status, mission


_SIMULATOR_ID = re.compile(r"fleet_sim id=(?P<id>" + MISSION_ID.pattern + r") host=(?P<host>[A-Za-z0-9._-]{1,253}) "
                           r"pid=(?P<pid>[0-9]{1,10}) started=(?P<started>[0-9T:Z-]{1,32})")


def encode_simulator(sim_id: str, host: str, pid: int, started: str) -> String:
    """A simulator's identity (``topics.SIMULATOR``); ``started`` e.g. ``2026-12-22T12:30:00Z``."""
    host = re.sub(r"[^A-Za-z0-9._-]", "_", host)[:253] or "unknown"
    return String(data=f"fleet_sim id={sim_id} host={host} pid={int(pid)} started={started}")


def decode_simulator(msg: String) -> dict[str, str]:
    """The fields of a simulator identity (``id``, ``host``, ``pid``, ``started``)."""
    got = _SIMULATOR_ID.fullmatch(msg.data) if len(msg.data) <= 400 else None
    if got is None:
        raise MessageError(f"simulator identity {msg.data[:80]!r} is not 'fleet_sim id=... host=... pid=... "
                           f"started=...'")
    return got.groupdict()


def departed_node(role: int, index: int) -> str:
    """The node a departure is about."""
    if role == AGENT:
        return topics.agent_node_name(index)
    return topics.SIM_NODE if role == SIMULATOR else topics.ALLOCATOR_NODE


def encode_map(G: np.ndarray, d_grid: float, stamp: Time) -> OccupancyGrid:
    """Exploration map for RViz: cell value = round(100 G) (0 unexplored, 100 fully)."""
    msg = OccupancyGrid()
    msg.header.stamp = stamp
    msg.header.frame_id = topics.MAP_FRAME
    msg.info.map_load_time = stamp
    msg.info.resolution = float(d_grid)
    msg.info.width = G.shape[1]
    msg.info.height = G.shape[0]
    msg.info.origin.orientation.w = 1.0
    msg.data = np.round(100.0 * G).astype(np.int8).ravel().tolist()
    return msg
