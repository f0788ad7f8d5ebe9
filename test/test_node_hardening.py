"""
Issue 23 against the node: a worker that cannot die, bounded echo, bounded tasks.

The attacks of the issue, over DDS against the installed node (its own namespace), and a
fault injected into the planner of a node in this process (the worker's exception path,
which no valid parameter reaches any more). Each test asserts the clear answer and that
the node goes on serving.
"""

import re
import threading
import time

from cable_balance_planner.ros import node as node_module
from cable_balance_planner.ros.messages import MAX_FRAME_ID
from cable_balance_planner.ros.node import PlannerNode
from diagnostic_msgs.msg import DiagnosticArray
from planner_client import check_installed_copy, NodeProcess, plan_request
from planner_client import PlannerClient, rclpy_context
import pytest
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectoryPoint

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
NAMESPACE = '/hardening'
NODE = f'{NAMESPACE}/cable_balance_planner'


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


@pytest.fixture(scope='module')
def client(context):
    process = NodeProcess('-p', 'record:=false', '-p', 'compare:=false',
                          '-r', f'__ns:={NAMESPACE}')
    c = PlannerClient(context, node=NODE, name='cbp_hardening_client')
    try:
        assert c.wait_ready() and process.wait_for_output('ready'), process.output()
        c.process = process
        yield c
    finally:
        c.destroy()
        process.stop()


def test_mass_1e300_at_start_is_refused_in_one_line():
    """The zombie node of issue 23: it started, never planned and never said so."""
    process = NodeProcess('-p', 'robot.mass:=1e300', '-p', 'record:=false',
                          '-r', '__ns:=/zombie')
    assert process.process.wait(60) == 2
    assert process.output() == ('cable-balance-planner: error: invalid parameters: '
                                'robot.mass must be from 0.001 to 10000 kg, got 1e+300\n')


def test_mass_1e300_at_run_time_is_refused_and_planning_goes_on(client):
    (result,) = client.set_parameters({'robot.mass': 1e300})
    assert not result.successful
    assert result.reason == 'robot.mass must be from 0.001 to 10000 kg, got 1e+300'
    assert client.get_parameters('robot.mass') == {'robot.mass': 3.0}
    assert client.send('plan_request', plan_request(START, GOAL, TF)).level == 'OK'


def test_a_huge_frame_id_is_a_short_bad_request(client):
    """1 MB frame_id: was a 4 MB status (the frame echoed), 100 of them +430 MB RSS."""
    reply = client.send('plan_request', plan_request(START, GOAL, TF, frame_id='x' * 10 ** 6))
    assert reply.level == 'ERROR'
    assert reply.status.message == (f'bad request: plan_request frame_id is 1000000 '
                                    f'characters long, more than {MAX_FRAME_ID}')
    # a foreign frame within the limit is quoted, cut to a few hundred characters
    reply = client.send('plan_request', plan_request(START, GOAL, TF, frame_id='y' * 250))
    assert reply.level == 'ERROR' and len(reply.status.message) < 400
    assert "frame 'yyyy" in reply.status.message and '(250 characters)' in \
        reply.status.message
    assert client.send('plan_request', plan_request(START, GOAL, TF)).level == 'OK'


def test_a_task_beyond_max_moves_is_refused_at_once(client):
    """5000 points 0.01 s apart: within max_final_time and max_samples, no status in 300 s."""
    msg = plan_request(START, GOAL, 0.01)
    for k in range(2, 5000):
        point = MultiDOFJointTrajectoryPoint()
        point.transforms = [msg.points[k % 2].transforms[0]]
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(k * 10 ** 7, 10 ** 9)
        msg.points.append(point)
    t0 = time.monotonic()
    reply = client.send('plan_request', msg)
    assert reply.level == 'ERROR'
    assert reply.status.message == ('bad request: plan_request has 5000 points (4999 moves), '
                                    'more than max_moves 100 (parameter max_moves)')
    # answered on receipt, not after a solve (generous: DDS and a loaded machine)
    assert time.monotonic() - t0 < 30.0
    assert client.send('plan_request', plan_request(START, GOAL, TF)).level == 'OK'


def test_max_moves_is_a_parameter_with_a_range(client):
    (result,) = client.set_parameters({'max_moves': 0})
    assert not result.successful and 'max_moves must be from 1 to 10000 moves' in result.reason
    assert client.get_parameters('max_moves') == {'max_moves': 100}


# The worker in this process: a planner that raises ------------------------------------

def _wait(predicate, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, 'timed out'
        time.sleep(0.01)


def _status_spy(node):
    """Return the list that every status the node publishes is appended to."""
    sent = []
    publish = node._pubs['plan_status'].publish
    node._pubs['plan_status'].publish = lambda msg: (sent.append(
        msg.status[0] if isinstance(msg, DiagnosticArray) else msg), publish(msg))
    return sent


def test_worker_survives_a_failed_warm_up_and_a_parameter_change_restores_it(
        monkeypatch, tmp_path):
    real_plan, broken = node_module.plan, [True]

    def plan(*args, **kwargs):
        if broken[0]:
            raise OverflowError("(34, 'Numerical result out of range')")
        return real_plan(*args, **kwargs)

    monkeypatch.setattr(node_module, 'plan', plan)
    with rclpy_context() as ctx:
        node = PlannerNode(context=ctx, namespace='/worker_test',
                           cli_args=['--ros-args', '-p', 'record:=false', '-p',
                                     'compare:=false'])
        try:
            sent = _status_spy(node)
            _wait(lambda: node._cannot_plan is not None)
            assert node._worker.is_alive()
            node._on_request('plan_request', plan_request(START, GOAL, TF))
            _wait(lambda: len(sent) == 1)
            assert sent[0].level == b'\x02'
            assert sent[0].message == (
                "internal error: OverflowError(\"(34, 'Numerical result out of range')\") "
                '(the node cannot plan with its current parameters: the warm-up failed: '
                "OverflowError(\"(34, 'Numerical result out of range')\"))")
            # the worker goes on: a second request is answered too
            node._on_request('plan_request', plan_request(START, GOAL, TF))
            _wait(lambda: len(sent) == 2)
            assert sent[1].message.startswith('internal error: OverflowError')
            # a valid parameter change warms up again, and planning is back
            broken[0] = False
            assert node.set_parameters([Parameter('robot.mass', value=3.5)])[0].successful
            _wait(lambda: node._cannot_plan is None)
            node._on_request('plan_request', plan_request(START, GOAL, TF))
            _wait(lambda: len(sent) == 3)
            assert sent[2].level == b'\x00', sent[2].message
            assert node._worker.is_alive()
        finally:
            node.shutdown(grace=0.5)
            node.destroy_node()


def test_a_compile_for_new_parameters_is_answered_compiling_not_charged(monkeypatch):
    """robot.anchors to four cables: the compile ran inside the next request (327 s)."""
    real_prepare, gate = node_module.prepare_solvers, threading.Event()

    def prepare_solvers(robot, coarse=True):
        if robot.n_cables == 4:
            assert gate.wait(60.0)
        return real_prepare(robot, coarse)

    monkeypatch.setattr(node_module, 'prepare_solvers', prepare_solvers)
    square = [-1.0, -1.0, 1.5, 1.0, -1.0, 1.5, 1.0, 1.0, 1.5, -1.0, 1.0, 1.5]
    with rclpy_context() as ctx:
        node = PlannerNode(context=ctx, namespace='/compile_test',
                           cli_args=['--ros-args', '-p', 'record:=false', '-p',
                                     'compare:=false'])
        try:
            sent = _status_spy(node)
            _wait(lambda: bool(node._prepared))
            assert node.set_parameters([Parameter('robot.anchors', value=square)])[0].successful
            request = plan_request((0.2, -0.2, 0.8), (-0.2, 0.2, 0.5), TF)
            node._on_request('plan_request', request)
            _wait(lambda: len(sent) == 1)
            assert sent[0].level == b'\x02'
            assert sent[0].message == ('not planned: compiling the planner for the new '
                                       'parameters (robot.anchors); send it again once the '
                                       "node logs 'ready'")
            gate.set()
            _wait(lambda: node._compiling is None)
            node._on_request('plan_request', request)
            _wait(lambda: len(sent) == 2)
            assert sent[1].level == b'\x00', sent[1].message
            values = {kv.key: kv.value for kv in sent[1].values}
            assert values['request_id'] == '2'
        finally:
            gate.set()
            node.shutdown(grace=0.5)
            node.destroy_node()


def test_a_second_signal_is_told_as_the_time_really_waited(monkeypatch):
    """After a double SIGTERM the status said '(waited 3 s)'; it had waited 2.7 s."""
    real_plan, solving, release = node_module.plan, threading.Event(), threading.Event()

    def plan(*args, **kwargs):
        if kwargs.get('mode') is not None:      # a request, not the warm-up
            solving.set()
            assert release.wait(60.0)
        return real_plan(*args, **kwargs)

    monkeypatch.setattr(node_module, 'plan', plan)
    with rclpy_context() as ctx:
        node = PlannerNode(context=ctx, namespace='/signal_test',
                           cli_args=['--ros-args', '-p', 'record:=false'])
        try:
            sent = _status_spy(node)
            _wait(lambda: bool(node._prepared))
            node._on_request('plan_request', plan_request(START, GOAL, TF))
            assert solving.wait(60.0)
            hurry = threading.Event()
            hurry.set()                         # the second signal came at once
            node.shutdown(grace=3.0, hurry=hurry)
            assert node.abandoned
            match = re.fullmatch(r'not finished: the node shut down while solving it '
                                 r'\(waited (\d+\.\d) s\)', sent[0].message)
            assert match and float(match.group(1)) < 3.0, sent[0].message
        finally:
            release.set()
            node.destroy_node()
