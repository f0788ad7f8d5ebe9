"""
The planner node across DDS: the installed console script as a process, a test node here.

One planner process (module scope) serves most tests; the shutdown and start-up tests
start their own, in namespaces of their own. Every process inherits conftest.py's
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and random ROS_DOMAIN_ID.
"""

import contextlib
import json
import math
import signal
import time

from cable_balance_planner.core.planning.pipeline import plan
import numpy as np
from planner_client import check_installed_copy, goal_pose, NodeProcess, plan_request
from planner_client import PLAN_OUTPUTS, PlannerClient, rclpy_context
import pytest

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0     # paper Path 1
OTHER = (0.1, 0.1, 0.5)
SAMPLES = 101                                                    # 100 Hz over 1 s


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


@pytest.fixture(scope='module')
def planner():
    process = NodeProcess('-p', 'record:=false')
    yield process
    process.stop()


@pytest.fixture(scope='module')
def client(context, planner):
    c = PlannerClient(context)
    assert c.wait_ready(), 'planner node not connected:\n' + planner.output()
    yield c
    c.destroy()


@contextlib.contextmanager
def parameters(client, values):
    """Set planner parameters for a block, then restore the previous values."""
    previous = client.get_parameters(*values)
    results = client.set_parameters(values)
    assert all(r.successful for r in results), [r.reason for r in results]
    try:
        yield
    finally:
        client.set_parameters(previous)


def floats(text):
    return [float(v) for v in json.loads(text)]


def stamp_ns(header):
    return header.stamp.sec * 10 ** 9 + header.stamp.nanosec


def test_plan_request_outputs(client):
    reply = client.send('plan_request', plan_request(START, GOAL, TF))
    assert reply.level == 'OK', reply.status.message
    reference = plan(START, GOAL, TF, compare=True)
    sampled = reference.sample(SAMPLES)
    pulley = reply.outputs['pulley_trajectory']
    assert pulley.joint_names == ['pulley_1', 'pulley_2', 'pulley_3']
    assert len(pulley.points) == SAMPLES
    t = np.array([p.time_from_start.sec * 10 ** 9 + p.time_from_start.nanosec
                  for p in pulley.points])
    assert t[0] == 0 and t[-1] == int(TF * 1e9)
    assert np.all(np.diff(t) > 0) and np.ptp(np.diff(t)) <= 1
    # efforts are the torques of the same request planned here, in-process
    effort = np.array([p.effort for p in pulley.points]).T
    np.testing.assert_allclose(effort, sampled.tau, rtol=1e-8, atol=1e-10)
    assert list(pulley.points[-1].velocities) == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(np.array([p.positions for p in pulley.points]).T, sampled.beta,
                               rtol=1e-8, atol=1e-10)
    cable = reply.outputs['cable_trajectory']
    assert cable.joint_names == ['cable_1', 'cable_2', 'cable_3']
    assert len(cable.points) == SAMPLES
    np.testing.assert_allclose(np.array([p.effort for p in cable.points]).T, sampled.T,
                               rtol=1e-8, atol=1e-8)
    ee = reply.outputs['end_effector_trajectory']
    assert ee.joint_names == ['end_effector'] and len(ee.points) == SAMPLES
    assert len(reply.outputs['end_effector_path'].poses) == SAMPLES
    np.testing.assert_allclose(reply.outputs['counterweights'].data, reference.counterweights,
                               rtol=1e-8)
    assert reply.outputs['counterweights'].layout.dim[0].label == 'cable'
    # all outputs of one plan share one header (stamp and frame)
    headers = [reply.header] + [reply.outputs[n].header for n in PLAN_OUTPUTS
                                if n not in ('counterweights', 'markers')]
    headers += [m.header for m in reply.outputs['markers'].markers]
    assert {(stamp_ns(h), h.frame_id) for h in headers} == {(stamp_ns(reply.header), 'world')}
    assert stamp_ns(reply.header) > 0
    values = reply.values
    assert values['request_topic'] == 'plan_request'
    assert values['mode'] == 'balanced'
    assert float(values['objective']) == pytest.approx(reference.objective, rel=1e-8)
    assert float(values['objective_unbalanced']) == pytest.approx(
        reference.objective_unbalanced, rel=1e-8)
    assert float(values['reduction_percent']) == pytest.approx(74.2, abs=0.2)  # paper 0.616->0.159
    assert floats(values['counterweights']) == pytest.approx(list(reference.counterweights),
                                                             rel=1e-8)
    assert float(values['min_tension']) == pytest.approx(np.min(reference.min_tension), rel=1e-6)
    for key in ('solve_time_ms', 'iterations', 'max_residual'):
        assert math.isfinite(float(values[key])), key


def test_goal_pose_starts_at_the_end_of_the_last_plan(client):
    assert client.send('plan_request', plan_request(START, OTHER, 0.8)).level == 'OK'
    reply = client.send('goal_pose', goal_pose(GOAL))
    assert reply.level == 'OK', reply.status.message
    assert floats(reply.values['start']) == list(OTHER)
    assert floats(reply.values['goal']) == list(GOAL)
    assert float(reply.values['final_time']) == 1.0          # parameter final_time
    X = reply.outputs['end_effector_trajectory'].points[0].transforms[0].translation
    assert (X.x, X.y, X.z) == pytest.approx(OTHER, abs=1e-6)


def test_late_subscriber_gets_the_last_plan(context, client):
    reply = client.send('plan_request', plan_request(GOAL, START, TF))
    assert reply.level == 'OK'
    late = PlannerClient(context, name='cbp_late_subscriber')
    last = reply.values['request_id']

    def ids():
        return [{kv.key: kv.value for kv in a.status[0].values}['request_id']
                for a in late.received['plan_status']]
    try:
        assert late.spin_until(lambda: all(late.received.values()) and last in ids(), 20.0), \
            {k: len(v) for k, v in late.received.items()}
        late.spin_for(0.5)
        # plan outputs: depth 1, the last plan
        assert all(len(late.received[name]) == 1 for name in PLAN_OUTPUTS)
        assert stamp_ns(late.received['pulley_trajectory'][0].header) == stamp_ns(reply.header)
        # plan_status: a deep history (1000), so the statuses so far, in order, up to the last
        assert ids() == [str(k) for k in range(1, int(last) + 1)]
    finally:
        late.destroy()


BAD_REQUESTS = {
    'outside the workspace': ('plan_request', plan_request(START, (0.0, 0.0, 1.6), TF),
                              'outside the workspace'),
    'outside the hull': ('goal_pose', goal_pose((3.0, 0.0, 0.5)), 'outside the workspace'),
    'tf = 0': ('plan_request', plan_request(START, GOAL, 0.0), 'must be > 0 s'),
    'tf < 0': ('plan_request', plan_request(START, GOAL, -1.0), 'must be > 0 s'),
    'one point': ('plan_request', None, 'exactly 2 points'),
    'NaN goal': ('plan_request', plan_request(START, (math.nan, 0.0, 0.5), TF),
                 'must be finite'),
    'NaN goal_pose': ('goal_pose', goal_pose((0.0, math.nan, 0.5)), 'must be finite'),
    'wrong frame': ('plan_request', plan_request(START, GOAL, TF, frame_id='map'),
                    "frame 'map'"),
    'wrong frame goal_pose': ('goal_pose', goal_pose(GOAL, frame_id='odom'), "frame 'odom'"),
}


@pytest.mark.parametrize('case', list(BAD_REQUESTS))
def test_bad_request_gets_error_and_node_keeps_serving(client, case):
    topic, msg, match = BAD_REQUESTS[case]
    if msg is None:
        msg = plan_request(START, GOAL, TF)
        del msg.points[1:]
    counts = {name: len(client.received[name]) for name in PLAN_OUTPUTS}
    reply = client.send(topic, msg)
    assert reply.level == 'ERROR'
    assert reply.status.message.startswith('bad request: ')
    assert match in reply.status.message
    client.spin_for(0.3)
    assert {name: len(client.received[name]) for name in PLAN_OUTPUTS} == counts
    assert client.send('plan_request', plan_request(START, GOAL, TF)).level == 'OK'


def test_control_characters_from_messages_are_escaped(client, planner):
    reply = client.send('plan_request', plan_request(START, GOAL, TF,
                                                     frame_id='world\n[INFO] forged\x1b[2J'))
    assert reply.level == 'ERROR'
    assert reply.status.message == (
        "bad request: plan_request is in frame 'world\\n[INFO] forged\\x1b[2J', but the "
        "planner works in 'world' (parameter frame_id; an empty frame_id means it)")
    client.spin_for(0.3)
    lines = planner.output().splitlines()
    assert not any(line.startswith('[INFO] forged') for line in lines)
    assert any(line.endswith("frame 'world\\n[INFO] forged\\x1b[2J', but the planner works "
                             "in 'world' (parameter frame_id; an empty frame_id means it)")
               for line in lines)


def test_requests_are_queued_and_served_in_order(client):
    first = client.sent + 1
    before = {name: len(client.received[name]) for name in client.received}
    goals = [OTHER, GOAL, (0.2, -0.1, 0.6), START]
    for start, goal in zip([START] + goals[:-1], goals):
        client.pubs['plan_request'].publish(plan_request(start, goal, TF))
        client.sent += 1
    replies = [client.reply(str(first + i), before) for i in range(len(goals))]
    assert [r.level for r in replies] == ['OK'] * len(goals)
    ids = [int(a.status[0].values[0].value)
           for a in client.received['plan_status'][before['plan_status']:]]
    assert ids == list(range(first, first + len(goals)))
    assert [floats(r.values['goal']) for r in replies] == [list(g) for g in goals]


@pytest.mark.parametrize('name, value, match', [
    ('mode', 'foo', 'mode must be one of balanced, fixed'),
    ('sample_rate', -1.0, 'out of range'),
    ('final_time', 'two', 'Wrong parameter type'),
    ('start_position', [0.0, 0.0, 2.0], 'outside the workspace'),
    ('counterweights', [1.0, 2.0], 'counterweights must be empty or 3 values'),
    ('robot.mass', -1.0, 'robot.mass must be from 0.001 to 10000 kg, got -1'),
    ('robot.mass', 1e300, 'robot.mass must be from 0.001 to 10000 kg, got 1e+300'),
    ('robot.damping', 1e9, 'robot.damping must be from 0 to 10000 N m s'),
    ('solver.initial_nodes', 100000, 'solver.initial_nodes must be from 3 to 2000 nodes'),
    ('robot.anchors', [0.5] * 51, 'robot.anchors must hold at most 16 anchors'),
    ('robot.anchors', [0.0, 0.0, 1.0], 'robot.anchors must hold 3 n numbers'),
    ('pulley_trajectory_fields', ['positions', 'torque'], 'unknown field'),
    ('stamp_policy', 'later', 'stamp_policy must be one of'),
    ('record', True, 'read-only'),
    ('max_final_time', -1.0, 'out of range'),
    ('max_samples', 1, 'out of range'),
])
def test_invalid_parameter_is_rejected_and_previous_value_kept(client, name, value, match):
    previous = client.get_parameters(name)
    (result,) = client.set_parameters({name: value})
    assert not result.successful
    assert match in result.reason
    assert client.get_parameters(name) == previous


def test_field_selection_and_zero_stamp(client):
    with parameters(client, {'pulley_trajectory_fields': ['positions', 'velocities'],
                             'stamp_policy': 'zero', 'sample_rate': 50.0}):
        reply = client.send('plan_request', plan_request(START, GOAL, TF))
        assert reply.level == 'OK'
        pulley = reply.outputs['pulley_trajectory']
        assert len(pulley.points) == 51
        assert all(len(p.positions) == len(p.velocities) == 3 for p in pulley.points)
        assert all(len(p.effort) == len(p.accelerations) == 0 for p in pulley.points)
        assert stamp_ns(reply.header) == 0 and stamp_ns(pulley.header) == 0
        assert stamp_ns(reply.outputs['end_effector_path'].header) == 0
    reply = client.send('plan_request', plan_request(START, GOAL, TF))
    assert len(reply.outputs['pulley_trajectory'].points[0].effort) == 3
    assert stamp_ns(reply.header) > 0


def test_fixed_mode_counterweights(client):
    with parameters(client, {'mode': 'fixed', 'counterweights': [0.5, 0.5, 0.5]}):
        reply = client.send('plan_request', plan_request(START, GOAL, TF))
    assert reply.level == 'OK', reply.status.message
    assert list(reply.outputs['counterweights'].data) == [0.5, 0.5, 0.5]
    reference = plan(START, GOAL, TF, mode='fixed', counterweights=[0.5] * 3, compare=False)
    assert float(reply.values['objective']) == pytest.approx(reference.objective, rel=1e-8)


def test_min_tension_above_the_unconstrained_plan_is_kept(client):
    """
    A min_tension the unconstrained plan breaks is kept by the constrained plan.

    (The limits are part of the optimal control: the plan keeps T >= robot.min_tension,
    so the reject_slack_plans path is not reached by a successful plan.)
    """
    reference = plan(START, GOAL, TF, compare=False)
    limit = float(np.min(reference.min_tension)) + 1.0
    # a budget a loaded machine cannot exhaust
    with parameters(client, {'robot.min_tension': limit, 'solver.time_budget': 30.0}):
        reply = client.send('plan_request', plan_request(START, GOAL, TF))
    assert reply.level == 'OK', reply.status.message
    assert float(reply.values['min_tension']) >= limit - 1e-9
    assert reply.values['tension_feasible'] == 'true'
    tensions = np.array([p.effort for p in reply.outputs['cable_trajectory'].points])
    assert tensions.min() >= limit - 1e-6
    assert float(reply.values['objective']) > reference.objective
    assert client.send('plan_request', plan_request(START, GOAL, TF)).level == 'OK'


def test_an_infeasible_request_gets_an_error_with_the_fastest_feasible_time(client):
    """0.3 s for Path 1 would need a pushing cable: ERROR, nothing published, the fastest tf."""
    counts = {name: len(client.received[name]) for name in PLAN_OUTPUTS}
    reply = client.send('plan_request', plan_request(START, GOAL, 0.3))
    assert reply.level == 'ERROR'
    message = reply.status.message
    assert message.startswith('plan failed (infeasible): cable 2 would need -'), message
    assert 'with T_min = 0 N; the fastest feasible motion time' in message
    assert reply.values['status'] == 'infeasible' and reply.values['counterweights'] == 'nan'
    # a missing number is 'nan' (doc/node.md); the direct method's bisection: 0.4825 s
    assert abs(float(reply.values['fastest_feasible_time']) - 0.4825) < 5e-3
    client.spin_for(0.3)
    assert {name: len(client.received[name]) for name in PLAN_OUTPUTS} == counts


def test_node_stays_responsive_while_solving(client):
    """A parameter service call is answered while requests are waiting to be solved."""
    before = {name: len(client.received[name]) for name in client.received}
    first = client.sent + 1
    for _ in range(6):
        client.pubs['plan_request'].publish(plan_request(START, GOAL, TF))
        client.sent += 1
    t0 = time.monotonic()
    assert client.get_parameters('mode') == {'mode': 'balanced'}
    answered = time.monotonic() - t0
    replies = [client.reply(str(first + i), before) for i in range(6)]
    assert all(r.level == 'OK' for r in replies)
    assert answered < 5.0


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown(sig):
    node = NodeProcess('-p', 'record:=false', '-r', f'__ns:=/shutdown_{sig.name.lower()}')
    try:
        assert node.wait_ready(), node.output()
        rc = node.stop(sig)
    finally:
        node.stop(signal.SIGKILL)
    output = node.output()
    assert rc == 0, output
    assert 'Traceback' not in output, output


def test_shutdown_while_solving(context):
    node = NodeProcess('-p', 'record:=false', '-r', '__ns:=/shutdown_busy')
    c = PlannerClient(context, node='/shutdown_busy/cable_balance_planner',
                      name='cbp_shutdown_client')
    try:
        assert c.wait_ready(), node.output()
        for _ in range(3):
            c.pubs['plan_request'].publish(plan_request(START, GOAL, TF))
        c.spin_until(lambda: c.received['pulley_trajectory'], 20.0)
        rc = node.stop(signal.SIGTERM)
    finally:
        c.destroy()
        node.stop(signal.SIGKILL)
    output = node.output()
    assert rc == 0, output
    assert 'Traceback' not in output, output
    # every request still got its status: planned, or refused because of the shutdown
    for request_id in (1, 2, 3):
        assert (f'request {request_id} (plan_request): planned' in output
                or f'request {request_id} (plan_request): not planned: the node shut down'
                in output), output


@pytest.mark.parametrize('args, match', [
    (['-p', 'mode:=foo'], 'mode must be one of'),
    (['-p', 'final_time:=fast'], "expecting type 'DOUBLE'"),   # an integer is accepted
    (['-p', 'sample_rate:=-5.0'], 'sample_rate'),
])
def test_invalid_start_up_parameters_exit_2(args, match):
    node = NodeProcess('-p', 'record:=false', '-r', '__ns:=/bad_start', *args)
    try:
        rc = node.process.wait(60.0)
    finally:
        node.stop(signal.SIGKILL)
    output = node.output()
    assert rc == 2, output
    assert match in output
    assert 'Traceback' not in output


def test_four_cable_robot_from_parameters(client):
    square = [-1.0, -1.0, 1.5, 1.0, -1.0, 1.5, 1.0, 1.0, 1.5, -1.0, 1.0, 1.5]
    with parameters(client, {'robot.anchors': square}):
        # issue 23: the four-cable libraries are compiled before the request is planned
        # (requests meanwhile are answered 'compiling'), not inside its time budget
        reply = client.send_when_compiled('plan_request', plan_request(
            (0.2, -0.2, 0.8), (-0.2, 0.2, 0.5), TF), timeout=300.0)
    assert reply.level == 'OK', reply.status.message
    names = ['pulley_1', 'pulley_2', 'pulley_3', 'pulley_4']
    assert reply.outputs['pulley_trajectory'].joint_names == names
    assert all(len(p.effort) == 4 for p in reply.outputs['pulley_trajectory'].points)
    assert len(reply.outputs['counterweights'].data) == 4
    assert reply.outputs['counterweights'].layout.dim[0].size == 4
    assert client.send('plan_request', plan_request(START, GOAL, TF)).outputs[
        'pulley_trajectory'].joint_names == names[:3]
