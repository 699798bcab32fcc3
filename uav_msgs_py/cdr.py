"""The fleet's per-tick messages as CDR bytes, read and written without rclpy message objects.

Every tick the simulator sends each vehicle its ``nav_msgs/Odometry`` and everyone the status
(``std_msgs/Int32MultiArray``), each agent sends its command (``geometry_msgs/AccelStamped``)
and its cooperation update (``std_msgs/Float64MultiArray``, read by every other agent).
Through rclpy each of them is built as a tree of Python objects on one side and taken apart
on the other: an Odometry costs 14-23 us to build, 10-20 us to convert for the middleware and
37-64 us to turn back into objects on arrival (measured, calibration 13-14 ms).  The nodes
publish these topics as serialized bytes (``Publisher.publish(bytes)``) and subscribe with
``raw=True``; this module writes and reads those bytes directly (``struct`` and
``numpy.frombuffer``): an Odometry in 4 us and back in 11 us (since the second pass of
docs/performance.md, 4 and 7 us with the codec's checks), and the in-process mission
with every answer replayed loops in 0.73 s instead of 1.03 s.

The bytes are what rmw_fastrtps_cpp writes for the same message: plain CDR (XCDR1), little
endian, after the 4-byte encapsulation header ``00 01 00 00`` (big-endian CDR, header
``00 00``, is read too); each primitive aligned to its size counted from the end of that
header, a string as a uint32 length (the NUL included), the characters and the NUL, a
sequence as a uint32 count and its elements.  Padding is
written as zeros (Fast CDR leaves whatever was in memory).  So every other subscriber
(``ros2 topic echo``, a recorder, RViz) reads them as the standard messages they are, and
``test/test_cdr.py`` holds each writer to what rclpy makes of ``uav_msgs_py.codec``'s message
encoders, which stay the readable reference.

Reading returns None for a payload in another representation (XCDR2, parameter lists: a
participant other than ours may send one), and the caller falls back to rclpy's own
``deserialize_message``; a truncated or inconsistent payload raises :class:`CdrError`.
"""
from __future__ import annotations

import functools
import struct

import numpy as np

# representation identifier -> byte order: CDR_LE, CDR_BE
_ORDER = {b"\x00\x01": "<", b"\x00\x00": ">"}
_START = 4                             # alignment counts from the end of the header
_U32 = {o: struct.Struct(o + "I") for o in "<>"}
_STAMP = {o: struct.Struct(o + "iI") for o in "<>"}
_DIM_SIZES = {o: struct.Struct(o + "II") for o in "<>"}
MAX_DIMS = 16                          # a multi-array layout with more is refused


class CdrError(ValueError):
    """A payload that is not a well-formed message of the expected type."""


def byte_order(buf: bytes) -> str | None:
    """``<`` or ``>`` for a payload in plain CDR (the representations this module reads), else None."""
    return _ORDER.get(buf[:2]) if len(buf) >= _START else None


# Reading is a chain of position-passing functions rather than a reader object: decoding an
# Odometry went from 23 to 7 us (calibration 19-21 ms), most of it the method calls and the
# numpy copy of 85 numbers of which the fleet uses 8.  Each takes the payload, the position after the
# previous field and the byte order, checks the bounds, and returns the field and the
# position after it.
def _early(buf: bytes) -> CdrError:
    return CdrError(f"payload of {len(buf)} bytes ends early")


def _u32(buf: bytes, pos: int, order: str) -> tuple[int, int]:
    pos += (_START - pos) % 4
    if pos + 4 > len(buf):
        raise _early(buf)
    return _U32[order].unpack_from(buf, pos)[0], pos + 4


def _stamp(buf: bytes, order: str) -> tuple[int, int, int]:
    """A message's leading builtin_interfaces/Time: (sec, nanosec, the position after it)."""
    if _START + 8 > len(buf):
        raise _early(buf)
    sec, nanosec = _STAMP[order].unpack_from(buf, _START)
    return sec, nanosec, _START + 8


def _string(buf: bytes, pos: int, order: str) -> tuple[str, int]:
    n, pos = _u32(buf, pos, order)
    end = pos + n
    if n < 1:
        raise CdrError("a string without its terminating NUL")
    if end > len(buf):
        raise _early(buf)
    if buf[end - 1] != 0:
        raise CdrError("a string without its terminating NUL")
    try:
        return buf[pos:end - 1].decode("utf-8"), end
    except UnicodeDecodeError as exc:
        raise CdrError("a string that is not UTF-8") from exc


@functools.lru_cache(maxsize=64)
def _doubles_struct(order: str, count: int) -> struct.Struct:
    return struct.Struct(f"{order}{count}d")


def _doubles(buf: bytes, pos: int, order: str, count: int) -> tuple[tuple, int]:
    """``count`` float64 as Python floats (a handful: no numpy array to set up)."""
    pos += (_START - pos) % 8
    if pos + 8 * count > len(buf):
        raise _early(buf)
    return _doubles_struct(order, count).unpack_from(buf, pos), pos + 8 * count


def _array(buf: bytes, pos: int, order: str, dtype: np.dtype, count: int) -> tuple[np.ndarray, int]:
    """``count`` values of ``dtype``, aligned to their size, in native byte order; a copy
    (the payload is read-only)."""
    size = dtype.itemsize
    pos += (_START - pos) % size
    if pos + count * size > len(buf):
        raise _early(buf)
    out = np.frombuffer(buf, dtype=dtype.newbyteorder(order), count=count, offset=pos)
    return out.astype(dtype), pos + count * size


def _skip_layout(buf: bytes, pos: int, order: str) -> int:
    """A std_msgs/MultiArrayLayout, skipped (the fleet's decoders check the data alone): the
    position after it."""
    dims, pos = _u32(buf, pos, order)
    if dims > MAX_DIMS:
        raise CdrError(f"a multi-array layout of {dims} dimensions")
    for _ in range(dims):
        _, pos = _string(buf, pos, order)
        pos += (_START - pos) % 4
        if pos + 8 > len(buf):
            raise _early(buf)
        pos += 8
    return _u32(buf, pos, order)[1]         # data_offset


class _Writer:
    """A payload built in order, padded as CDR aligns: what the per-tick writers below cache
    (frames, layouts) and the one-off messages (the clock) are built with."""

    __slots__ = ("order", "parts", "pos")

    def __init__(self, order: str = "<"):
        self.order = order
        self.parts = [(b"\x00\x01" if order == "<" else b"\x00\x00") + b"\x00\x00"]
        self.pos = 0                     # bytes after the header

    def align(self, n: int) -> None:
        pad = (-self.pos) % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.pos += pad

    def raw(self, data: bytes) -> None:
        self.parts.append(data)
        self.pos += len(data)

    def u32(self, v: int) -> None:
        self.align(4)
        self.raw(_U32[self.order].pack(v))

    def stamp(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.raw(_STAMP[self.order].pack(sec, nanosec))

    def string(self, s: str) -> None:
        data = s.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.raw(data)

    def layout(self, dims: list[tuple[str, int, int]], data_offset: int) -> None:
        self.u32(len(dims))
        for label, size, stride in dims:
            self.string(label)
            self.align(4)
            self.raw(_DIM_SIZES[self.order].pack(size, stride))
        self.u32(data_offset)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


_F64 = np.dtype("<f8")
_I32 = np.dtype("<i4")
# nav_msgs/Odometry after its two frames: pose (position xyz, orientation xyzw), its 6 x 6
# covariance, twist (linear xyz, angular xyz), its covariance
_ODOM_VALUES = 7 + 36 + 6 + 36
_TWIST_AT = 7 + 36


def read_odometry(buf: bytes) -> tuple[int, int, str, str, tuple, tuple] | None:
    """(sec, nanosec, frame_id, child_frame_id, pose (position xyz, orientation xyzw), twist
    (linear xyz, angular xyz)) of an Odometry, as Python floats, or None for a representation
    other than plain CDR.  The covariances are skipped, not read, but must be there."""
    order = byte_order(buf)
    if order is None:
        return None
    sec, nanosec, pos = _stamp(buf, order)
    frame, pos = _string(buf, pos, order)
    child, pos = _string(buf, pos, order)
    pos += (_START - pos) % 8
    if pos + 8 * _ODOM_VALUES > len(buf):
        raise _early(buf)
    pose, _ = _doubles(buf, pos, order, 7)
    twist, _ = _doubles(buf, pos + 8 * _TWIST_AT, order, 6)
    return sec, nanosec, frame, child, pose, twist


# The per-tick writers pack their numbers with one struct call after a cached block of what a
# topic repeats (frames, a multi-array's layout), built once by _Writer: the same bytes, an
# Odometry in 2.4 us instead of 4.5, an AccelStamped in 0.7 instead of 3.4, a cooperation
# update's multi-array in 1.3 instead of 5-6 (calibration 19 ms).
_HEADER = {o: (b"\x00\x01" if o == "<" else b"\x00\x00") + b"\x00\x00" for o in "<>"}
_ODOM_PACK = {o: struct.Struct(f"{o}{_ODOM_VALUES}d") for o in "<>"}
_ACCEL_PACK = {o: struct.Struct(o + "6d") for o in "<>"}
_ZEROS_36 = (0.0,) * 36


@functools.lru_cache(maxsize=1024)
def _after_stamp(order: str, strings: tuple[str, ...], align: int) -> bytes:
    """What follows a message's leading stamp: ``strings``, then the padding to ``align``."""
    w = _Writer(order)
    w.stamp(0, 0)
    for s in strings:
        w.string(s)
    w.align(align)
    return w.bytes()[_START + 8:]


@functools.lru_cache(maxsize=1024)
def _before_data(order: str, dims: tuple, data_offset: int, count: int, itemsize: int) -> bytes:
    """A multi-array up to its data: the header, the layout, the data's count and padding."""
    w = _Writer(order)
    w.layout(list(dims), data_offset)
    w.u32(count)
    w.align(itemsize)
    return w.bytes()


def write_odometry(sec: int, nanosec: int, frame: str, child: str, position_xy, quaternion_xyzw,
                   linear_x: float, angular_z: float, order: str = "<") -> bytes:
    """An Odometry with a planar pose and twist, zero covariances (``order``: ``<`` little
    endian, as the fleet sends, or ``>``)."""
    x, y = position_xy
    qx, qy, qz, qw = quaternion_xyzw
    return b"".join((_HEADER[order], _STAMP[order].pack(sec, nanosec), _after_stamp(order, (frame, child), 8),
                     _ODOM_PACK[order].pack(x, y, 0.0, qx, qy, qz, qw, *_ZEROS_36,
                                            linear_x, 0.0, 0.0, 0.0, 0.0, angular_z, *_ZEROS_36)))


def write_clock(sec: int, nanosec: int, order: str = "<") -> bytes:
    """A rosgraph_msgs/Clock: its one builtin_interfaces/Time."""
    w = _Writer(order)
    w.stamp(sec, nanosec)
    return w.bytes()


def read_accel_stamped(buf: bytes) -> tuple[int, int, str, tuple] | None:
    """(sec, nanosec, frame_id, accel (linear xyz, angular xyz) as Python floats) of an
    AccelStamped, or None for another representation."""
    order = byte_order(buf)
    if order is None:
        return None
    sec, nanosec, pos = _stamp(buf, order)
    frame, pos = _string(buf, pos, order)
    return sec, nanosec, frame, _doubles(buf, pos, order, 6)[0]


def write_accel_stamped(sec: int, nanosec: int, frame: str, linear_x: float, angular_z: float,
                        order: str = "<") -> bytes:
    return b"".join((_HEADER[order], _STAMP[order].pack(sec, nanosec), _after_stamp(order, (frame,), 8),
                     _ACCEL_PACK[order].pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)))


def read_multiarray(buf: bytes, dtype: str) -> np.ndarray | None:
    """The data of a Float64MultiArray (``dtype`` ``f8``) or Int32MultiArray (``i4``), or None
    for another representation."""
    order = byte_order(buf)
    if order is None:
        return None
    count, pos = _u32(buf, _skip_layout(buf, _START, order), order)
    # _array checks the count against the bytes left
    return _array(buf, pos, order, _F64 if dtype == "f8" else _I32, count)[0]


def write_multiarray(dims: list[tuple[str, int, int]], data_offset: int, data: np.ndarray,
                     order: str = "<") -> bytes:
    """A multi-array: ``dims`` as (label, size, stride), ``data`` float64 or int32."""
    head = _before_data(order, tuple(dims), data_offset, data.size, data.dtype.itemsize)
    return head + data.astype(data.dtype.newbyteorder(order)).tobytes()
