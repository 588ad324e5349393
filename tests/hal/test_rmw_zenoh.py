"""rmw_zenoh's wire format: key expressions, type hashes, the attachment and CDR through rosbags, checked
against the values rmw_zenoh's design document and the ROS message definitions give."""

import numpy as np
import pytest

from hal.rmw_zenoh import EFFORT_COMMAND, JOINT_STATE, Attachment, Codec, check_topic, mangle_type, topic_key, type_hash

# rmw_zenoh docs/design.md: "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c74..."
DESIGN_STRING_KEY = ("0/chatter/std_msgs::msg::dds_::String_/"
                     "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


def test_key_expression_of_the_design_documents_example():
    assert topic_key(0, "/chatter", "std_msgs/msg/String") == DESIGN_STRING_KEY
    assert topic_key(0, "chatter", "std_msgs/msg/String") == DESIGN_STRING_KEY


def test_joint_state_and_command_keys():
    assert topic_key(3, "/joint_states", JOINT_STATE).startswith(
        "3/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9")
    assert topic_key(0, "/panda/effort_controller/commands", EFFORT_COMMAND).startswith(
        "0/panda/effort_controller/commands/std_msgs::msg::dds_::Float64MultiArray_/RIHS01_1025ddc6b9552d19")


def test_humble_keys_carry_rmw_zenohs_placeholder():
    assert topic_key(0, "/joint_states", JOINT_STATE, "humble") == (
        "0/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported")


def test_type_hashes_differ_across_types_and_are_rihs01():
    hashes = {type_hash(t) for t in (JOINT_STATE, EFFORT_COMMAND, "std_msgs/msg/String")}
    assert len(hashes) == 3 and all(h.startswith("RIHS01_") and len(h) == 7 + 64 for h in hashes)


@pytest.mark.parametrize("bad", ["", "/", "/joint states", "/a//b", "/1abc", 7])
def test_bad_topic_names_the_field(bad):
    with pytest.raises(ValueError, match="commands: expected a ROS topic name"):
        check_topic(bad, "commands")


def test_bad_message_type():
    with pytest.raises(ValueError, match="message type: expected 'package/msg/Name'"):
        mangle_type("JointState")


def test_attachment_layout_is_seq_stamp_then_length_prefixed_gid():
    gid = bytes(range(16))
    raw = Attachment(5, 1234567890123, gid).encode()
    assert len(raw) == 33
    assert raw[:8] == (5).to_bytes(8, "little", signed=True)
    assert raw[8:16] == (1234567890123).to_bytes(8, "little", signed=True)
    assert raw[16] == 16 and raw[17:] == gid
    assert Attachment.decode(raw) == Attachment(5, 1234567890123, gid)


@pytest.mark.parametrize("raw", [None, b"", b"\x01\x02\x03", (1).to_bytes(8, "little") * 2 + b"\x04abcd"])
def test_bad_attachment_is_a_clear_error(raw):
    with pytest.raises(ValueError, match="attachment: expected"):
        Attachment.decode(raw)


def test_joint_state_cdr_round_trip():
    codec = Codec()
    names = tuple(f"panda_joint{i}" for i in range(1, 8))
    q, dq, tau = np.linspace(-1, 1, 7), np.arange(7.0), -np.arange(7.0)
    raw = codec.encode_joint_state(3_000_000_007, names, q, dq, tau)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    msg = codec.decode_joint_state(raw)
    assert msg.stamp_ns == 3_000_000_007 and msg.names == names
    assert np.array_equal(msg.position, q) and np.array_equal(msg.velocity, dq) and np.array_equal(msg.effort, tau)


def test_effort_command_cdr_round_trip_and_bad_bytes():
    codec = Codec()
    values = np.array([0.5, -87.0, 1e-9, 12.0])
    assert np.array_equal(codec.decode_effort(codec.encode_effort(values)), values)
    with pytest.raises(ValueError, match="std_msgs/msg/Float64MultiArray: expected CDR"):
        codec.decode_effort(b"\x00\x01\x00")
    with pytest.raises(ValueError, match="sensor_msgs/msg/JointState: expected CDR"):
        codec.decode_joint_state(b"garbage!")
