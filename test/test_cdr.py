"""uav_msgs_py.cdr against rclpy's own serialisation: the bytes the fleet writes for its
per-tick topics are the standard messages (any subscriber reads them), and bytes in another
representation are still decoded (uav_msgs_py.fleet_node.decode_payload)."""
import struct

import numpy as np
import pytest
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, Int32MultiArray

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


def test_bytes_in_another_representation_are_decoded_through_rclpy():
    """A big-endian status (what another platform's participant may send): the codec cannot read
    it, decode_payload has rclpy deserialise it; garbage in that representation is a MessageError."""
    from uav_msgs_py.fleet_node import decode_payload
    big_endian = (b"\x00\x00\x00\x00" + struct.pack(">I", 1) + struct.pack(">I", 5) + b"live\x00" + b"\x00" * 3
                  + struct.pack(">III", 2, 2, 2) + struct.pack(">I", 4) + struct.pack(">iiii", 7, 0, 3, 1))
    with pytest.raises(codec.OtherRepresentation):
        codec.decode_status(big_endian, 4)
    assert decode_payload(codec.decode_status, big_endian, 4) == (7, codec.RUNNING, [1, 3])
    with pytest.raises(codec.MessageError):
        decode_payload(codec.decode_status, b"\x00\x00\x00\x00\xff", 4)
