"""
The simulator node over DDS: joint states at rest, a planned trajectory executed, refusals.

The installed ``cable-balance-sim`` runs with config/robot.yaml (the paper robot, no
counterweights, start_position as its initial position). References: the paper's
kinematics and statics (numpy_model.py) for the state at rest, and the plan itself for the
executed motion.
"""

import os
import subprocess

from builtin_interfaces.msg import Duration
from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import RobotParameters
from cable_balance_planner.ros.messages import pulley_trajectory
import numpy as np
import numpy_model
from planner_client import check_installed_copy, executable, rclpy_context, ROOT
import pytest
from sim_client import SIM_EXECUTABLE, SimClient, start_sim
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
ROBOT = RobotParameters()


def stamp(msg):
    """Return the header stamp of `msg`, s."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def angles(X):
    """Return the pulley angles beta at X, eq. (5), shape (3,)."""
    return (ROBOT.L0 - np.linalg.norm(np.asarray(X) - ROBOT.P, axis=1)) / ROBOT.pulley_radius


@pytest.fixture(scope='module')
def sim():
    check_installed_copy()
    # 50 Hz: a test client on a loaded machine keeps up with the stream
    process = start_sim('--params-file', os.path.join(ROOT, 'config', 'robot.yaml'),
                        '-p', 'rate:=50.0')
    with rclpy_context() as context:
        client = SimClient(context)
        try:
            assert client.wait_ready(), process.output()
            yield client
        finally:
            client.destroy()
            assert process.stop() == 0, process.output()


def test_the_robot_rests_at_the_start_position_and_publishes_its_state(sim):
    assert sim.spin_until(lambda: len(sim.joint_states) >= 20 and len(sim.poses) >= 20
                          and len(sim.tensions) >= 20, 60.0)
    joints = sim.joint_states[-1]
    assert list(joints.name) == ['pulley_1', 'pulley_2', 'pulley_3']
    np.testing.assert_allclose(joints.position, angles(PATH1[0]), atol=1e-5)
    np.testing.assert_allclose(joints.velocity, 0.0, atol=1e-4)
    # the drivers hold it with the statics of eq. (18), and the cables carry eq. (15)
    _, _, G_t, J = numpy_model.matrices(np.array(PATH1[0]), np.zeros(3), np.zeros(3), ROBOT)
    tau = -np.linalg.solve(J.T, G_t)
    np.testing.assert_allclose(joints.effort, tau, rtol=1e-3)
    np.testing.assert_allclose(sim.tensions[-1].data, tau / ROBOT.pulley_radius, rtol=1e-3)
    pose = sim.poses[-1]
    assert pose.header.frame_id == 'world'
    position = pose.pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], PATH1[0], atol=1e-6)
    assert stamp(joints) > stamp(sim.joint_states[-20])


def test_a_planned_trajectory_is_executed(sim):
    """Unbalanced Path 1 (the file mounts no counterweights), stamp 0: it starts on receipt."""
    result = plan(*PATH1, mode='fixed', compare=False)
    assert result.success, result.message
    before = len(sim.status)
    sim.trajectory_pub.publish(pulley_trajectory(Header(frame_id='world'),
                                                 result.sample_rate(100.0)))
    level, _, values = sim.wait_status('trajectory accepted', before)
    assert level == 'OK' and values['points'] == '101'
    start = float(values['start'])
    assert sim.spin_until(lambda: stamp(sim.poses[-1]) > start + 1.3, 60.0)
    motion = [p for p in sim.poses if start <= stamp(p) <= start + 1.0]
    assert len(motion) >= 5         # 200 Hz nominal; fewer on a loaded machine
    t = np.array([stamp(p) - start for p in motion])
    X = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in motion])
    error = np.linalg.norm(X - result.evaluate(t).X.T, axis=1)
    assert np.max(error) < 1e-3, np.max(error)
    final = sim.poses[-1].pose.position
    assert np.linalg.norm(np.array([final.x, final.y, final.z]) - PATH1[1]) < 1e-3
    joints = [j for j in sim.joint_states if start <= stamp(j) <= start + 1.0]
    beta = np.array([j.position for j in joints])
    planned = result.evaluate(np.array([stamp(j) - start for j in joints])).beta.T
    assert np.max(np.abs(beta - planned)) < 1e-3 / ROBOT.pulley_radius
    assert sim.find_status('cable', before) is None        # no cable went slack


def bad_trajectory(names=('pulley_1', 'pulley_2', 'pulley_3'), times=(0.0, 0.5)):
    msg = JointTrajectory(joint_names=list(names))
    for t in times:
        msg.points.append(JointTrajectoryPoint(
            positions=list(angles(PATH1[0])),
            time_from_start=Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9)))))
    return msg


@pytest.mark.parametrize('msg, reason', [
    (bad_trajectory(names=('cable_1', 'cable_2', 'cable_3')),
     'joint names must be pulley_1, pulley_2, pulley_3'),
    (bad_trajectory(names=('pulley_1', 'pulley_2')), 'joint names must be'),
    (bad_trajectory(times=(0.5, 0.5)), 'strictly increasing'),
])
def test_a_bad_trajectory_is_refused_with_the_reason_and_the_node_goes_on(sim, msg, reason):
    before, states = len(sim.status), len(sim.joint_states)
    sim.trajectory_pub.publish(msg)
    level, message, _ = sim.wait_status('trajectory refused', before)
    assert level == 'ERROR' and reason in message
    assert sim.spin_until(lambda: len(sim.joint_states) > states + 10, 30.0)


def test_setting_the_initial_position_moves_the_robot_there(sim):
    target = [0.1, 0.2, 0.6]
    before = len(sim.status)
    assert all(r.successful for r in sim.set_parameters({'initial_position': target}))
    sim.wait_status('state set', before)
    moved = next(stamp(a) for a in sim.status[before:] if a.status[0].message == 'state set')
    assert sim.spin_until(lambda: stamp(sim.poses[-1]) > moved + 0.05
                          and stamp(sim.joint_states[-1]) > moved + 0.05, 60.0)
    position = sim.poses[-1].pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], target, atol=1e-5)
    np.testing.assert_allclose(sim.joint_states[-1].position, angles(target), atol=1e-4)
    bad = sim.set_parameters({'initial_position': [5.0, 0.0, 0.5]})
    assert not bad[0].successful and 'initial_position' in bad[0].reason


def test_help_and_bad_parameters_are_one_line_answers():
    command = executable(SIM_EXECUTABLE)
    shown = subprocess.run([command, '--help'], capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0 and 'cable_robot_sim' in shown.stdout
    assert 'initial_position' in shown.stdout and 'trajectory_topic' in shown.stdout
    for args, text in ((['-p', 'rate:=-1.0'], 'rate must be finite and > 0'),
                       (['--params-file', '/nonexistent.yaml'], 'cannot read config')):
        run = subprocess.run([command, '--ros-args', *args], capture_output=True, text=True,
                             timeout=60)
        assert run.returncode == 2, run.stderr
        assert text in run.stderr and 'Traceback' not in run.stderr, run.stderr


def test_a_later_stamp_starts_then_in_the_simulators_time(sim):
    """
    Stamped 5 s after the simulator's time: due exactly then.

    The simulator's time comes from the stamp of its 'state set' status (the joint states
    a test client has taken may lag on a loaded machine). The module's last test: the
    queued trajectory disturbs no other.
    """
    before = len(sim.status)
    assert all(r.successful for r in sim.set_parameters({'initial_position': [0.0, 0.0, 0.8]}))
    sim.wait_status('state set', before)
    now = next(stamp(a) for a in sim.status[before:] if a.status[0].message == 'state set')
    msg = bad_trajectory(times=(0.0, 0.5))
    seconds = now + 5.0
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(seconds), int(round(seconds % 1 * 1e9))
    before = len(sim.status)
    sim.trajectory_pub.publish(msg)
    level, message, values = sim.wait_status('trajectory', before)
    assert level == 'OK', message
    assert abs(float(values['start']) - seconds) < 1e-6
