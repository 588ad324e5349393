"""An episode's MCAP file reads back with its ROS 2 schemas: joint states, command, stiffness, safety events."""

from dataclasses import dataclass

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.recording import McapRecorder


@dataclass
class _Msg:
    schema: str
    ros_msg: object


def test_episode_reads_back_with_ros2_schemas(tmp_path):
    recorder = McapRecorder(tmp_path, "gw0", ("x", "y"))
    recorder.start(RolloutRequest("insertion2d", 0.5, {}, "seed 0/it 1"))
    for i in range(3):
        recorder.telemetry({"t": 0.01 * i, "q": [0.1 * i, 0.2], "dq": [1.0, -1.0], "tau_commanded": [3.0, 4.0],
                            "tau_safe": [2.5, 4.0], "stiffness_norm": 900.0 + i, "safety_mode": "normal"})
    event = {"t": 0.02, "tick": 20, "kind": "torque_limit", "values": {"joint": 0, "tau": 3.0}}
    recorder.finish(RolloutReply("seed 0/it 1", return_=-4.5, success=True, safety_events=[event]))
    recorder.telemetry({"t": 0.03, "q": [0.3, 0.2], "dq": [0.0, 0.0], "tau_commanded": [0.0, 0.0],  # the tail
                        "tau_safe": [0.0, 0.0], "stiffness_norm": 0.0, "safety_mode": "zero_torque", "state": "estopped"})
    recorder.telemetry({"t": 0.04, "q": [0.3, 0.2], "dq": [0.0, 0.0], "tau_commanded": [0.0, 0.0],  # closes it
                        "tau_safe": [0.0, 0.0], "stiffness_norm": 0.0, "safety_mode": "normal", "state": "ready"})
    (path,) = recorder.files
    assert path.name == "gw0_0000_seed_0_it_1.mcap"
    by_topic: dict[str, list] = {}
    with path.open("rb") as stream:
        for schema, channel, _message, decoded in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(_Msg(schema.name, decoded))
    joints = by_topic["/civic/gw0/joint_states"]
    assert joints[0].schema == "sensor_msgs/msg/JointState"
    assert [m.ros_msg.position[0] for m in joints] == [0.0, 0.1, 0.2, 0.3]
    assert joints[2].ros_msg.header.stamp.nanosec == 20_000_000 and list(joints[2].ros_msg.effort) == [2.5, 4.0]
    assert list(by_topic["/civic/gw0/commanded_effort"][0].ros_msg.effort) == [3.0, 4.0]
    assert [m.ros_msg.data for m in by_topic["/civic/gw0/stiffness_norm"]] == [900.0, 901.0, 902.0, 0.0]
    assert by_topic["/civic/gw0/safety_mode"][-1].ros_msg.data == "zero_torque"
    (diag,) = by_topic["/diagnostics"]
    status = diag.ros_msg.status[0]
    assert status.name == "civic/gw0/safety/torque_limit" and status.level == 1
    assert {kv.key for kv in status.values} == {"joint", "tau"}
    (episode,) = by_topic["/civic/gw0/episode"]
    assert RolloutReply.from_json(episode.ros_msg.data).return_ == -4.5
