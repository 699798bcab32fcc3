import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String

from fleet_core.dynamics import yaw_quaternion
from uav_msgs_py import codec

pytestmark = pytest.mark.unit


def test_stamps():
    assert codec.stamp_to_tick(codec.tick_to_stamp(123, 0.1), 0.1) == 123
    with pytest.raises(codec.MessageError):
        codec.stamp_to_tick(Time(sec=1, nanosec=500_000_000), 1.0)
    with pytest.raises(codec.MessageError):
        codec.stamp_to_tick(Time(sec=-5, nanosec=0), 1.0)


def test_odom_round_trip_and_validation():
    state = np.array([12.5, 40.0, 0.65, -2.5, 0.2])
    msg = codec.encode_odom(3, 17, state, 1.0)
    assert msg.child_frame_id == "uav_3/base_link" and msg.header.frame_id == "map"
    tick, back = codec.decode_odom(msg, 3, 1.0)
    assert tick == 17
    np.testing.assert_allclose(back, state, atol=1e-12)
    with pytest.raises(codec.MessageError, match="child frame"):
        codec.decode_odom(msg, 2, 1.0)
    msg.pose.pose.position.x = math.nan
    with pytest.raises(codec.MessageError, match="non-finite"):
        codec.decode_odom(msg, 3, 1.0)


def test_cmd_and_path():
    msg = codec.encode_cmd(1, 4, np.array([0.05, -0.1]), 1.0)
    assert codec.decode_cmd(msg, 1, 1.0)[0] == 4
    np.testing.assert_allclose(codec.decode_cmd(msg, 1, 1.0)[1], [0.05, -0.1])
    states = np.column_stack([np.arange(22.0), np.arange(22.0), np.ones(22), np.zeros(22), np.zeros(22)])
    path = codec.encode_path(9, states, 1.0)
    assert path.poses[5].header.stamp.sec == 14
    tick, xy = codec.decode_path(path, 1.0, 22)
    assert tick == 9 and xy.shape == (22, 2) and xy[21, 0] == 21.0
    with pytest.raises(codec.MessageError, match="poses"):
        codec.decode_path(path, 1.0, 21)
    path.poses[3].pose.position.y = math.inf
    with pytest.raises(codec.MessageError):
        codec.decode_path(path, 1.0, 22)


def test_coop_update_round_trip_is_exact_and_validated():
    idx = np.array([3, 1000])
    lv = np.array([0.1234567890123, 1.0])
    xy = np.column_stack([np.arange(22.0) + 0.125, np.arange(22.0) * 2.0])
    msg = codec.encode_coop_update(2, 50, xy, idx, lv)
    assert msg.layout.data_offset == 3 and [d.label for d in msg.layout.dim] == ["plan_xy", "cells_index_level"]
    assert len(msg.data) == 3 + 44 + 4
    v, t, xy2, i2, l2 = codec.decode_coop_update(msg, 4, 22, 1024)
    assert (v, t) == (2, 50) and i2.tolist() == [3, 1000]
    assert l2.tolist() == lv.tolist() and np.array_equal(xy2, xy)
    head = [1.0, 1.0, 22.0] + [0.0] * 44
    for data in ([9.0] + head[1:] + [3.0, 0.5],        # unknown vehicle
                 head + [3.5, 0.5],                    # fractional cell index
                 head + [3.0, 1.5],                    # level above 1
                 head + [3.0],                         # odd cell part
                 head + [2000.0, 0.5],                 # cell outside the map
                 head + [3.0, math.nan],
                 [1.0, 1.0, 21.0] + [0.0] * 44,        # wrong plan length
                 head[:-1] + [math.inf] + [3.0, 0.5],
                 head[:10],
                 head + [1.0] * 5000):
        with pytest.raises(codec.MessageError):
            codec.decode_coop_update(Float64MultiArray(data=data), 4, 22, 1024)


def test_rows_assignment_exits_status():
    msg = codec.encode_cost_row(1, 20, np.array([-12.5, 40.25, 2.0]), np.array([1.0, 2.0, 3.0]))
    assert msg.layout.data_offset == 4 and [d.size for d in msg.layout.dim] == [3]
    v, r, pos, row = codec.decode_cost_row(msg, 4, 3)
    assert (v, r, pos.tolist(), row.tolist()) == (1, 20, [-12.5, 40.25], [1.0, 2.0, 3.0])
    with pytest.raises(codec.MessageError, match="expected 7"):              # a row of 2 exits
        codec.decode_cost_row(codec.encode_cost_row(1, 0, np.zeros(2), np.array([1.0, 2.0])), 4, 3)
    with pytest.raises(codec.MessageError, match="position holds a non-finite"):
        codec.decode_cost_row(codec.encode_cost_row(1, 0, np.array([math.nan, 0.0]), np.ones(3)), 4, 3)
    with pytest.raises(codec.MessageError, match="cost row vehicle"):
        codec.decode_cost_row(codec.encode_cost_row(4, 0, np.zeros(2), np.ones(3)), 4, 3)
    rnd, ex = codec.decode_assignment(codec.encode_assignment(30, np.array([2, -1, 0])), 3, 3)
    assert rnd == 30 and ex.tolist() == [2, -1, 0]
    with pytest.raises(codec.MessageError):
        codec.decode_assignment(Int32MultiArray(data=[0, 5, 0, 1]), 3, 3)
    msg = codec.encode_exits(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([1, 2]))
    with pytest.raises(codec.MessageError, match="2 exits, expected 3"):    # another mission's exits
        codec.decode_exits(msg, 3)
    exits, caps = codec.decode_exits(msg, 2)
    assert exits.tolist() == [[1.0, 2.0], [3.0, 4.0]] and caps.tolist() == [1, 2]
    with pytest.raises(codec.MessageError):
        codec.decode_exits(Float64MultiArray(data=[1.0, 2.0, 0.0]), 1)
    assert codec.decode_status(codec.encode_status(7, codec.RUNNING, [2, 0]), 4) == (7, codec.RUNNING, [0, 2])
    for data in ([7, 9], [7, 0, 4], [7, 0, 1, 1], [-1, 0]):
        with pytest.raises(codec.MessageError):
            codec.decode_status(Int32MultiArray(data=data), 4)


def test_map_encoding():
    G = np.array([[0.0, 0.5], [1.0, 0.25]])
    msg = codec.encode_map(G, 2.5, codec.tick_to_stamp(3, 1.0))
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (2, 2, 2.5)
    assert list(msg.data) == [0, 50, 100, 25]


def test_initial_states_round_trip_and_validation():
    states = np.arange(15.0).reshape(3, 5) / 7.0
    msg = codec.encode_states(states)
    assert [d.label for d in msg.layout.dim] == ["vehicles", "x_y_v_psi_omega"]
    assert np.array_equal(codec.decode_states(msg, 3), states)
    with pytest.raises(codec.MessageError, match="expected 5 x 4"):
        codec.decode_states(msg, 4)
    with pytest.raises(codec.MessageError):
        codec.decode_states(Float64MultiArray(data=[math.nan] * 15), 3)


def test_departures_round_trip_and_validation():
    msg = codec.encode_departure(codec.AGENT, 2, 137)
    assert list(msg.data) == [0, 2, 137]
    assert codec.decode_departure(msg, 3) == (codec.AGENT, 2, 137, None)
    assert codec.decode_departure(codec.encode_departure(codec.SIMULATOR, 0, 0), 3) == (codec.SIMULATOR, 0, 0, None)
    assert codec.departed_node(codec.AGENT, 2) == "uav_agent_2"
    assert codec.departed_node(codec.ALLOCATOR, 0) == "exit_allocator"
    for bad in ([0, 3, 0], [1, 1, 0], [5, 0, 0], [0, 0], [0, 0, 0, 0], [0, -1, 0], [0, 0, 999], [0, 0, 0, 1, 2, 3],
                [5, 0, 0, 1, 2]):
        with pytest.raises(codec.MessageError):
            codec.decode_departure(Int32MultiArray(data=bad), 3)


def test_a_departure_carries_its_mission_s_id_as_two_int32_by_hand():
    # 0x01234567 = 19088743; 0x89abcdef = 2309737967, above 2**31 - 1: as int32, 2309737967 - 2**32
    assert codec.mission_words("0123456789abcdef") == (19088743, -1985229329)
    msg = codec.encode_departure(codec.SIMULATOR, 0, 6, "0123456789abcdef")
    assert list(msg.data) == [1, 0, 6, 19088743, -1985229329] and msg.layout.dim[0].size == 5
    assert codec.decode_departure(msg, 3) == (codec.SIMULATOR, 0, 6, "0123456789abcdef")
    for mission in ("ffffffff00000000", "00000000ffffffff", "8000000000000001"):
        assert codec.decode_departure(codec.encode_departure(codec.AGENT, 1, 4, mission), 3)[3] == mission
    assert list(codec.encode_departure(codec.AGENT, 1, 4, "ffffffff00000000").data)[3:] == [-1, 0]
    for bad in ("0123456789ABCDEF", "0123", "0123456789abcdef0", "g123456789abcdef"):
        with pytest.raises(ValueError, match="16 lowercase hex digits"):
            codec.mission_words(bad)



def test_simulator_identity_round_trip_and_validation():
    msg = codec.encode_simulator("0123456789abcdef", "ground station#2", 4321, "2026-12-22T12:30:00Z")
    # readable as ros2 topic echo shows it; a character a hostname cannot hold is replaced
    assert msg.data == "fleet_sim id=0123456789abcdef host=ground_station_2 pid=4321 started=2026-12-22T12:30:00Z"
    assert codec.decode_simulator(msg) == {"id": "0123456789abcdef", "host": "ground_station_2", "pid": "4321",
                                           "started": "2026-12-22T12:30:00Z"}
    for bad in ("", "fleet_sim", msg.data.replace("0123456789abcdef", "0123"),
                msg.data.replace("0123456789abcdef", "0123456789ABCDEF"), msg.data + " extra",
                msg.data.replace("fleet_sim", "fleet_simulator"), msg.data.replace("4321", "-1"), "x" * 1000):
        with pytest.raises(codec.MessageError):
            codec.decode_simulator(String(data=bad))


# --- the per-tick topics as serialized bytes (uav_msgs_py.cdr; test_cdr holds them to rclpy's) ---
_STATE = np.array([12.5, 40.0, 0.65, -2.5, 0.2])
_XY = np.column_stack([np.arange(22.0) + 0.125, np.arange(22.0) * 2.0])
_CASES = ((codec.encode_odom, codec.encode_odom_cdr, codec.decode_odom, (3, 17, _STATE, 1.0), (3, 1.0)),
          (codec.encode_cmd, codec.encode_cmd_cdr, codec.decode_cmd, (1, 4, np.array([0.05, -0.1]), 1.0), (1, 1.0)),
          (codec.encode_status, codec.encode_status_cdr, codec.decode_status, (7, codec.ENDED, [2, 0]), (4,)),
          (codec.encode_coop_update, codec.encode_coop_update_cdr, codec.decode_coop_update,
           (2, 50, _XY, np.array([3, 1000]), np.array([0.1234567890123, 1.0])), (4, 22, 1024)))


def test_the_bytes_of_a_per_tick_message_decode_as_the_message_does():
    for encode, encode_cdr, decode, args, dec_args in _CASES:
        want = decode(encode(*args), *dec_args)
        got = decode(encode_cdr(*args), *dec_args)
        assert len(got) == len(want)
        for a, b in zip(got, want):
            assert np.array_equal(a, b) and type(a) is type(b)


def test_big_endian_bytes_decode_as_the_little_endian_ones():
    """Another platform's participant may send big-endian CDR: the same values come out."""
    from uav_msgs_py import cdr
    st = _STATE
    odom = cdr.write_odometry(17, 0, "map", "uav_3/base_link", (st[0], st[1]), yaw_quaternion(st[3]),
                              st[2], st[4], order=">")
    assert odom[:2] == b"\x00\x00"
    want = codec.decode_odom(codec.encode_odom_cdr(3, 17, st, 1.0), 3, 1.0)
    got = codec.decode_odom(odom, 3, 1.0)
    assert got[0] == want[0] and np.array_equal(got[1], want[1])
    status = cdr.write_multiarray([("live", 2, 2)], 2, np.array([7, 0, 2, 0], dtype=np.int32), order=">")
    assert codec.decode_status(status, 4) == (7, codec.RUNNING, [0, 2])


def test_malformed_bytes_raise_message_error_and_other_representations_say_so():
    """Truncated, inconsistent or random payloads raise MessageError (the node logs and drops
    them), never anything else; a payload in another representation raises OtherRepresentation
    (fleet_node.decode_payload has rclpy read it)."""
    rng = np.random.default_rng(0)
    for encode, encode_cdr, decode, args, dec_args in _CASES:
        raw = encode_cdr(*args)
        bad = [raw[:cut] for cut in range(0, len(raw) - 1, 3)]                      # truncated
        bad += [raw[:4] + b"\xff\xff\xff\x7f" + raw[8:]]                            # a huge first count
        bad += [raw[:4] + bytes(rng.integers(0, 256, size=len(raw) - 4, dtype=np.uint8)) for _ in range(30)]
        refused = 0
        for payload in bad:
            try:
                decode(payload, *dec_args)
            except codec.MessageError:
                refused += 1
        assert refused >= len(bad) - 3            # random bytes may, rarely, spell a valid message
        with pytest.raises(codec.OtherRepresentation):
            decode(b"\x00\x07\x00\x00" + raw[4:], *dec_args)      # XCDR2
        with pytest.raises(codec.OtherRepresentation):
            decode(b"", *dec_args)
    odom = codec.encode_odom_cdr(3, 17, _STATE, 1.0)
    with pytest.raises(codec.MessageError, match="NUL"):
        codec.decode_odom(odom[:19] + b"X" + odom[20:], 3, 1.0)          # frame_id "map" loses its NUL
    with pytest.raises(codec.MessageError, match="child frame"):
        codec.decode_odom(odom, 2, 1.0)
    with pytest.raises(codec.MessageError, match="non-finite"):
        codec.decode_odom(codec.encode_odom_cdr(3, 17, np.array([math.nan, 0, 0, 0, 0]), 1.0), 3, 1.0)
