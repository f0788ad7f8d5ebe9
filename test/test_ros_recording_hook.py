"""
The node's recording hook, with a fake recorder in place of recorder.BagRecorder.

The node runs in this process (in a namespace of its own, no executor: the subscription
callback is called directly), so that the fake sees every call.
"""

import os
import time

from cable_balance_planner.ros.node import INPUTS, OUTPUTS, PlannerNode, RecordingHook
from planner_client import goal_pose, plan_request, rclpy_context
import pytest

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
NAMESPACE = '/hook_test'
NODE = f'{NAMESPACE}/cable_balance_planner'


class FakeRecorder:
    """Test double with the interface of recorder.BagRecorder; keeps every call."""

    def __init__(self, record_dir, node_name='cable_balance_planner'):
        self.bag_path = os.path.join(record_dir, 'fake_bag')
        self.node_name = node_name
        self.topics, self.writes, self.flushes, self.closed = {}, [], 0, False
        self.failing = ()           # topic names whose write() raises OSError

    def add_topic(self, topic, msg_type, qos_profile):
        self.topics[topic] = msg_type

    def write(self, topic, msg, time_ns):
        assert topic in self.topics and isinstance(msg, self.topics[topic])
        if topic in self.failing:
            raise OSError(28, 'No space left on device')
        self.writes.append((topic, msg, time_ns))

    def flush(self):
        self.flushes += 1

    def close(self):
        self.closed = True


@pytest.fixture
def context():
    with rclpy_context() as ctx:
        yield ctx


def make_node(context, factory, tmp_path):
    return PlannerNode(recorder_factory=factory, context=context, namespace=NAMESPACE,
                       cli_args=['--ros-args', '-p', 'record:=true', '-p',
                                 f'record_dir:={tmp_path}'])


def wait(predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, 'timed out'
        time.sleep(0.01)


def statuses(fake):
    return [msg.status[0] for topic, msg, _ in fake.writes if topic.endswith('/plan_status')]


def test_every_request_and_output_is_recorded(context, tmp_path):
    made = []
    node = make_node(context, lambda *args: made.append(FakeRecorder(*args)) or made[-1],
                     tmp_path)
    try:
        (fake,) = made
        assert fake.node_name == 'cable_balance_planner'
        assert fake.bag_path.startswith(str(tmp_path))
        assert set(fake.topics) == {f'{NODE}/{name}' for name in [*INPUTS, *OUTPUTS]}
        request = plan_request(START, GOAL, TF)
        node._on_request('plan_request', request)       # what the subscription calls
        # two flushes a plan: the outputs before the status is built, then the status
        wait(lambda: fake.flushes == 2)
        topics = [topic.rsplit('/', 1)[1] for topic, _, _ in fake.writes]
        assert topics == ['plan_request', *OUTPUTS]      # the request, then the outputs
        assert fake.writes[0][1] is request              # as received
        times = [t for _, _, t in fake.writes]
        assert times == sorted(times) and times[0] > 0
        (status,) = statuses(fake)
        assert status.level == b'\x00'
        assert {kv.key: kv.value for kv in status.values}['recording'] == fake.bag_path
        # a failing write is logged and reported in that plan's status; planning goes on
        fake.failing = (f'{NODE}/plan_request', f'{NODE}/pulley_trajectory')
        node._on_request('plan_request', plan_request(GOAL, START, TF))
        wait(lambda: fake.flushes == 4)
        status = statuses(fake)[-1]
        assert status.level == b'\x00', status.message
        assert 'recording failed: recording write failed: [Errno 28] No space left' in \
            status.message
        assert '(and 1 more)' in status.message
        assert {kv.key: kv.value for kv in status.values}['recording'] == 'failed'
        assert [t.rsplit('/', 1)[1] for t, _, _ in fake.writes[len(OUTPUTS) + 1:]] == \
            [name for name in OUTPUTS if name != 'pulley_trajectory']
        # recovered: the next status is clean
        fake.failing = ()
        node._on_request('goal_pose', goal_pose(GOAL))
        wait(lambda: fake.flushes == 6)
        assert 'recording failed' not in statuses(fake)[-1].message
    finally:
        node.shutdown()
        node.destroy_node()
    assert fake.closed


def test_recorder_that_cannot_open_leaves_planning_on(context, tmp_path):
    def broken(record_dir, node_name):
        raise OSError(13, f'Permission denied: {record_dir}')

    node = make_node(context, broken, tmp_path)
    try:
        assert node._recording.recorder is None
        sent = []
        node._pubs['plan_status'].publish = sent.append
        node._on_request('plan_request', plan_request(START, GOAL, TF))
        wait(lambda: sent)
        status = sent[0].status[0]
        assert status.level == b'\x00', status.message
        assert 'recording' not in {kv.key for kv in status.values}
    finally:
        node.shutdown()
        node.destroy_node()


def test_hook_guards_every_call():
    class Logger:
        def __init__(self):
            self.errors = []

        def error(self, text, **kwargs):
            self.errors.append(text)

    class Failing:
        def flush(self):
            raise OSError('disk gone')

        def close(self):
            pass

    logger = Logger()
    hook = RecordingHook(Failing(), logger)
    assert not hook.call('flush')
    assert hook.call('close')
    assert hook.take_errors() == ['recording flush failed: disk gone']
    assert hook.take_errors() == []
    assert logger.errors == ['recording flush failed: disk gone']
    off = RecordingHook(None, logger)
    assert off.call('write', '/x', object(), 0)
