"""Messages read and written in place (raw CDR bytes), as the nodes do at scale: the same
values and bytes as rclpy's own (de)serialization, errors included."""

from __future__ import annotations

import pytest

from sim_node import messages


def test_poses_read_in_place_equal_the_deserialized_ones():
    from rclpy.serialization import serialize_message

    from sim_node import ros_io

    for tick, x, y in [(0, 0.0, 0.0), (1234, 0.25, -0.75), (10**7, -1.0, 1e-9)]:
        data = serialize_message(messages.make_pose(tick, x, y))
        assert messages.read_pose_cdr(data) == (tick, x, y) == ros_io.read_raw_pose(data)
    # Another frame is not read in place; the deserialized message then fails read_pose's check.
    other = messages.make_pose(3, 0.1, 0.2)
    other.header.frame_id = "map"
    data = serialize_message(other)
    assert messages.read_pose_cdr(data) is None
    with pytest.raises(messages.MessageError, match="frame_id is 'map'"):
        ros_io.read_raw_pose(data)
    for junk in (b"", b"\x00\x01\x00\x00garbage", b"\x07" * 90):
        with pytest.raises(messages.MessageError):
            ros_io.read_raw_pose(junk)


def test_poses_serialized_in_place_and_commands_read_in_place_equal_rclpys():
    """The simulator's poses and the robots' commands are serialized without the message
    (messages.pose_cdr, command_cdr), the simulator's commands read without it
    (read_command_cdr): the same bytes as serialize_message (all
    but the CDR padding, which it leaves uninitialized) and the same values as read_command,
    errors included."""
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from sim_node import ros_io

    for tick, x, y in [(0, 0.0, 0.0), (1234, 0.25, -0.75), (10**7, -1.0, 1e-9), (3, 2.5, -3.0)]:
        mine, rclpys = messages.pose_cdr(tick, x, y), serialize_message(messages.make_pose(tick, x, y))
        assert len(mine) == len(rclpys) == 84 and mine[:22] == rclpys[:22] and mine[28:] == rclpys[28:]
        assert deserialize_message(mine, PoseStamped) == messages.make_pose(tick, x, y)
        data = serialize_message(messages.make_command(tick, x, y))
        mine = messages.command_cdr(tick, x, y)
        assert len(mine) == len(data) == 76 and mine[:22] == data[:22] and mine[28:] == data[28:]
        assert deserialize_message(mine, TwistStamped) == messages.make_command(tick, x, y)
        assert messages.read_command_cdr(data) == messages.read_command(messages.make_command(tick, x, y))
        assert ros_io.read_raw_command(data) == (tick, max(-1.0, min(1.0, x)), max(-1.0, min(1.0, y)))
    other = messages.make_command(5, 0.5, 0.5)
    other.header.frame_id = "a_much_longer_frame_name"  # read_command does not check the frame: read in place
    assert messages.read_command_cdr(serialize_message(other)) == (5, 0.5, 0.5)
    bad = messages.make_command(5, 0.5, 0.5)
    bad.twist.linear.x = float("nan")
    assert messages.read_command_cdr(serialize_message(bad)) is None
    with pytest.raises(messages.MessageError, match="non-finite command"):
        ros_io.read_raw_command(serialize_message(bad))
    bad = messages.make_command(5, 0.5, 0.5)
    bad.header.stamp.nanosec = 1  # not a tick
    with pytest.raises(messages.MessageError, match="is not a tick"):
        ros_io.read_raw_command(serialize_message(bad))
    for junk in (b"", b"\x00\x01\x00\x00garbage", b"\x07" * 90):
        with pytest.raises(messages.MessageError):
            ros_io.read_raw_command(junk)
