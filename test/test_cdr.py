"""uav_msgs_py.cdr against rclpy's own serialisation: the bytes the fleet writes for its
per-tick topics are the standard messages (any subscriber reads them), and bytes in another
representation are still decoded (uav_msgs_py.fleet_node.decode_payload)."""
import numpy as np
import pytest
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from fleet_core.dynamics import yaw_quaternion
from uav_msgs_py import codec

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("case", range(4))
def test_cdr_writers_give_the_messages_of_the_encoders(case):
    """Each writer's bytes are the message its typed encoder builds, read back by rclpy, and as
    long as rclpy's serialisation of it (they differ only in padding, which Fast CDR leaves as it
    found it in memory); rclpy's bytes decode as the message does."""
    from rclpy.serialization import (  # collection stays rclpy-free
        deserialize_message,
        serialize_message,
    )
    rng = np.random.default_rng(case)
    vehicle, tick = int(rng.integers(0, 12)), int(rng.integers(0, 5000))
    state = rng.normal(size=5) * [30.0, 30.0, 1.0, 3.0, 0.3]
    xy = rng.normal(size=(22, 2)) * 40.0
    cells = int(rng.integers(0, 40))
    idx, levels = rng.choice(961, size=cells, replace=False), rng.uniform(0.0, 1.0, size=cells)
    live = sorted(rng.choice(12, size=int(rng.integers(0, 12)), replace=False).tolist())
    for encode, encode_cdr, decode, msg_type, args, dec_args in (
            (codec.encode_odom, codec.encode_odom_cdr, codec.decode_odom, Odometry, (vehicle, tick, state, 0.1),
             (vehicle, 0.1)),
            (codec.encode_cmd, codec.encode_cmd_cdr, codec.decode_cmd, AccelStamped, (vehicle, tick, state[:2], 0.1),
             (vehicle, 0.1)),
            (codec.encode_status, codec.encode_status_cdr, codec.decode_status, Int32MultiArray,
             (tick, case % 3, live), (12,)),
            (codec.encode_coop_update, codec.encode_coop_update_cdr, codec.decode_coop_update, Float64MultiArray,
             (vehicle, tick, xy, idx, levels), (12, 22, 961))):
        msg = encode(*args)
        theirs, ours = serialize_message(msg), encode_cdr(*args)
        assert ours[:4] == b"\x00\x01\x00\x00" and len(ours) == len(theirs)
        assert deserialize_message(ours, msg_type) == msg
        for a, b in zip(decode(theirs, *dec_args), decode(msg, *dec_args)):
            assert np.array_equal(a, b)


@pytest.mark.parametrize("tick, dt", [(0, 1.0), (57, 1.0), (123456, 0.1), (3, 0.25)])
def test_the_clock_bytes_are_the_clock_message_of_the_tick(tick, dt):
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock

    msg = Clock(clock=codec.tick_to_stamp(tick, dt))
    ours = codec.encode_clock_cdr(tick, dt)
    assert ours == serialize_message(msg)          # no padding: a header and two 32-bit fields
    assert deserialize_message(ours, Clock) == msg
    assert codec.stamp_to_tick(deserialize_message(ours, Clock).clock, dt) == tick


def test_big_endian_writers_give_the_messages_rclpy_reads():
    """The cdr writers in big-endian order (what another platform's participant sends) write the
    message rclpy reads from them, and it decodes as the little-endian bytes do."""
    from rclpy.serialization import deserialize_message

    from uav_msgs_py import cdr
    st = np.array([12.5, 40.0, 0.65, -2.5, 0.2])
    msg = codec.encode_odom(3, 17, st, 1.0)
    odom = cdr.write_odometry(17, 0, "map", "uav_3/base_link", (st[0], st[1]), yaw_quaternion(st[3]),
                              st[2], st[4], order=">")
    assert deserialize_message(odom, Odometry) == msg
    cmd = cdr.write_accel_stamped(4, 0, "uav_1/base_link", 0.05, -0.1, order=">")
    assert deserialize_message(cmd, AccelStamped) == codec.encode_cmd(1, 4, np.array([0.05, -0.1]), 1.0)
    status = cdr.write_multiarray([("live", 2, 2)], 2, np.array([7, 0, 2, 0], dtype=np.int32), order=">")
    assert deserialize_message(status, Int32MultiArray) == codec.encode_status(7, codec.RUNNING, [2, 0])
    xy = np.column_stack([np.arange(22.0), np.arange(22.0) * 0.5])
    data = np.concatenate([[2, 50, 22], xy[:, 0], xy[:, 1], [3, 0.25]])
    update = cdr.write_multiarray([("plan_xy", 44, 44), ("cells_index_level", 2, 2)], 3, data, order=">")
    assert deserialize_message(update, Float64MultiArray) == codec.encode_coop_update(
        2, 50, xy, np.array([3]), np.array([0.25]))
    for a, b in zip(codec.decode_coop_update(update, 4, 22, 961),
                    codec.decode_coop_update(codec.encode_coop_update_cdr(2, 50, xy, np.array([3]), np.array([0.25])),
                                             4, 22, 961)):
        assert np.array_equal(a, b)


def test_bytes_in_another_representation_are_decoded_through_rclpy():
    """An XCDR2 status (what another vendor's participant may send): the codec does not read it,
    decode_payload has rclpy deserialise it; garbage in that representation is a MessageError."""
    from uav_msgs_py.fleet_node import decode_payload
    xcdr2 = b"\x00\x07\x00\x00" + codec.encode_status_cdr(7, codec.RUNNING, [3, 1])[4:]
    with pytest.raises(codec.OtherRepresentation):
        codec.decode_status(xcdr2, 4)
    assert decode_payload(codec.decode_status, xcdr2, 4) == (7, codec.RUNNING, [1, 3])
    with pytest.raises(codec.MessageError):
        decode_payload(codec.decode_status, b"\x00\x06\x00\x00\xff", 4)


def test_bytes_rclpy_cannot_deserialise_reach_it_once_per_window(monkeypatch):
    """rclpy's type support prints two lines on stderr for every payload it fails on, past any
    rate limit of the node's: after one failure on a topic, bytes in another representation are
    dropped unread there for OTHER_RETRY_S (plain CDR and other topics are not held up)."""
    import types

    import rclpy
    from rclpy.context import Context

    from uav_msgs_py import fleet_node
    calls = []
    real = fleet_node.deserialize_message
    monkeypatch.setattr(fleet_node, "deserialize_message", lambda b, t: calls.append(b) or real(b, t))
    clock = [1000.0]
    monkeypatch.setattr(fleet_node, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    garbage = b"\x00\x07\x00\x00" + b"\xff" * 12
    xcdr2 = b"\x00\x07\x00\x00" + codec.encode_status_cdr(7, codec.RUNNING, [3, 1])[4:]
    ctx = Context()
    rclpy.init(context=ctx)
    node = fleet_node.FleetNode("xcdr_probe", context=ctx)
    try:
        for _ in range(50):
            assert node.decode("status", "status", codec.decode_status, garbage, 4) is None
        assert len(calls) == 1 and node.dropped == 50
        assert node.decode("status", "status", codec.decode_status, xcdr2, 4) is None     # held up
        assert node.decode("status", "status", codec.decode_status, codec.encode_status_cdr(8, codec.RUNNING, [0]),
                           4) == (8, codec.RUNNING, [0])
        assert node.decode("other", "status", codec.decode_status, xcdr2, 4) == (7, codec.RUNNING, [1, 3])
        clock[0] += fleet_node.OTHER_RETRY_S
        assert node.decode("status", "status", codec.decode_status, xcdr2, 4) == (7, codec.RUNNING, [1, 3])
        assert len(calls) == 3
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
