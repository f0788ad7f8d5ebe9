"""
The node's recording hook, with a fake recorder in place of recorder.BagRecorder.

The node runs in this process (in a namespace of its own, no executor: the subscription
callback is called directly), so that the fake sees every call.
"""

import os
import time

from cable_balance_planner.ros.node import INPUTS, OUTPUTS, PlannerNode
from cable_balance_planner.ros.recording import RecordingHook
from diagnostic_msgs.msg import DiagnosticArray
from planner_client import goal_pose, plan_request, rclpy_context
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
NAMESPACE = '/hook_test'
NODE = f'{NAMESPACE}/cable_balance_planner'


class FakeRecorder:
    """Test double with the interface of recorder.BagRecorder; keeps every call."""

    def __init__(self, record_dir, node_name='cable_balance_planner'):
        self.bag_path = os.path.join(record_dir, 'fake_bag')
        self.node_name = node_name
        self.topics, self.writes, self.metadata, self.closed = {}, [], [], False
        self.syncs = 0
        self.synced = 0             # len(writes) at the last sync
        self.failing = ()           # topic names whose write() raises OSError
        self.close_error = None

    def add_topic(self, topic, msg_type, qos_profile):
        self.topics[topic] = msg_type

    def write(self, topic, msg, time_ns):
        assert topic in self.topics
        if isinstance(msg, bytes):          # published messages come serialized
            msg = deserialize_message(msg, self.topics[topic])
        assert isinstance(msg, self.topics[topic])
        if topic in self.failing:
            raise OSError(28, 'No space left on device')
        self.writes.append((topic, msg, time_ns))

    def add_metadata(self, name, data):
        self.metadata.append((name, dict(data), len(self.writes)))

    def sync(self):
        self.syncs += 1
        self.synced = len(self.writes)

    def write_metadata(self):
        pass

    def close(self):
        self.closed = True
        if self.close_error:
            raise OSError(5, self.close_error)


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


def published_statuses(node, fake):
    """Make the node's plan_status publisher note (status, writes synced) at each publish."""
    sent = []
    publish = node._pubs['plan_status'].publish

    def spy(msg):
        sent.append((deserialize_message(msg, DiagnosticArray).status[0], fake.synced))
        publish(msg)
    node._pubs['plan_status'].publish = spy
    return sent


def test_every_request_and_output_is_recorded(context, tmp_path):
    made = []
    node = make_node(context, lambda *args: made.append(FakeRecorder(*args)) or made[-1],
                     tmp_path)
    try:
        (fake,) = made
        sent = published_statuses(node, fake)
        assert fake.node_name == 'cable_balance_planner'
        assert fake.bag_path.startswith(str(tmp_path))
        assert set(fake.topics) == {f'{NODE}/{name}' for name in [*INPUTS, *OUTPUTS]}
        # the parameters the node runs with, first thing in the bag, synced at once
        wait(lambda: fake.syncs == 1)
        ((name, data, at),) = fake.metadata
        assert (name, list(data), at) == ('cable_balance_planner.parameters', ['yaml'], 0)
        request = plan_request(START, GOAL, TF)
        node._on_request('plan_request', request)       # what the subscription calls
        wait(lambda: len(sent) == 1)
        topics = [topic.rsplit('/', 1)[1] for topic, _, _ in fake.writes]
        assert topics == ['plan_request', *OUTPUTS]      # the request, then the outputs
        assert fake.writes[0][1] is request              # as received
        times = [t for _, _, t in fake.writes]
        assert times == sorted(times) and times[0] > 0
        # published only once the status and everything before it were synced
        (status, synced), = sent
        assert synced == len(fake.writes) and statuses(fake) == [status]
        assert status.level == b'\x00'
        assert {kv.key: kv.value for kv in status.values}['recording'] == fake.bag_path
        # a failing write is logged and reported in that plan's status; planning goes on
        fake.failing = (f'{NODE}/plan_request', f'{NODE}/pulley_trajectory')
        node._on_request('plan_request', plan_request(GOAL, START, TF))
        wait(lambda: len(sent) == 2)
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
        wait(lambda: len(sent) == 3)
        assert 'recording failed' not in statuses(fake)[-1].message
        # a parameter change is recorded as a new parameters record
        node.set_parameters([Parameter('sample_rate', value=50.0)])
        wait(lambda: len(fake.metadata) == 2)
        text = fake.metadata[-1][1]['yaml']
        assert '    sample_rate: 50.0\n' in text
    finally:
        assert node.shutdown()
        node.destroy_node()
    assert fake.closed


def test_burst_is_group_committed_and_published_in_order(context, tmp_path):
    """A burst of refused requests: every status after its sync, in request order."""
    made = []
    node = make_node(context, lambda *args: made.append(FakeRecorder(*args)) or made[-1],
                     tmp_path)
    try:
        (fake,) = made
        sent = published_statuses(node, fake)
        for _ in range(50):
            node._on_request('plan_request', plan_request(START, GOAL, -1.0))
        wait(lambda: len(sent) == 50)
        ids = [int({kv.key: kv.value for kv in s.values}['request_id']) for s, _ in sent]
        assert ids == list(range(1, 51))
        recorded = [w[1].status[0] for w in fake.writes if w[0].endswith('/plan_status')]
        for status, synced in sent:
            assert 'must be > 0 s' in status.message
            # its own record is among the synced writes
            assert status in recorded[:synced]
        assert len(fake.writes) == 100
        assert fake.syncs < 1 + 2 * 50            # grouped: fewer syncs than statuses
    finally:
        assert node.shutdown()
        node.destroy_node()


def test_failed_close_is_reported(context, tmp_path):
    made = []
    node = make_node(context, lambda *args: made.append(FakeRecorder(*args)) or made[-1],
                     tmp_path)
    made[0].close_error = 'Input/output error'
    try:
        assert not node.shutdown()
    finally:
        node.destroy_node()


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
        assert node.shutdown()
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
