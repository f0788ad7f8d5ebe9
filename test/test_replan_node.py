"""
Replanning in motion across DDS: goals at 10 Hz, each spliced into the executing trajectory.

The installed node runs with ``start_source:=measured``; the drivers are `IdealDrivers`
(``/joint_states`` is the state that joint_trajectory_controller would command from the
published ``~/pulley_trajectory``: a newer trajectory replaces the rest of the current one
at its stamp, Hermite interpolation between points). Every goal arrives while a trajectory
executes, so every one is planned from the executing plan's state at its splice time.
"""

import inspect

from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import paper_robot
from diagnostic_msgs.msg import DiagnosticStatus
from ideal_drivers import goal_walk, goals_in_motion, IdealDrivers, splice_jumps
import numpy as np
from numpy_model import lengths_jacobian
from planner_client import check_installed_copy, goal_pose, NodeProcess, PlannerClient
from planner_client import rclpy_context
import pytest

ROBOT = paper_robot()
START = np.array([0.5, -0.3, 1.1])
MARGIN = 0.4            # s: replan_margin, generous for a loaded, shared 2-core machine
# Goals are served one after the other: on a loaded machine they may come faster than the
# node plans them, and wait (each is planned from the state at its own serve time).
pytestmark = pytest.mark.skipif('start_velocity' not in inspect.signature(plan).parameters,
                                reason='plan() has no start_velocity yet')


def angles(X):
    """Return the pulley angles beta = (|P_i| - |X - P_i|) / r, eqs. (2), (5)."""
    L, _ = lengths_jacobian(np.asarray(X, dtype=float), ROBOT.P)
    return (np.linalg.norm(ROBOT.P, axis=1) - L) / ROBOT.pulley_radius


@pytest.fixture(scope='module')
def client():
    check_installed_copy()
    process = NodeProcess('-p', 'record:=false', '-p', 'compare:=false',
                          '-p', 'start_source:=measured', '-p', f'replan_margin:={MARGIN}',
                          '-p', 'queue_size:=40')
    with rclpy_context() as context:
        c = PlannerClient(context)
        c.drivers = IdealDrivers(c.node, angles(START))
        assert c.wait_ready(), 'planner node not connected:\n' + process.output()
        c.spin_for(0.5)
        yield c
        c.destroy()
    process.stop()


def test_goals_at_10_hz_are_all_spliced_without_a_jump(client):
    goals = goal_walk(ROBOT, START, 31, seed=3)
    first = client.send('goal_pose', goal_pose(goals[0]))
    assert first.level == 'OK' and first.values['start_source'] == 'measured', \
        first.status.message
    first_id = client.sent + 1
    replies = goals_in_motion(client, goals[1:])
    assert len(replies) >= len(goals) - 1
    for request_id in range(first_id, first_id + len(goals) - 1):
        status, values = replies[request_id]
        assert status.level == DiagnosticStatus.OK, f'request {request_id}: {status.message}'
        assert values['start_source'] == 'splice', f'request {request_id}: not in motion'
    client.spin_for(1.5)                               # the last motion ends
    trajectories = client.drivers.trajectories
    assert len(trajectories) == len(goals)
    jumps = np.array(splice_jumps(trajectories))
    assert np.max(jumps[:, 0]) < 1e-6 and np.max(jumps[:, 1]) < 1e-6, jumps.max(axis=0)
    # the motion really was under way at every splice, and it ends at the last goal at rest
    speeds = [np.max(np.abs(t.velocities[0])) for t in trajectories[1:]]
    assert min(speeds) > 1e-3
    beta, beta_dot = client.drivers.commanded(client.node.get_clock().now().nanoseconds)
    np.testing.assert_allclose(beta, angles(goals[-1]), atol=1e-7)
    assert beta_dot.tolist() == [0.0] * ROBOT.n_cables
