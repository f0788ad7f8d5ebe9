"""
The planner and the simulator node together over DDS: measured state, replanning in motion.

The installed ``cable-balance-sim`` (the MuJoCo robot, its drivers executing
``/cable_balance_planner/pulley_trajectory`` as joint_trajectory_controller would,
publishing ``/joint_states``) and the installed planner with ``start_source:=measured``, in
mode fixed with the counterweights the simulator mounts (`MASSES`): a plan in motion
cannot change the masses on the cables. All run on the simulated time (the simulator publishes
``/clock``; the planner and the test node have ``use_sim_time``): under load the simulation
runs behind the wall clock, and its joint states would look stale against it. A test node
here sends the goals and reads both nodes.
"""

import inspect
import itertools
import os
import time

from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import paper_robot
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from planner_client import check_installed_copy, goal_pose, NodeProcess, PlannerClient
from planner_client import rclpy_context, ROOT
import pytest
from rclpy.parameter import Parameter

pytest.importorskip('mujoco')
sim_client = pytest.importorskip('sim_client')
from ideal_drivers import Commanded, goal_walk, goals_in_motion, splice_jumps  # noqa: E402, I100

pytestmark = pytest.mark.skipif('start_velocity' not in inspect.signature(plan).parameters,
                                reason='plan() has no start_velocity yet')
ROBOT = paper_robot()
PATH1 = (np.array([0.5, -0.3, 1.1]), np.array([-0.1, 0.45, 0.3]))
NEW_GOAL = np.array([0.2, 0.1, 0.6])
# m: the executed end point against the goal (the simulator's drivers hold it with PD
# feedback; its cables stretch under load)
TRACKING = 2e-3
# kg: the counterweights mounted on the simulated robot and planned with (about Path 1's
# balanced ones): the cables stay well taut in fast motions
MASSES = [1.5, 3.0, 2.0]
MARGIN = 0.4            # s: replan_margin, generous for a loaded, shared 2-core machine


@pytest.fixture(scope='module')
def nodes():
    """(PlannerClient, SimClient) sharing one executor; the simulator at Path 1's start."""
    check_installed_copy()
    config = os.path.join(ROOT, 'config', 'robot.yaml')
    masses = f'counterweights:={MASSES}'
    sim_process = sim_client.start_sim('--params-file', config, '-p', 'publish_clock:=true',
                                       '-p', masses)
    planner = NodeProcess('--params-file', config, '-p', 'use_sim_time:=true',
                          '-p', 'record:=false', '-p', 'compare:=false', '-p', 'mode:=fixed',
                          '-p', masses, '-p', 'start_source:=measured',
                          '-p', f'replan_margin:={MARGIN}', '-p', 'queue_size:=40')
    with rclpy_context() as context:
        client, sim = PlannerClient(context), sim_client.SimClient(context)
        client.node.set_parameters([Parameter('use_sim_time', value=True)])
        sim.executor.remove_node(sim.node)
        client.executor.add_node(sim.node)
        sim.spin_until = client.spin_until
        try:
            assert sim.wait_ready(), sim_process.output()
            assert client.wait_ready(), planner.output()
            wait_for_the_state(client)
            yield client, sim
        finally:
            client.destroy()
            sim.node.destroy_node()
            planner.stop()
            sim_process.stop()


def wait_for_the_state(client, timeout=60.0):
    """Wait until the planner has the simulator's joint states (DDS discovery, under load)."""
    deadline = time.monotonic() + timeout
    while True:
        reply = client.send('goal_pose', goal_pose(PATH1[0]))
        if reply.level == 'OK' or time.monotonic() > deadline:
            break
        assert reply.status.message.startswith(('no measured state', 'stale measured state')), \
            reply.status.message
        client.spin_for(0.5)
    assert reply.level == 'OK', reply.status.message
    wait_motion_end(client, 0.0)


def move_robot(sim, X, moves=itertools.count(1)):
    """
    Put the simulated robot at X at rest (parameter initial_position) and let it settle.

    Each call sets a value of its own (X raised by a micrometre per call): the simulator
    moves the robot only when the parameter changes.
    """
    after = len(sim.status)
    target = np.asarray(X, dtype=float) + [0.0, 0.0, 1e-6 * next(moves)]
    assert all(r.successful for r in sim.set_parameters({'initial_position': list(target)}))
    sim.wait_status('state set', after)
    sim.spin_until(lambda: False, 0.5)


def pose(sim):
    p = sim.poses[-1].pose.position
    return np.array([p.x, p.y, p.z])


def trajectories(client):
    """Return the received pulley trajectories as the drivers command them."""
    return [Commanded.of(msg, 0) for msg in client.received['pulley_trajectory']]


def wait_motion_end(client, extra=1.0):
    """Spin until the last published trajectory has ended, then `extra` s more."""
    last = trajectories(client)[-1]
    end = last.start_ns + int(last.t_ns[-1])
    client.spin_until(lambda: client.node.get_clock().now().nanoseconds > end, 30.0)
    client.spin_for(extra)


def test_a_robot_moved_away_is_planned_from_where_it_is(nodes):
    client, sim = nodes
    X = np.array([-0.2, 0.1, 0.8])
    move_robot(sim, X)
    reply = client.send('goal_pose', goal_pose(PATH1[0]))
    assert reply.level == 'OK', reply.status.message
    assert reply.values['start_source'] == 'measured'
    point = reply.outputs['end_effector_trajectory'].points[0].transforms[0].translation
    np.testing.assert_allclose([point.x, point.y, point.z], X, atol=1e-3)   # cable stretch
    wait_motion_end(client)
    np.testing.assert_allclose(pose(sim), PATH1[0], atol=TRACKING)


def test_path_1_with_a_new_goal_at_0_4_s_reaches_it_at_rest(nodes):
    client, sim = nodes
    move_robot(sim, PATH1[0])
    events = len(sim.status)
    first = client.send('goal_pose', goal_pose(PATH1[1]))
    assert first.level == 'OK', first.status.message
    start = trajectories(client)[-1].start_ns
    assert client.spin_until(
        lambda: client.node.get_clock().now().nanoseconds >= start + 400_000_000, 10.0)
    second = client.send('goal_pose', goal_pose(NEW_GOAL))
    assert second.level == 'OK', second.status.message
    assert second.values['start_source'] == 'splice'
    old, new = trajectories(client)[-2:]
    assert 0.4e9 + MARGIN * 1e9 <= new.start_ns - old.start_ns < 1e9
    ((angle_jump, rate_jump),) = splice_jumps([old, new])
    assert angle_jump < 1e-6 and rate_jump < 1e-6, (angle_jump, rate_jump)
    assert np.max(np.abs(new.velocities[0])) > 1.0          # rad/s: spliced in full motion
    wait_motion_end(client)
    np.testing.assert_allclose(pose(sim), NEW_GOAL, atol=TRACKING)
    np.testing.assert_allclose(sim.joint_states[-1].velocity, 0.0, atol=1e-3)
    # no cable goes slack in the new motion
    slack = [(s.message, {kv.key: kv.value for kv in s.values}) for a in sim.status[events:]
             for s in a.status if s.message.endswith(' slack')]
    assert not [m for m, v in slack if float(v['time']) * 1e9 > new.start_ns], slack


def test_goals_at_10_hz_for_3_s_are_all_spliced(nodes):
    client, sim = nodes
    move_robot(sim, PATH1[0])
    goals = goal_walk(ROBOT, PATH1[0], 31, seed=5)
    before_trajectories = len(client.received['pulley_trajectory'])
    first = client.send('goal_pose', goal_pose(goals[0]))
    assert first.level == 'OK', first.status.message
    replies = goals_in_motion(client, goals[1:])
    assert len(replies) >= len(goals) - 1
    for request_id, (status, values) in sorted(replies.items()):
        assert status.level == DiagnosticStatus.OK, f'request {request_id}: {status.message}'
        assert values['start_source'] == 'splice', f'request {request_id}: not in motion'
    commanded = trajectories(client)[before_trajectories:]
    assert len(commanded) == len(goals)
    jumps = np.array(splice_jumps(commanded))
    assert np.max(jumps[:, 0]) < 1e-6 and np.max(jumps[:, 1]) < 1e-6, jumps.max(axis=0)
    wait_motion_end(client)
    np.testing.assert_allclose(pose(sim), goals[-1], atol=TRACKING)
