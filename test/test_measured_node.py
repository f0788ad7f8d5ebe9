"""
The planner node plans from the measured state and replans in motion, across DDS.

The installed node runs as a process; a test node here publishes ``/joint_states`` as motor
drivers would (joints pulley_1..3, angles and rates of a chosen end-effector state, eq. 5
written with the test's own NumPy model), sends goals and reads every output.

The first test relies on running first in this module: it sends goals before any joint
state has been published.
"""

import inspect
import math

from builtin_interfaces.msg import Time
from cable_balance_planner import plan
from geometry_msgs.msg import Twist, Vector3
import numpy as np
from numpy_model import lengths_jacobian
from planner_client import check_installed_copy, goal_pose, NodeProcess, PLAN_OUTPUTS
from planner_client import plan_request, PlannerClient, rclpy_context
import pytest
from sensor_msgs.msg import JointState

from test_node import parameters, stamp_ns

START = (0.5, -0.3, 1.1)            # start_position: the paper's Path 1 start
X_M = np.array([0.2, 0.1, 0.7])     # where the test's robot is
GOAL, OTHER = (-0.1, 0.45, 0.3), (0.1, -0.2, 0.9)
R = 0.03                            # the paper's pulley radius
P = np.array([[-1.0, -math.sqrt(3) / 3, 1.5], [1.0, -math.sqrt(3) / 3, 1.5],
              [0.0, 2 * math.sqrt(3) / 3, 1.5]])          # eq. (1), a = 2 m, h = 1.5 m
HAS_START_VELOCITY = 'start_velocity' in inspect.signature(plan).parameters


def angles(X, X_dot=np.zeros(3)):
    """Pulley angles beta = (|P_i| - |X - P_i|) / r and rates -(1/r) J X_dot, eqs. (2)-(5)."""
    L, J = lengths_jacobian(np.asarray(X, dtype=float), P)
    return (np.linalg.norm(P, axis=1) - L) / R, -J @ np.asarray(X_dot, dtype=float) / R


class Drivers:
    """Publish a JointState on /joint_states every 20 ms while the client spins."""

    def __init__(self, client):
        self.client = client
        self.pub = client.node.create_publisher(JointState, '/joint_states', 10)
        self.msg, self.stamp = None, None
        self.timer = client.node.create_timer(0.02, self._tick)

    def hold(self, X=X_M, X_dot=np.zeros(3), names=('pulley_1', 'pulley_2', 'pulley_3'),
             beta=None, stamp=None):
        """Publish this state from now on (stamped now, or always `stamp`, a Time)."""
        b, b_dot = angles(X, X_dot)
        self.msg = JointState(name=list(names), position=list(b if beta is None else beta),
                              velocity=list(b_dot))
        self.stamp = stamp
        self.client.spin_for(0.3)           # the node has the new state

    def stop(self):
        self.msg = None

    def _tick(self):
        if self.msg is not None:
            self.msg.header.stamp = self.stamp or self.client.node.get_clock().now().to_msg()
            self.pub.publish(self.msg)


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


@pytest.fixture(scope='module')
def planner():
    process = NodeProcess('-p', 'record:=false', '-p', 'compare:=false')
    yield process
    process.stop()


@pytest.fixture(scope='module')
def client(context, planner):
    c = PlannerClient(context)
    assert c.wait_ready(), 'planner node not connected:\n' + planner.output()
    yield c
    c.destroy()


@pytest.fixture(scope='module')
def drivers(client):
    d = Drivers(client)
    yield d
    d.stop()


def refused(client, match):
    """Send a goal; assert an ERROR status matching `match` and no plan output."""
    before = {name: len(client.received[name]) for name in PLAN_OUTPUTS}
    reply = client.send('goal_pose', goal_pose(GOAL))
    assert reply.level == 'ERROR', reply.status.message
    assert match in reply.status.message, reply.status.message
    client.spin_for(0.5)
    assert {name: len(client.received[name]) for name in PLAN_OUTPUTS} == before
    return reply


def planned(client, goal=GOAL, wait=True):
    """Send a goal; assert it was planned; wait until its motion is over (with `wait`)."""
    reply = client.send('goal_pose', goal_pose(goal))
    assert reply.level == 'OK', reply.status.message
    if wait:
        end = stamp_ns(reply.header) + 1_000_000_000        # final_time 1 s
        client.spin_until(lambda: client.node.get_clock().now().nanoseconds > end, 5.0)
    return reply


def first_point(reply):
    """Position and velocity of the first end-effector point of a plan."""
    point = reply.outputs['end_effector_trajectory'].points[0]
    t, v = point.transforms[0].translation, point.velocities[0].linear
    return np.array([t.x, t.y, t.z]), np.array([v.x, v.y, v.z])


def test_auto_uses_the_measured_state_once_one_has_arrived(client, drivers):
    assert client.get_parameters('start_source') == {'start_source': 'auto'}
    reply = planned(client)                             # no joint state yet: the last goal
    assert reply.values['start_source'] == 'last_goal'
    np.testing.assert_allclose(first_point(reply)[0], START, atol=1e-12)
    with parameters(client, {'start_source': 'measured'}):
        refused(client, 'no measured state: no sensor_msgs/JointState received on '
                        '/joint_states yet')
    drivers.hold()
    reply = planned(client)
    assert reply.values['start_source'] == 'measured'
    position, velocity = first_point(reply)
    np.testing.assert_allclose(position, X_M, atol=1e-9)
    assert velocity.tolist() == [0.0, 0.0, 0.0]
    pulley = reply.outputs['pulley_trajectory'].points[0]
    np.testing.assert_allclose(pulley.positions, angles(X_M)[0], atol=1e-8)
    # the drivers fall silent: auto does not fall back to the last goal
    drivers.stop()
    client.spin_for(0.6)
    refused(client, 'stale measured state: the last joint state on /joint_states is')


def test_last_goal_ignores_the_measured_state(client, drivers):
    drivers.hold()
    with parameters(client, {'start_source': 'last_goal'}):
        np.testing.assert_allclose(first_point(planned(client, OTHER))[0], GOAL, atol=1e-12)
        np.testing.assert_allclose(first_point(planned(client, GOAL))[0], OTHER, atol=1e-12)


def test_a_robot_moved_away_is_planned_from_where_it_is(client, drivers):
    with parameters(client, {'start_source': 'measured'}):
        for X in (X_M, np.array([-0.3, 0.2, 0.5])):
            drivers.hold(X=X)
            reply = planned(client)
            np.testing.assert_allclose(first_point(reply)[0], X, atol=1e-9)
            result = plan(X, GOAL, 1.0, compare=False)
            assert float(reply.values['objective']) == pytest.approx(result.objective,
                                                                     rel=1e-6)


@pytest.mark.parametrize('state, match', [
    ({'stamp': Time(sec=1)}, 'stale measured state: the last joint state on /joint_states is'),
    ({'beta': (np.linalg.norm(P, axis=1) - 0.2) / R},
     'inconsistent measured state on /joint_states: inconsistent pulley angles: no point has '
     'cable lengths [0.2, 0.2, 0.2] m'),
    ({'beta': [0.0, math.nan, 0.0]},
     'inconsistent measured state on /joint_states: pulley angles must be finite'),
    ({'names': ('pulley_1', 'pulley_2', 'pulley_4')},
     'wrong joint names: the robot has 3 cables, joints pulley_1..pulley_3; missing pulley_3; '
     'not of this robot pulley_4'),
    ({'X': (0.0, 0.0, -0.3)}, '-0.3) is outside the workspace: z = -0.3 m is below the floor'),
])
def test_a_bad_measured_state_gets_an_error_and_publishes_nothing(client, drivers, state,
                                                                  match):
    with parameters(client, {'start_source': 'measured'}):
        drivers.hold(**state)
        refused(client, match)
        drivers.hold()                      # and the node serves on
        planned(client)


@pytest.mark.skipif(not HAS_START_VELOCITY, reason='plan() has no start_velocity yet')
def test_a_goal_in_motion_is_spliced_into_the_executing_trajectory(client, drivers):
    drivers.hold()
    with parameters(client, {'start_source': 'measured', 'replan_margin': 0.2}):
        first = planned(client, GOAL, wait=False)
        second = planned(client, OTHER, wait=False)
        assert second.values['start_source'] == 'splice', second.status.message
        old = first.outputs['end_effector_trajectory']
        new = second.outputs['end_effector_trajectory']
        offset = stamp_ns(second.header) - stamp_ns(first.header)
        times = [p.time_from_start.sec * 10 ** 9 + p.time_from_start.nanosec
                 for p in old.points]
        assert offset in times[1:-1], 'the splice is not on an inner sample of the old plan'
        k = times.index(offset)
        for old_msg, new_msg in ((old, new), (first.outputs['pulley_trajectory'],
                                              second.outputs['pulley_trajectory'])):
            assert stamp_ns(new_msg.header) == stamp_ns(second.header)
            a, b = _state(old_msg.points[k]), _state(new_msg.points[0])
            np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-6)
            np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-6)
        assert np.linalg.norm(_state(old.points[k])[1]) > 0.1      # really in motion
        np.testing.assert_allclose(_state(new.points[-1])[0], OTHER, atol=1e-9)


def _state(point):
    """(position, velocity) of a JointTrajectoryPoint or MultiDOFJointTrajectoryPoint."""
    if hasattr(point, 'transforms'):
        t, v = point.transforms[0].translation, point.velocities[0].linear
        return np.array([t.x, t.y, t.z]), np.array([v.x, v.y, v.z])
    return np.array(point.positions), np.array(point.velocities)


@pytest.mark.skipif(not HAS_START_VELOCITY, reason='plan() has no start_velocity yet')
def test_plan_request_start_velocity_is_its_first_point_velocity(client, drivers):
    """points[0].velocities[0].linear: the plan starts there, at that velocity."""
    drivers.hold()          # the measured state does not move a plan_request's start
    v0 = np.array([0.1, 0.05, -0.08])
    msg = plan_request(START, GOAL, 1.0)
    msg.points[0].velocities = [Twist(linear=Vector3(x=v0[0], y=v0[1], z=v0[2]))]
    reply = client.send('plan_request', msg)
    assert reply.level == 'OK', reply.status.message
    assert reply.values['start_source'] == 'request'
    position, velocity = first_point(reply)
    np.testing.assert_allclose(position, START, atol=1e-12)
    np.testing.assert_allclose(velocity, v0, atol=1e-9)
    reference = plan(START, GOAL, 1.0, start_velocity=v0, compare=False)
    assert float(reply.values['objective']) == pytest.approx(reference.objective, rel=1e-6)
    pulley = reply.outputs['pulley_trajectory'].points[0]
    np.testing.assert_allclose(pulley.velocities, angles(START, v0)[1], atol=1e-8)
