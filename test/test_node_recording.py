"""
The node's recording end to end: a real planner process writing a real bag.

What the planner received and published over DDS is compared with what two independent
readers (``mcap`` with ``mcap-ros2-support``'s decoder, and ``rosbags``) find in the bag,
after a clean shutdown and after a ``kill -9``; ``replay --replan`` re-solves the recording.
"""

import os
import shutil
import signal
import subprocess
import sys

from cable_balance_planner.ros import bag_reader
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader, NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from planner_client import check_installed_copy, goal_pose, NodeProcess, plan_request
from planner_client import PlannerClient, rclpy_context
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
import yaml

NS = '/cable_balance_planner'
PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
PATH2 = ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0)
REPLAY = os.path.join(os.path.dirname(sys.executable), 'cable-balance-replay')
DOCTOR = shutil.which('pymcap-cli', path=os.path.dirname(sys.executable)) or \
    shutil.which('pymcap-cli')


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


def run_planner(context, record_dir, requests):
    """Start a recording planner, send `requests`, return (process, client, replies)."""
    node = NodeProcess('-p', 'record:=true', '-p', f'record_dir:={record_dir}',
                       '-p', 'sample_rate:=50.0')
    client = PlannerClient(context, name='cbp_recording_client')
    assert client.wait_ready(), node.output()
    replies = [client.send(topic, msg) for topic, msg in requests]
    assert [r.level for r in replies] == ['OK'] * len(requests), \
        [r.status.message for r in replies]
    return node, client, replies


def bag_dir(record_dir):
    (name,) = os.listdir(record_dir)
    return os.path.join(record_dir, name)


def mcap_messages(path, seeking):
    """
    Decode every message of the bag's MCAP file with mcap + mcap_ros2: topic -> list.

    A file cut by a crash has no summary and no footer: the non-seeking reader gives every
    message before the cut (in file order), then reports the end of the data as EndOfFile.
    """
    out = {}
    with open(path, 'rb') as stream:
        reader = (make_reader(stream, decoder_factories=[DecoderFactory()]) if seeking else
                  NonSeekingReader(stream, decoder_factories=[DecoderFactory()]))
        try:
            for _, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=seeking):
                out.setdefault(channel.topic, []).append((message.log_time, decoded))
        except EndOfFile:
            assert not seeking, 'a finalized bag must read to its footer'
    return out


def check_plans(messages, client, replies):
    """Check that the bag holds both requests and what the client received, equal in content."""
    assert len(messages[f'{NS}/plan_request']) == 1
    assert len(messages[f'{NS}/goal_pose']) == 1
    statuses = [d.status[0] for _, d in messages[f'{NS}/plan_status']]
    assert [s.message for s in statuses] == [r.status.message for r in replies]
    pulley = [d for _, d in messages[f'{NS}/pulley_trajectory']]
    assert len(pulley) == 2
    for recorded, reply in zip(pulley, replies):
        sent = reply.outputs['pulley_trajectory']
        assert list(recorded.joint_names) == list(sent.joint_names)
        np.testing.assert_array_equal([p.effort for p in recorded.points],
                                      [p.effort for p in sent.points])
    masses = [list(d.data) for _, d in messages[f'{NS}/counterweights']]
    assert masses == [list(r.outputs['counterweights'].data) for r in replies]
    request = messages[f'{NS}/plan_request'][0][1]
    assert [p.transforms[0].translation.z for p in request.points] == [1.1, 0.3]


def requests():
    return [('plan_request', plan_request(*PATH1)), ('goal_pose', goal_pose(PATH2[1]))]


def test_kill_9_after_two_plans_loses_neither(context, tmp_path):
    node, client, replies = run_planner(context, tmp_path, requests())
    node.process.send_signal(signal.SIGKILL)
    node.process.wait(timeout=30)
    client.destroy()
    bag = bag_dir(tmp_path)
    (mcap_file,) = [f for f in os.listdir(bag) if f.endswith('.mcap')]
    check_plans(mcap_messages(os.path.join(bag, mcap_file), seeking=False), client, replies)
    # metadata.yaml is rewritten after the statuses are published, so it may lag the MCAP
    # file by the last plan; rebuilt from the file alone it counts both
    with open(os.path.join(bag, 'metadata.yaml')) as stream:
        info = yaml.safe_load(stream)['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts[f'{NS}/plan_status'] in (1, 2)
    info = bag_reader.rebuild_metadata(bag)
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts[f'{NS}/plan_status'] == 2 and counts[f'{NS}/pulley_trajectory'] == 2
    # the replay tool re-plans the crashed recording and agrees with it
    proc = subprocess.run([REPLAY, '--replan', bag], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # repaired, the bag keeps the parameters the node ran with, and its container is clean
    bag_reader.repair_bag(bag)
    with open(os.path.join(bag, mcap_file), 'rb') as stream:
        names = [m.name for m in make_reader(stream).iter_metadata()]
    assert names == ['cable_balance_planner.parameters', 'rosbag2']
    if DOCTOR:
        proc = subprocess.run([DOCTOR, 'doctor', os.path.join(bag, mcap_file)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stdout + proc.stderr


def test_clean_shutdown_finalizes_a_bag_both_readers_open(context, tmp_path):
    node, client, replies = run_planner(context, tmp_path, requests())
    assert node.stop(signal.SIGTERM) == 0, node.output()
    client.destroy()
    bag = bag_dir(tmp_path)
    (mcap_file,) = [f for f in os.listdir(bag) if f.endswith('.mcap')]
    check_plans(mcap_messages(os.path.join(bag, mcap_file), seeking=True), client, replies)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert topics[f'{NS}/pulley_trajectory'].msgtype == \
            'trajectory_msgs/msg/JointTrajectory'
        decoded = {}
        for connection, _, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            decoded.setdefault(connection.topic, []).append(msg)
    assert len(decoded[f'{NS}/plan_status']) == 2
    np.testing.assert_array_equal(
        [list(m.data) for m in decoded[f'{NS}/counterweights']],
        [list(r.outputs['counterweights'].data) for r in replies])
    latched = topics[f'{NS}/pulley_trajectory'].ext.offered_qos_profiles[0]
    assert latched.durability.name == 'TRANSIENT_LOCAL'
