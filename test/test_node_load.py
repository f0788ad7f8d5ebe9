"""
The planner node under load and at its limits, across DDS (the installed console script).

A burst of requests published at once, long sequences, requests beyond the limits, a
SIGTERM during a long solve; the recordings they leave are read back with ``mcap`` and
checked with ``pymcap-cli doctor``. Every process inherits conftest.py's
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and random ROS_DOMAIN_ID.
"""

import os
import shutil
import signal
import subprocess
import sys

from cable_balance_planner.core.model.robot import RobotParameters
from cable_balance_planner.core.planning.config import load_config
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from planner_client import check_installed_copy, NodeProcess, plan_request, PlannerClient
from planner_client import rclpy_context
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0     # paper Path 1
BURST = 200
# what a client that wants every answer of a burst uses (see doc/node.md)
DEEP_REQUEST_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
DEEP_STATUS_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
DOCTOR = os.path.join(os.path.dirname(sys.executable), 'pymcap-cli')
DOCTOR = DOCTOR if os.path.exists(DOCTOR) else shutil.which('pymcap-cli')


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


class Listener:
    """A client of one namespaced planner with a deep request writer and status reader."""

    def __init__(self, context, namespace):
        self.client = PlannerClient(context, node=f'{namespace}/cable_balance_planner',
                                    name='cbp_load_client')
        node = self.client.node
        self.statuses = {}
        self.pub = node.create_publisher(MultiDOFJointTrajectory,
                                         f'{namespace}/cable_balance_planner/plan_request',
                                         DEEP_REQUEST_QOS)
        self.sub = node.create_subscription(
            DiagnosticArray, f'{namespace}/cable_balance_planner/plan_status', self._on_status,
            DEEP_STATUS_QOS)

    def _on_status(self, msg):
        status = msg.status[0]
        request_id = int({kv.key: kv.value for kv in status.values}['request_id'])
        assert request_id not in self.statuses, f'two statuses for request {request_id}'
        self.statuses[request_id] = status

    def wait_ready(self):
        return self.client.wait_ready() and self.client.spin_until(
            lambda: self.pub.get_subscription_count() > 0 and
            self.sub.get_publisher_count() > 0, 30.0)

    def wait_for(self, request_ids, timeout=120.0):
        return self.client.spin_until(lambda: set(request_ids) <= set(self.statuses), timeout)

    def destroy(self):
        self.client.destroy()


def bag_file(record_dir):
    (bag,) = os.listdir(record_dir)
    (name,) = [f for f in os.listdir(os.path.join(record_dir, bag)) if f.endswith('.mcap')]
    return os.path.join(record_dir, bag, name)


def read_bag(path):
    """Return (topic -> decoded messages in log time order, metadata records) of a bag."""
    topics = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            topics.setdefault(channel.topic.rsplit('/', 1)[1], []).append(decoded)
        records = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    return topics, records


def doctor(path):
    """Run ``pymcap-cli doctor`` on an MCAP file; return (exit code, output)."""
    if DOCTOR is None:
        pytest.skip('pymcap-cli is not installed (extra "test")')
    proc = subprocess.run([DOCTOR, 'doctor', path], capture_output=True, text=True,
                          timeout=120, env={**os.environ, 'COLUMNS': '200'})
    return proc.returncode, proc.stdout + proc.stderr


def test_burst_gets_every_status_and_the_bag_holds_every_request(context, tmp_path):
    node = NodeProcess('-p', 'record:=true', '-p', f'record_dir:={tmp_path}',
                       '-p', 'compare:=false', '-r', '__ns:=/burst')
    listener = Listener(context, '/burst')
    try:
        assert listener.wait_ready(), node.output()
        for _ in range(BURST):
            listener.pub.publish(plan_request(START, GOAL, TF))
        assert listener.wait_for(range(1, BURST + 1)), \
            f'{len(listener.statuses)} statuses of {BURST}:\n' + node.output()[-3000:]
        rc = node.stop(signal.SIGTERM)
    finally:
        listener.destroy()
        node.stop(signal.SIGKILL)
    assert rc == 0, node.output()[-3000:]
    statuses = listener.statuses
    assert sorted(statuses) == list(range(1, BURST + 1))
    planned = [k for k, s in statuses.items() if s.message.startswith('planned ')]
    full = [k for k, s in statuses.items()
            if s.level == b'\x02' and 'request dropped: queue full' in s.message]
    assert len(planned) + len(full) == BURST and planned and full
    assert planned[0] == 1
    # the bag holds every request and every status, the same the client received
    path = bag_file(tmp_path)
    topics, records = read_bag(path)
    assert len(topics['plan_request']) == BURST
    recorded = {int({kv.key: kv.value for kv in a.status[0].values}['request_id']):
                a.status[0].message for a in topics['plan_status']}
    assert recorded == {k: s.message for k, s in statuses.items()}
    assert len(topics['pulley_trajectory']) == len(planned)
    # one rosbag2 record (at close) and the parameters the node ran with
    assert [name for name, _ in records].count('rosbag2') == 1
    (parameters,) = [data for name, data in records
                     if name == 'cable_balance_planner.parameters']
    assert list(parameters) == ['yaml']
    config_file = tmp_path / 'parameters.yaml'
    config_file.write_text(parameters['yaml'])
    config = load_config(str(config_file))
    assert config.params['compare'] is False and config.params['record_dir'] == str(tmp_path)
    assert config.params['max_final_time'] == 60.0 and config.params['max_samples'] == 100000
    assert config.robot == RobotParameters()
    # the MCAP container is clean
    code, output = doctor(path)
    assert code == 0 and 'passed MCAP doctor checks' in output, output


def test_limits_are_answered_at_once_and_sigterm_ends_a_long_solve(context, tmp_path):
    # a solve that runs into its 120 s budget, so the node is busy when the others arrive
    # (the largest meshes the parameters allow and the tightest tolerance)
    node = NodeProcess('-p', 'record:=true', '-p', f'record_dir:={tmp_path}',
                       '-p', 'solver.time_budget:=120.0', '-p', 'solver.max_nodes:=50000',
                       '-p', 'solver.initial_nodes:=2000', '-p', 'solver.tol:=1e-10',
                       '-p', 'max_samples:=1000',
                       '-r', '__ns:=/limits')
    listener = Listener(context, '/limits')
    try:
        assert listener.wait_ready() and node.wait_ready(), node.output()
        listener.pub.publish(plan_request(START, GOAL, TF))
        listener.client.spin_for(1.0)
        rss = node.rss_kb()
        listener.pub.publish(plan_request(START, GOAL, 1e6))       # 1e8 samples at 100 Hz
        listener.pub.publish(plan_request(START, GOAL, 20.0))      # 2001 > 1000 samples
        assert listener.wait_for([2, 3], 30.0), node.output()
        # answered while request 1 is still being solved, without solving or sampling
        assert 1 not in listener.statuses
        assert listener.statuses[2].message == ('bad request: final time 1000000 s exceeds '
                                                'max_final_time 60 s (parameter '
                                                'max_final_time)')
        assert listener.statuses[3].message == (
            'bad request: 2001 trajectory points (final time 20 s x sample_rate 100 Hz) '
            'exceed max_samples 1000 (parameter max_samples)')
        assert all('solve_time_ms' not in {kv.key for kv in listener.statuses[k].values}
                   for k in (2, 3))
        # 1e8 samples would take 800 MB per array; the running solve itself may grow by
        # tens of MB meanwhile (its mesh refines), so the bound is far from both
        assert node.rss_kb() - rss < 300_000
        node.process.send_signal(signal.SIGTERM)
        assert listener.wait_for([1], 30.0), node.output()
        rc = node.process.wait(60.0)            # well before the solve's 120 s budget
    finally:
        listener.destroy()
        node.stop(signal.SIGKILL)
    output = node.output()
    assert rc == 0, output
    assert 'Traceback' not in output, output
    status = listener.statuses[1]
    assert status.level == b'\x02'
    assert status.message.startswith('not finished: the node shut down while solving it')
    topics, _ = read_bag(bag_file(tmp_path))
    assert len(topics['plan_request']) == 3 and len(topics['plan_status']) == 3
    code, report = doctor(bag_file(tmp_path))
    assert code == 0 and 'passed MCAP doctor checks' in report, report


def test_memory_stays_flat_over_300_requests_and_compilation_is_announced(context, tmp_path):
    # a fresh compile cache: the node compiles the 3-cable model at start-up
    node = NodeProcess('-p', 'record:=true', '-p', f'record_dir:={tmp_path / "rec"}',
                       '-p', 'compare:=false', '-p', 'sample_rate:=50.0',
                       '-r', '__ns:=/memory',
                       env={'CABLE_BALANCE_PLANNER_CACHE': str(tmp_path / 'cache')})
    client = PlannerClient(context, node='/memory/cable_balance_planner',
                           name='cbp_memory_client')
    try:
        assert client.wait_ready(), node.output()
        # (several models, each compiled once: up to a minute or more on a loaded machine)
        assert node.wait_ready(), node.output()
        output = node.output()
        assert 'compiling the model to ' in output
        ready = output.index('ready')
        assert output.index('compiling the model to ') < ready
        # every library a plan with limits uses is built before 'ready', the exact law's
        # too (it used to be built inside the first constrained plan's time budget)
        for library in ('cbp_canonical_3_', 'cbp_model_3_', 'cbp_limits_3_', 'cbp_law_3_'):
            assert library in output[:ready], (library, output)
        rss = []
        for k in range(300):
            start, goal = (START, GOAL) if k % 2 == 0 else (GOAL, START)
            reply = client.send('plan_request', plan_request(start, goal, TF))
            assert reply.level == 'OK', reply.status.message
            if k in (49, 299):
                rss.append(node.rss_kb())
        # a request beyond max_final_time does not touch the memory either
        reply = client.send('plan_request', plan_request(START, GOAL, 1e6))
        assert reply.level == 'ERROR' and 'max_final_time' in reply.status.message
        rss.append(node.rss_kb())
    finally:
        client.destroy()
        rc = node.stop(signal.SIGTERM)
    assert rc == 0, node.output()[-3000:]
    assert 'compiling' not in node.output()[ready:]
    growth = [(r - rss[0]) / 1024 for r in rss[1:]]
    assert max(growth) < 8.0, f'RSS grew by {growth} MB after request 50 ({rss} kB)'
