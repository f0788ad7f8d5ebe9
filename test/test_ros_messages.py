"""Pure conversions of cable_balance_planner.ros.messages, without a ROS graph."""

import dataclasses
import math

from builtin_interfaces.msg import Duration, Time
from cable_balance_planner.core.planning.pipeline import plan
from cable_balance_planner.ros import messages
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Transform, Vector3
import numpy as np
import pytest
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker

# The paper's Path 1 (Table 2), tf = 1 s.
START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
RATE = 100.0
FRAME = 'world'


@pytest.fixture(scope='module')
def result():
    out = plan(START, GOAL, TF, compare=False)
    assert out.success, out.message
    return out


@pytest.fixture(scope='module')
def trajectory(result):
    return result.sample_rate(RATE)


@pytest.fixture
def header():
    return Header(stamp=Time(sec=1234, nanosec=5678), frame_id=FRAME)


def times(points):
    return np.array([messages.to_seconds(p.time_from_start) for p in points])


def point_field(msg, name):
    return np.array([getattr(p, name) for p in msg.points]).T


def test_pulley_trajectory_fields_and_names(header, result, trajectory):
    msg = messages.pulley_trajectory(header, trajectory)
    assert msg.header == header
    assert msg.joint_names == ['pulley_1', 'pulley_2', 'pulley_3']
    assert len(msg.points) == 101
    for p in msg.points:
        assert len(p.positions) == len(p.velocities) == len(p.accelerations) == 3
        assert len(p.effort) == 3
    # effort is the solver's torque (eq. 27), positions the pulley angle (eq. 5)
    np.testing.assert_array_equal(point_field(msg, 'effort'), trajectory.tau)
    np.testing.assert_array_equal(point_field(msg, 'positions'), trajectory.beta)
    np.testing.assert_array_equal(point_field(msg, 'accelerations'), trajectory.beta_ddot)
    np.testing.assert_array_equal(point_field(msg, 'velocities')[:, 1:-1],
                                  trajectory.beta_dot[:, 1:-1])
    # independent reference: beta = (L0 - L) / r with L = |X - P_i|
    robot = result.robot
    L = np.linalg.norm(trajectory.X.T[:, None, :] - robot.P[None], axis=2).T
    np.testing.assert_allclose(point_field(msg, 'positions'),
                               (robot.L0[:, None] - L) / robot.pulley_radius, atol=1e-9)


def test_velocities_are_rates_of_positions(header, trajectory):
    msg = messages.pulley_trajectory(header, trajectory)
    t = times(msg.points)
    beta, beta_dot = point_field(msg, 'positions'), point_field(msg, 'velocities')
    # central differences of the positions, O(dt^2) = 1e-4 of the rates' scale
    fd = (beta[:, 2:] - beta[:, :-2]) / (t[2:] - t[:-2])
    scale = np.max(np.abs(beta_dot))
    assert np.max(np.abs(fd - beta_dot[:, 1:-1])) < 1e-3 * scale


def test_time_from_start_uniform_from_zero_to_tf(header, trajectory):
    for msg in (messages.pulley_trajectory(header, trajectory),
                messages.cable_trajectory(header, trajectory),
                messages.end_effector_trajectory(header, trajectory)):
        ns = np.array([p.time_from_start.sec * 10 ** 9 + p.time_from_start.nanosec
                       for p in msg.points])
        assert ns[0] == 0
        assert ns[-1] == int(TF * 1e9)
        steps = np.diff(ns)
        assert np.all(steps > 0)
        # uniform: every step is 1 / RATE, to the nanosecond of rounding
        assert np.max(np.abs(steps - 1e9 / RATE)) <= 1


def test_last_and_first_velocity_exactly_zero(header, trajectory):
    for msg in (messages.pulley_trajectory(header, trajectory),
                messages.cable_trajectory(header, trajectory)):
        assert list(msg.points[-1].velocities) == [0.0, 0.0, 0.0]
        assert list(msg.points[0].velocities) == [0.0, 0.0, 0.0]
        # the solver's own value is rest to within the boundary tolerance
    assert np.max(np.abs(trajectory.beta_dot[:, [0, -1]])) < 1e-6
    ee = messages.end_effector_trajectory(header, trajectory)
    v = ee.points[-1].velocities[0].linear
    assert (v.x, v.y, v.z) == (0.0, 0.0, 0.0)


def test_cable_trajectory_lengths_and_tensions(header, result, trajectory):
    msg = messages.cable_trajectory(header, trajectory)
    assert msg.joint_names == ['cable_1', 'cable_2', 'cable_3']
    np.testing.assert_array_equal(point_field(msg, 'effort'), trajectory.T)
    L = np.linalg.norm(trajectory.X.T[:, None, :] - result.robot.P[None], axis=2).T
    np.testing.assert_allclose(point_field(msg, 'positions'), L, atol=1e-12)
    assert np.min(point_field(msg, 'effort')) == pytest.approx(np.min(result.min_tension),
                                                               abs=0.05)


@pytest.mark.parametrize('fields', [('positions',), ('positions', 'velocities'),
                                    ('positions', 'velocities', 'accelerations'),
                                    ('velocities', 'effort')])
def test_pulley_field_selection(header, trajectory, fields):
    msg = messages.pulley_trajectory(header, trajectory, fields)
    for name in messages.JOINT_FIELDS:
        lengths = {len(getattr(p, name)) for p in msg.points}
        assert lengths == ({3} if name in fields else {0}), name


@pytest.mark.parametrize('fields, match', [
    ([], 'at least one'),
    (None, 'at least one'),
    (['positions', 'torque'], 'unknown field.*torque'),
    (['positions', 'positions'], 'repeat'),
])
def test_pulley_field_selection_errors(fields, match):
    with pytest.raises(ValueError, match=match):
        messages.check_fields(fields)


def test_end_effector_trajectory_and_path(header, trajectory):
    msg = messages.end_effector_trajectory(header, trajectory)
    assert msg.joint_names == ['end_effector']
    assert len(msg.points) == 101
    X = np.array([[p.transforms[0].translation.x, p.transforms[0].translation.y,
                   p.transforms[0].translation.z] for p in msg.points]).T
    np.testing.assert_array_equal(X, trajectory.X)
    np.testing.assert_allclose(X[:, 0], START, atol=1e-6)
    np.testing.assert_allclose(X[:, -1], GOAL, atol=1e-6)
    A = np.array([[p.accelerations[0].linear.x, p.accelerations[0].linear.y,
                   p.accelerations[0].linear.z] for p in msg.points]).T
    np.testing.assert_array_equal(A, trajectory.X_ddot)
    path = messages.end_effector_path(header, trajectory)
    assert path.header == header
    assert len(path.poses) == 101
    assert all(pose.header == header for pose in path.poses)
    last = path.poses[-1].pose
    assert (last.position.x, last.position.y, last.position.z) == tuple(trajectory.X[:, -1])
    assert last.orientation.w == 1.0


def test_counterweights_layout(result):
    msg = messages.counterweights_array(result.counterweights)
    assert list(msg.data) == list(result.counterweights)
    assert len(msg.layout.dim) == 1
    dim = msg.layout.dim[0]
    assert (dim.label, dim.size, dim.stride) == ('cable', 3, 3)
    assert msg.layout.data_offset == 0


def test_plan_status_values_round_trip(header, result):
    values = {'request_id': 7, **messages.result_values(result)}
    msg = messages.plan_status(header, 'OK', 'fine', values)
    assert msg.header == header
    (status,) = msg.status
    assert status.level == DiagnosticStatus.OK
    assert status.name == messages.STATUS_NAME
    assert status.message == 'fine'
    got = {kv.key: kv.value for kv in status.values}
    for key in ('request_id', 'mode', 'objective', 'objective_unbalanced', 'reduction_percent',
                'counterweights', 'min_tension', 'solve_time_ms', 'iterations',
                'max_residual'):
        assert key in got, key
    assert got['request_id'] == '7'
    assert got['mode'] == 'balanced'
    assert float(got['objective']) == result.objective
    assert got['objective_unbalanced'] == 'nan'      # compare=False: not computed
    assert [float(v) for v in got['counterweights'].strip('[]').split(',')] == \
        list(result.counterweights)
    assert float(got['min_tension']) == float(np.min(result.min_tension))
    assert got['min_tension_cable'] == f'cable_{int(np.argmin(result.min_tension)) + 1}'
    assert got['tension_feasible'] == 'true'
    assert messages.plan_status(header, 'ERROR', 'x', {}).status[0].level == \
        DiagnosticStatus.ERROR
    assert messages.plan_status(header, 'WARN', 'x', {}).status[0].level == \
        DiagnosticStatus.WARN


@pytest.mark.parametrize('value, text', [
    (None, 'nan'), (float('nan'), 'nan'), (math.inf, 'inf'), (True, 'true'), (np.int64(3), '3'),
    (0.1, '0.1'), (np.float64(1) / 3, repr(1 / 3)), ([1, 2], '[1, 2]'),
    (np.array([0.5, 0.25]), '[0.5, 0.25]'), ('x', 'x')])
def test_format_value(value, text):
    assert messages.format_value(value) == text


def test_slack_report(result):
    assert messages.slack_report(result) is None
    T = result.min_tension
    i = int(np.argmin(T))
    limit = float(np.sort(T)[1]) + 0.5          # two cables below, one of them the lowest
    strict = dataclasses.replace(result, robot=dataclasses.replace(result.robot,
                                                                   min_tension=limit))
    text = messages.slack_report(strict)
    assert text.startswith(f'cable_{i + 1} would slacken')
    assert f'{T[i]:.4g} N' in text
    assert f't = {result.min_tension_time[i]:.3f} s' in text
    assert 'also below: cable_' in text


def test_a_cable_along_its_limit_is_not_slack():
    """With T >= 5 N active, the plan's cable runs along 5 N (to rounding): no slack report."""
    from cable_balance_planner.core.model.robot import RobotParameters
    limited = plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, mode='fixed',
                   robot=RobotParameters(min_tension=5.0), compare=False, time_budget=30.0)
    assert limited.success and limited.constrained
    assert np.min(limited.min_tension) == pytest.approx(5.0, abs=1e-6)
    assert limited.tension_feasible
    assert messages.slack_report(limited) is None


@pytest.mark.parametrize('passed, replaced, verdict', [
    ((True, True), False, 'passed'),
    ((False, True), True, 'replaced by a better minimum'),
    ((True, None), False, 'incomplete: no answer from the coarse direct solve'),
    ((None, None), False, 'incomplete: no answer from the fixed-mode optimum at the returned '
                          'masses, coarse direct solve'),
])
def test_optimality_check_verdict_says_which_checks_gave_no_answer(result, passed, replaced,
                                                                   verdict):
    checks = [{'check': 'fixed-mode optimum at the returned masses', 'passed': passed[0]},
              {'check': 'coarse direct solve', 'passed': passed[1]}]
    checked = dataclasses.replace(result, optimality_check={'level': 'checked',
                                                            'checks': checks,
                                                            'replaced': replaced})
    assert messages.result_values(checked)['optimality_check'] == verdict
    # a plan that was not checked (n = 3, tf <= 2 s) has no such key
    assert 'optimality_check' not in messages.result_values(result)


def test_a_plan_balanced_to_the_objective_floor_says_so(result):
    check = {'level': 'objective_floor', 'replaced': False,
             'checks': [{'check': 'objective within the floor above its lower bound 0',
                         'objective': 1e-9, 'floor': 2e-6, 'passed': True}]}
    floor = dataclasses.replace(result, optimality_check=check)
    assert (messages.result_values(floor)['optimality_check']
            == 'passed: J within the objective floor')


def test_markers(header, result, trajectory):
    msg = messages.plan_markers(header, result, trajectory)
    assert msg.markers[0].action == Marker.DELETEALL
    namespaces = [m.ns for m in msg.markers[1:]]
    for ns in ('anchors', 'cables', 'end_effector_path', 'counterweights'):
        assert ns in namespaces
    assert all(m.header == header for m in msg.markers)
    ids = [m.id for m in msg.markers[1:]]
    assert len(set(ids)) == len(ids)
    anchors = next(m for m in msg.markers if m.ns == 'anchors')
    assert len(anchors.points) == 3
    cables = next(m for m in msg.markers if m.ns == 'cables')
    assert len(cables.points) == 6
    path = next(m for m in msg.markers if m.ns == 'end_effector_path')
    assert len(path.points) == 101
    texts = [m.text for m in msg.markers if m.ns == 'counterweights']
    assert texts == [f'mc{i + 1} = {m:.3f} kg' for i, m in enumerate(result.counterweights)]


def test_duration_rounding():
    assert messages.duration(0.1) == Duration(sec=0, nanosec=100_000_000)
    assert messages.duration(1.9999999999) == Duration(sec=2, nanosec=0)
    assert messages.duration(2.5) == Duration(sec=2, nanosec=500_000_000)
    assert messages.to_seconds(Duration(sec=3, nanosec=250_000_000)) == 3.25


def request(points, frame_id=FRAME):
    msg = MultiDOFJointTrajectory(joint_names=['end_effector'])
    msg.header.frame_id = frame_id
    for t, xyz in points:
        point = MultiDOFJointTrajectoryPoint(time_from_start=messages.duration(t))
        if xyz is not None:
            point.transforms = [Transform(translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]))]
        msg.points.append(point)
    return msg


def test_parse_plan_request():
    start, goal, tf = messages.parse_plan_request(request([(0.0, START), (1.5, GOAL)]), FRAME)
    assert start.tolist() == list(START)
    assert goal.tolist() == list(GOAL)
    assert tf == 1.5
    # an empty frame_id means the configured frame
    messages.parse_plan_request(request([(0.0, START), (1.0, GOAL)], frame_id=''), FRAME)


NAN = (float('nan'), 0.0, 1.0)


@pytest.mark.parametrize('points, frame_id, match', [
    ([], FRAME, 'exactly 2 points.*got 0'),
    ([(0.0, START)], FRAME, 'exactly 2 points.*got 1'),
    ([(0.0, START), (0.5, GOAL), (1.0, START)], FRAME, 'exactly 2 points.*got 3'),
    ([(0.0, START), (1.0, None)], FRAME, r'points\[1\] must hold one transform'),
    ([(0.0, START), (0.0, GOAL)], FRAME, 'must be > 0 s, got 0'),
    ([(0.0, START), (-1.0, GOAL)], FRAME, 'must be > 0 s, got -1'),
    ([(0.5, START), (1.0, GOAL)], FRAME, r'points\[0\].time_from_start must be 0 s'),
    ([(0.0, NAN), (1.0, GOAL)], FRAME, 'start must be finite'),
    ([(0.0, START), (1.0, (0.0, math.inf, 1.0))], FRAME, 'goal must be finite'),
    ([(0.0, START), (1.0, GOAL)], 'map', "frame 'map'.*'world'"),
])
def test_parse_plan_request_errors(points, frame_id, match):
    with pytest.raises(ValueError, match=match):
        messages.parse_plan_request(request(points, frame_id), FRAME)


def goal_pose(xyz, frame_id=FRAME):
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = xyz
    return msg


def test_parse_goal_pose():
    assert messages.parse_goal_pose(goal_pose(GOAL), FRAME).tolist() == list(GOAL)
    assert messages.parse_goal_pose(goal_pose(GOAL, ''), FRAME).tolist() == list(GOAL)
    with pytest.raises(ValueError, match="frame 'base_link'"):
        messages.parse_goal_pose(goal_pose(GOAL, 'base_link'), FRAME)
    with pytest.raises(ValueError, match=r'must be finite, got \(nan, 0, 1\)'):
        messages.parse_goal_pose(goal_pose(NAN), FRAME)
