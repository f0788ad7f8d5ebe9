"""
The measured state and the splice of a plan in motion, without a ROS graph.

`ros.measured_state`: joint-state messages to pulley angles and rates (names, counts,
velocities), the age and consistency checks; `ros.replanning`: the splice point of a
published plan (a sample of it at or after now + replan_margin), the start of a goal for
each start_source, the plan_request start velocity.
"""

from builtin_interfaces.msg import Time
from cable_balance_planner import plan
from cable_balance_planner.core.model.kinematics import angles_and_jacobian
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.ros import messages
from cable_balance_planner.ros.measured_state import MeasuredState, pulley_state, uses_measured
from cable_balance_planner.ros.replanning import goal_start, plan_arguments, PublishedPlan
from cable_balance_planner.ros.replanning import request_start_velocity, splice_point, Start
from cable_balance_planner.ros.requests import parse_task
from geometry_msgs.msg import Twist, Vector3
import numpy as np
from planner_client import plan_request
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

ROBOT = paper_robot()
X_M = np.array([0.2, 0.1, 0.7])
S = 1_000_000_000
PARAMS = {'start_source': 'measured', 'state_timeout': 0.5, 'replan_margin': 0.1,
          'frame_id': 'world', 'final_time': 1.0, 'max_moves': 100}


def joint_state(X=X_M, X_dot=(0.0, 0.0, 0.0), stamp_ns=0, names=None):
    """Return a JointState of the paper robot at X moving at X_dot (eq. 5 and its rate)."""
    beta, dbeta_dX = angles_and_jacobian(X, ROBOT)
    msg = JointState(name=names or ['pulley_1', 'pulley_2', 'pulley_3'],
                     position=beta.tolist(), velocity=(dbeta_dX @ X_dot).tolist())
    msg.header.stamp = Time(sec=stamp_ns // S, nanosec=stamp_ns % S)
    return msg


def test_pulley_state_orders_by_name_and_ignores_other_joints():
    msg = joint_state()
    msg.name = ['gripper', 'pulley_3', 'pulley_1', 'pulley_2']
    msg.position = [9.0, 3.0, 1.0, 2.0]
    msg.velocity = [9.0, -3.0, -1.0, -2.0]
    beta, beta_dot = pulley_state(msg, 3)
    assert beta.tolist() == [1.0, 2.0, 3.0] and beta_dot.tolist() == [-1.0, -2.0, -3.0]


@pytest.mark.parametrize('names, positions, velocities, match', [
    (['pulley_1', 'pulley_2'], 2, 2, r'wrong joint names: the robot has 3 cables, joints '
                                     r'pulley_1..pulley_3; missing pulley_3 \(joint state '
                                     r'names: pulley_1, pulley_2\)'),
    (['pulley_1', 'pulley_2', 'pulley_3', 'pulley_4'], 4, 4, 'not of this robot pulley_4'),
    (['pulley_1', 'pulley_1', 'pulley_3'], 3, 3, 'missing pulley_2; repeated pulley_1'),
    (['a', 'b', 'c'], 3, 3, 'missing pulley_1, pulley_2, pulley_3'),
    (['pulley_1', 'pulley_2', 'pulley_3'], 2, 3, 'the joint state has 3 names but 2 positions'),
    (['pulley_1', 'pulley_2', 'pulley_3'], 3, 0, r'3 names but no velocities \(the start '
                                                 r'velocity is unknown\)'),
    (['pulley_1', 'pulley_2', 'pulley_3'], 3, 1, '3 names but 1 velocities'),
])
def test_wrong_joint_states_are_refused(names, positions, velocities, match):
    msg = JointState(name=names, position=[0.0] * positions, velocity=[0.0] * velocities)
    with pytest.raises(ValueError, match=match):
        pulley_state(msg, 3)


def test_start_source():
    assert uses_measured('measured', False) and uses_measured('measured', True)
    assert not uses_measured('auto', False) and uses_measured('auto', True)
    assert not uses_measured('last_goal', True)


def test_measured_state_gives_the_end_effector_state():
    state = MeasuredState('/joint_states')
    X_dot = np.array([0.1, -0.2, 0.05])
    state.on_joint_state(joint_state(X_dot=X_dot, stamp_ns=5 * S), 5 * S + 7)
    X, V = state.end_effector_state(ROBOT, 5 * S + int(0.4 * S), 0.5)
    np.testing.assert_allclose(X, X_M, atol=1e-12)
    np.testing.assert_allclose(V, X_dot, atol=1e-12)


def test_measured_state_refusals():
    state = MeasuredState('/robot/joint_states')
    with pytest.raises(ValueError, match='no measured state: no sensor_msgs/JointState '
                                         'received on /robot/joint_states yet'):
        state.end_effector_state(ROBOT, 0, 0.5)
    state.on_joint_state(joint_state(stamp_ns=5 * S), 9 * S)
    with pytest.raises(ValueError, match='stale measured state: the last joint state on '
                                         '/robot/joint_states is 0.600 s old, more than '
                                         'state_timeout 0.5 s'):
        state.end_effector_state(ROBOT, 5 * S + int(0.6 * S), 0.5)
    state.on_joint_state(joint_state(), 9 * S)               # stamp 0: its arrival counts
    state.end_effector_state(ROBOT, 9 * S + int(0.4 * S), 0.5)
    with pytest.raises(ValueError, match='stale measured state.* 0.600 s old'):
        state.end_effector_state(ROBOT, 9 * S + int(0.6 * S), 0.5)
    short = joint_state()
    short.position = ((ROBOT.L0 - 0.2) / ROBOT.pulley_radius).tolist()   # 0.2 m cables
    state.on_joint_state(short, 9 * S)
    with pytest.raises(ValueError, match='inconsistent measured state on /robot/joint_states: '
                                         'inconsistent pulley angles: no point has'):
        state.end_effector_state(ROBOT, 9 * S, 0.5)
    nan = joint_state()
    nan.velocity = [0.0, float('nan'), 0.0]
    state.on_joint_state(nan, 9 * S)
    with pytest.raises(ValueError, match='inconsistent measured state.*pulley rates must be '
                                         'finite'):
        state.end_effector_state(ROBOT, 9 * S, 0.5)
    state.on_joint_state(joint_state(names=['pulley_1', 'pulley_2', 'x']), 9 * S)
    with pytest.raises(ValueError, match='inconsistent measured state.*wrong joint names'):
        state.end_effector_state(ROBOT, 9 * S, 0.5)
    # consistent lengths of a point below the floor (z < min_height = 0)
    state.on_joint_state(joint_state(X=np.array([0.0, 0.0, -0.2])), 9 * S)
    with pytest.raises(ValueError, match=r'the measured position \(.*, -0.2\) is outside '
                                         'the workspace: z = -0.2 m is below the floor'):
        state.end_effector_state(ROBOT, 9 * S, 0.5)


@pytest.fixture(scope='module')
def published():
    """Path 1 planned here, sampled at 100 Hz and published at t = 10 s."""
    result = plan([0.5, -0.3, 1.1], [-0.1, 0.45, 0.3], 1.0, robot=ROBOT, compare=False)
    assert result.success
    trajectory = result.sample_rate(100.0)
    header = Header(stamp=Time(sec=10))
    return PublishedPlan.of(header, 12 * S, trajectory), trajectory


def test_published_plan_is_as_the_messages_say(published):
    plan_, trajectory = published
    msg = messages.end_effector_trajectory(Header(), trajectory)
    assert plan_.start_ns == 10 * S and plan_.end_ns == 11 * S
    assert plan_.t_ns.tolist() == [p.time_from_start.sec * S + p.time_from_start.nanosec
                                   for p in msg.points]
    v = [[p.velocities[0].linear.x, p.velocities[0].linear.y, p.velocities[0].linear.z]
         for p in msg.points]
    np.testing.assert_array_equal(plan_.X_dot, np.array(v).T)
    assert plan_.executing(11 * S - 1) and not plan_.executing(11 * S)
    # a zero stamp (stamp_policy zero) starts at the publication
    assert PublishedPlan.of(Header(), 12 * S, trajectory).start_ns == 12 * S


@pytest.mark.parametrize('now, margin, index', [
    (10 * S + 250_000_000, 0.1, 35),          # now + margin on a sample
    (10 * S + 250_000_001, 0.1, 36),          # just after one: the next sample
    (10 * S + 200_000_000, 0.0345, 24),
    (9 * S, 0.1, 0),                          # before the start: its first point
    (10 * S + 950_000_000, 0.1, 100),         # after the end: its last point, at rest
])
def test_splice_point_is_the_next_sample(published, now, margin, index):
    plan_, trajectory = published
    start = splice_point(plan_, now, margin)
    assert start.source == 'splice'
    assert start.splice_ns == 10 * S + index * 10_000_000
    np.testing.assert_array_equal(start.position, trajectory.X[:, index])
    np.testing.assert_array_equal(start.velocity, plan_.X_dot[:, index])
    if index == 100:
        assert start.velocity.tolist() == [0.0, 0.0, 0.0]


def test_goal_start_by_source(published):
    plan_, _ = published
    state = MeasuredState('/joint_states')
    last_goal = np.array([0.5, -0.3, 1.1])
    for source in ('auto', 'last_goal'):
        start = goal_start({**PARAMS, 'start_source': source}, ROBOT, last_goal, state,
                           plan_, 10 * S)
        assert start.source == 'last_goal' and start.position.tolist() == last_goal.tolist()
        assert start.velocity.tolist() == [0.0] * 3 and start.splice_ns is None
    with pytest.raises(ValueError, match='no measured state'):
        goal_start(PARAMS, ROBOT, last_goal, state, plan_, 10 * S)
    state.on_joint_state(joint_state(stamp_ns=20 * S), 20 * S)
    start = goal_start({**PARAMS, 'start_source': 'auto'}, ROBOT, last_goal, state, plan_,
                       20 * S)                                  # the plan has ended
    assert start.source == 'measured' and start.splice_ns is None
    np.testing.assert_allclose(start.position, X_M, atol=1e-12)
    assert goal_start({**PARAMS, 'start_source': 'last_goal'}, ROBOT, last_goal, state,
                      plan_, 20 * S).source == 'last_goal'
    # executing: the splice, if the measured state is fresh
    state.on_joint_state(joint_state(stamp_ns=10 * S), 10 * S)
    start = goal_start(PARAMS, ROBOT, last_goal, state, plan_, 10 * S + 300_000_000)
    assert start.source == 'splice' and start.splice_ns == 10 * S + 400_000_000
    with pytest.raises(ValueError, match='stale measured state'):
        goal_start(PARAMS, ROBOT, last_goal, state, plan_, 10 * S + 600_000_000)


def test_plan_arguments():
    from cable_balance_planner.core.indirect.bvp import SolverOptions
    options = SolverOptions()
    rest = plan_arguments(Start(X_M, np.zeros(3), 'measured'), options)
    assert rest == options.__dict__                     # a rest start is today's call
    moving = plan_arguments(Start(X_M, np.array([0.0, 0.1, 0.0]), 'splice', 2 * S), options)
    assert moving.pop('start_velocity').tolist() == [0.0, 0.1, 0.0]
    assert moving == options.__dict__


def request_with_velocity(velocity, points=2):
    msg = plan_request((0.5, -0.3, 1.1), (0.1, 0.2, 0.5), 1.0)
    if points == 3:
        extra = plan_request((0.1, 0.2, 0.5), (0.0, 0.0, 0.6), 2.0).points[1]
        msg.points.append(extra)
    if velocity is not None:
        msg.points[0].velocities = [Twist(linear=Vector3(x=velocity[0], y=velocity[1],
                                                         z=velocity[2]))]
    return msg


def test_plan_request_start_velocity():
    assert request_start_velocity(request_with_velocity(None)).tolist() == [0.0] * 3
    assert request_start_velocity(request_with_velocity((0.1, -0.2, 0.3))).tolist() == \
        [0.1, -0.2, 0.3]
    task = parse_task('plan_request', request_with_velocity((0.1, -0.2, 0.3)), PARAMS)
    assert task.start_velocity == (0.1, -0.2, 0.3)
    assert parse_task('plan_request', request_with_velocity(None),
                      PARAMS).start_velocity == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r'start velocity points\[0\].velocities\[0\].linear '
                                         r'must be finite, got \(0, nan, 0\)'):
        parse_task('plan_request', request_with_velocity((0.0, float('nan'), 0.0)), PARAMS)
    parse_task('plan_request', request_with_velocity((0.0, 0.0, 0.0), points=3), PARAMS)
    with pytest.raises(ValueError, match='a task .* starts at rest'):
        parse_task('plan_request', request_with_velocity((0.1, 0.0, 0.0), points=3), PARAMS)
