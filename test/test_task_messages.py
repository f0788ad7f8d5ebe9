"""
Task requests and results as ROS messages, without a ROS graph.

`parse_task_request` against hand-built MultiDOFJointTrajectory messages; `task_values`
and the node's trajectory messages built from a planned task (the moves back to back).
"""

from cable_balance_planner import plan_task
from cable_balance_planner.ros import messages
from cable_balance_planner.ros.task_messages import (describe_task, is_task_request,
                                                     parse_task_request, task_values)
import numpy as np
from numpy.testing import assert_allclose
from planner_client import plan_request
import pytest
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory

WAYPOINTS = [(0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), (0.35, 0.05, 1.2), (0.1, 0.1, 0.6)]
STAMPS = [0.0, 1.0, 1.8, 3.0]


def task_request(points=WAYPOINTS, stamps=STAMPS, frame_id='world'):
    msg = plan_request(points[0], points[1], stamps[1], frame_id)
    for xyz, t in zip(points[2:], stamps[2:]):
        extra = plan_request(xyz, xyz, t, frame_id).points[1]
        msg.points.append(extra)
    return msg


def test_parse_task_request():
    msg = task_request()
    assert is_task_request(msg)
    assert not is_task_request(plan_request(WAYPOINTS[0], WAYPOINTS[1], 1.0))
    waypoints, times = parse_task_request(msg, 'world')
    assert_allclose(waypoints, WAYPOINTS, rtol=0, atol=0)
    assert_allclose(times, [1.0, 0.8, 1.2], rtol=1e-12)
    assert parse_task_request(task_request(frame_id=''), 'world')[1] == pytest.approx(times)


@pytest.mark.parametrize('change, match', [
    (lambda m: setattr(m.header, 'frame_id', 'map'), r"plan_request is in frame 'map'"),
    (lambda m: setattr(m.points[0].time_from_start, 'sec', 1), r'points\[0\].time_from_start '
                                                               r'must be 0 s'),
    (lambda m: setattr(m.points[2], 'time_from_start', m.points[1].time_from_start),
     r'points\[2\].time_from_start \(1 s\) must be after points\[1\] \(1 s\)'),
    (lambda m: setattr(m.points[3].time_from_start, 'sec', 0),
     r'points\[3\].time_from_start .* must be after points\[2\]'),
    (lambda m: m.points[1].transforms.append(m.points[1].transforms[0]),
     r'points\[1\] must hold one transform'),
    (lambda m: setattr(m.points[2].transforms[0].translation, 'x', float('nan')),
     r'plan_request points\[2\] must be finite'),
])
def test_bad_task_requests(change, match):
    msg = task_request()
    change(msg)
    with pytest.raises(ValueError, match=match):
        parse_task_request(msg, 'world')


def test_too_few_points():
    with pytest.raises(ValueError, match=r'at least 2 points'):
        parse_task_request(MultiDOFJointTrajectory(), 'world')


@pytest.fixture(scope='module')
def task():
    waypoints, times = parse_task_request(task_request(), 'world')
    result = plan_task(waypoints, times, time_budget=20.0)
    assert result.success, result.message
    return result


def test_task_values(task):
    values = task_values(task)
    assert values['moves'] == 3 and values['mode'] == 'balanced'
    assert values['objective'] == task.objective
    assert sum(values['move_objective']) == pytest.approx(values['objective'], rel=1e-12)
    assert sum(values['move_objective_unbalanced']) == pytest.approx(
        values['objective_unbalanced'], rel=1e-12)
    assert sum(values['move_objective_per_move_optimal']) == pytest.approx(
        values['objective_per_move_optimal'], rel=1e-12)
    assert values['final_time'] == pytest.approx(3.0)
    assert values['reduction_percent'] == pytest.approx(
        100 * (1 - task.objective / task.objective_unbalanced))
    # every value survives the status formatting
    status = messages.plan_status(Header(), 'OK', describe_task(task), values)
    text = {kv.key: kv.value for kv in status.status[0].values}
    assert float(text['objective']) == task.objective
    assert len(messages_floats(text['move_objective'])) == 3
    assert 'task of 3 moves' in status.status[0].message


def messages_floats(text):
    import json
    return [float(v) for v in json.loads(text)]


def test_trajectory_messages_of_a_task(task):
    trajectory = task.sample_rate(100.0)
    header = Header(frame_id='world')
    pulley = messages.pulley_trajectory(header, trajectory)
    ee = messages.end_effector_trajectory(header, trajectory)
    t = np.array([messages.to_seconds(p.time_from_start) for p in pulley.points])
    assert len(pulley.points) == 301 and np.all(np.diff(t) > 0)
    for stamp, X in zip(STAMPS, WAYPOINTS):
        i = int(np.argmin(np.abs(t - stamp)))
        assert t[i] == pytest.approx(stamp, abs=1e-9)
        translation = ee.points[i].transforms[0].translation
        assert_allclose([translation.x, translation.y, translation.z], X, atol=1e-9)
        linear = ee.points[i].velocities[0].linear
        assert [linear.x, linear.y, linear.z] == [0.0, 0.0, 0.0]
        assert list(pulley.points[i].velocities) == [0.0, 0.0, 0.0]
    # a waypoint's point is the end of the move that arrives there (the torque jumps at a
    # rest point: the next move starts with other accelerations)
    effort = np.array([p.effort for p in pulley.points]).T
    for k, move in enumerate(task.moves):
        inside = ((t > STAMPS[k]) | (k == 0)) & (t <= STAMPS[k + 1] + 1e-9)
        assert_allclose(effort[:, inside], move.evaluate(t[inside] - STAMPS[k]).tau,
                        rtol=1e-9, atol=1e-9)
    markers = messages.plan_markers(header, task, trajectory)
    assert len(markers.markers[3].points) == 301
