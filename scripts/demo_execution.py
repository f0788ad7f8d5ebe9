"""
The main job's execution half: run the planner's plan in the simulator node and compare.

Used by ``scripts/demo_path1.py`` after the plan (not a script of its own). `execute_plan`
starts ``cable-balance-sim`` with ``config/robot.yaml``, the plan's counterweights and the
plan's start as ``initial_position``, records the simulator's ``/joint_states``,
``/cable_robot_sim/end_effector_pose`` and ``/cable_robot_sim/cable_tensions`` and hands it
the planner's latched ``~/pulley_trajectory`` (relayed unchanged on `RELAY_TOPIC`, the
simulator's ``trajectory_topic``, once the recording is running, so that no executed sample
is missed; the planner stamps it 0: start on receipt). It records until tf + `HOLD` s of
simulated time after the start the simulator reports, stops the simulator with SIGINT and
compares the executed motion and the measured tensions with the planner's latched
``~/end_effector_trajectory`` and ``~/cable_trajectory`` (effort = tension T, eq. 15), by
the simulator's own measures (`cable_balance_planner.sim.SimulationResult`): tracking error
||X - X_plan|| over [0, tf] and at tf, tensions within 1 % or 0.1 N over [0, tf].
"""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

PLANNER = '/cable_balance_planner'
SIM = '/cable_robot_sim'
RELAY_TOPIC = '/cable_balance_planner_demo/pulley_trajectory'
# Simulated time recorded after tf, s: the goal held at rest.
HOLD = 0.5
# As simulate(): a measured tension agrees within 1 % of the planned one or 0.1 N.
TENSION_TOLERANCE, TENSION_FLOOR = 0.01, 0.1
FIGURE = 'execution.png'
# The simulator's physics step, s (its parameter timestep, given explicitly): a published
# tension is that of the step ending at its stamp, so it belongs to stamp - TIMESTEP, the
# step's start, as in simulate() (the torque of time t drives the step t -> t + TIMESTEP).
TIMESTEP = 0.001
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATUS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
STREAM_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)


def seconds(stamp):
    """Return a builtin_interfaces Time or Duration in s."""
    return stamp.sec + 1e-9 * stamp.nanosec


class ExecutionRecorder:
    """
    The demo node's subscriptions to the plan and to the simulator; the relay publisher.

    Attributes hold the received messages: `planned` (topic name -> the latched planner
    message), `joints` and `poses` (lists of (stamp s, values)), `tensions` (publication
    sequence number -> values), `status` (DiagnosticStatus list).
    """

    def __init__(self, node):
        """Subscribe on `node` (an rclpy Node that the caller spins through `spin_until`)."""
        self.node = node
        self.planned, self.joints, self.poses, self.tensions = {}, [], [], {}
        self.joint_sequence, self.status = [], []
        self.subs = [
            node.create_subscription(kind, f'{PLANNER}/{name}',
                                     lambda msg, name=name: self.planned.__setitem__(name, msg),
                                     LATCHED)
            for name, kind in (('end_effector_trajectory', MultiDOFJointTrajectory),
                               ('cable_trajectory', JointTrajectory),
                               ('pulley_trajectory', JointTrajectory))]
        self.streams = [
            node.create_subscription(JointState, '/joint_states', self._on_joints, STREAM_QOS),
            node.create_subscription(PoseStamped, f'{SIM}/end_effector_pose', self._on_pose,
                                     STREAM_QOS),
            node.create_subscription(Float64MultiArray, f'{SIM}/cable_tensions',
                                     self._on_tensions, STREAM_QOS)]
        self.subs.append(node.create_subscription(
            DiagnosticArray, f'{SIM}/status', lambda msg: self.status.extend(msg.status),
            STATUS_QOS))
        self.relay = node.create_publisher(JointTrajectory, RELAY_TOPIC, LATCHED)

    def _on_joints(self, msg, info):
        self.joints.append((seconds(msg.header.stamp), np.array(msg.position)))
        self.joint_sequence.append(info['publication_sequence_number'])

    def _on_pose(self, msg):
        p = msg.pose.position
        self.poses.append((seconds(msg.header.stamp), np.array([p.x, p.y, p.z])))

    def _on_tensions(self, msg, info):
        # the simulator publishes joint states and tensions once per tick each, from its
        # start: the same publication sequence number is the same tick (the same stamp)
        self.tensions[info['publication_sequence_number']] = np.array(msg.data)

    def spin_until(self, predicate, timeout, process=None):
        """Spin until predicate(); False after `timeout` s or if `process` has ended."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline or (process is not None
                                               and process.poll() is not None):
                return False
            rclpy.spin_once(self.node, timeout_sec=0.02)
        return True

    def find_status(self, prefix):
        """Return (message, key/values) of the first simulator status starting with prefix."""
        for status in self.status:
            if status.message.startswith(prefix):
                return status.message, {kv.key: kv.value for kv in status.values}
        return None

    def recording(self):
        """Whether the three simulator streams are matched and have delivered samples."""
        return (all(sub.get_publisher_count() > 0 for sub in self.streams)
                and len(self.joints) >= 3 and len(self.poses) >= 3 and len(self.tensions) >= 3)

    def last_stamp(self):
        """Stamp of the latest joint state and pose (the older of the two), s."""
        if not self.joints or not self.poses:
            return -np.inf
        return min(self.joints[-1][0], self.poses[-1][0])


def planned_motion(recorder):
    """
    Return the plan from the planner's latched messages.

    Returns
    -------
    dict
        ``t`` (m,) s; ``X``, ``X_dot`` (3, m) m and m/s from ~/end_effector_trajectory;
        ``L``, ``T`` (n, m) cable lengths m and tensions N from ~/cable_trajectory.

    """
    ee, cables = recorder.planned['end_effector_trajectory'], recorder.planned['cable_trajectory']
    t = np.array([seconds(p.time_from_start) for p in ee.points])
    X = np.array([[p.transforms[0].translation.x, p.transforms[0].translation.y,
                   p.transforms[0].translation.z] for p in ee.points]).T
    X_dot = np.array([[p.velocities[0].linear.x, p.velocities[0].linear.y,
                       p.velocities[0].linear.z] if p.velocities else [0.0] * 3
                      for p in ee.points]).T
    t_cables = np.array([seconds(p.time_from_start) for p in cables.points])
    if not np.allclose(t, t_cables, atol=1e-9):
        raise RuntimeError('the planned end-effector and cable trajectories have different '
                           'times')
    return {'t': t, 'X': X, 'X_dot': X_dot,
            'L': np.array([p.positions for p in cables.points]).T,
            'T': np.array([p.effort for p in cables.points]).T}


def executed_motion(recorder, start):
    """
    Return the simulator's samples from `start` (its trajectory start, ROS time s).

    Returns
    -------
    dict
        ``t`` (k,) s from the start and ``X`` (3, k) m (the poses); ``t_T`` (j,) and ``T``
        (n, j) N: the measured tensions at the start of their physics step (the stamp of
        their joint state - `TIMESTEP`).

    """
    # a tick that advanced less than a physics step publishes the same state again: one
    # sample per stamp
    poses = sorted(dict(recorder.poses).items())
    t = np.array([s for s, _ in poses]) - start
    X = np.array([x for _, x in poses]).T
    stamps = {seq: s for seq, (s, _) in zip(recorder.joint_sequence, recorder.joints)}
    paired = sorted({stamps[seq]: T for seq, T in recorder.tensions.items()
                     if seq in stamps}.items())
    return {'t': t, 'X': X, 't_T': np.array([s for s, _ in paired]) - TIMESTEP - start,
            'T': np.array([T for _, T in paired]).T}


def plan_at(plan, t):
    """
    Return the plan's X (3, k) and T (n, k) at times `t` (k,), s from the start.

    X: cubic Hermite between the published points (positions and velocities), held at the
    start before 0 and at the goal after tf; T: cubic spline of the published tensions
    (only compared over [0, tf]).
    """
    from scipy.interpolate import CubicHermiteSpline, CubicSpline
    tc = np.clip(t, plan['t'][0], plan['t'][-1])
    X = CubicHermiteSpline(plan['t'], plan['X'], plan['X_dot'], axis=1)(tc)
    T = CubicSpline(plan['t'], plan['T'], axis=1)(tc)
    return X, T


def compare(plan, run):
    """
    Return the executed-against-planned measures (the simulator's definitions).

    Returns
    -------
    dict
        ``max_position_error`` (over [0, tf]) and ``end_position_error`` (at the sample
        nearest tf), ``held_position_error`` (last sample, tf + HOLD), m;
        ``max_tension_error`` (n,) N and ``max_relative_tension_error`` (n,) over [0, tf],
        relative to max(|T_plan|, 0.1 N / 1 %); ``tensions_agree``; ``samples`` (poses and
        tensions over [0, tf]); the aligned arrays for the figure.

    """
    tf = plan['t'][-1]
    X_plan, _ = plan_at(plan, run['t'])
    error = np.linalg.norm(run['X'] - X_plan, axis=0)
    motion = (run['t'] >= 0.0) & (run['t'] <= tf + 1e-9)
    _, T_plan = plan_at(plan, run['t_T'])
    tension_motion = (run['t_T'] >= 0.0) & (run['t_T'] <= tf + 1e-9)
    if motion.sum() < 2 or tension_motion.sum() < 2:
        raise RuntimeError('too few executed samples over [0, tf]')
    dT = (run['T'] - T_plan)[:, tension_motion]
    scale = np.maximum(np.abs(T_plan[:, tension_motion]), TENSION_FLOOR / TENSION_TOLERANCE)
    relative = np.max(np.abs(dT) / scale, axis=1)
    after = run['t'] >= 0.0
    return {'max_position_error': float(np.max(error[motion])),
            'end_position_error': float(error[motion][np.argmin(np.abs(run['t'][motion] - tf))]),
            'held_position_error': float(error[-1]), 'held_time': float(run['t'][-1]),
            'max_tension_error': np.max(np.abs(dT), axis=1),
            'max_relative_tension_error': relative,
            'tensions_agree': bool(np.all(relative <= TENSION_TOLERANCE)),
            'samples': (int(motion.sum()), int(tension_motion.sum())), 'final_time': tf,
            'figure': {'t': run['t'][after], 'X': run['X'][:, after],
                       'X_plan': X_plan[:, after], 'error': error[after],
                       't_T': run['t_T'][tension_motion], 'T': run['T'][:, tension_motion],
                       'T_plan': T_plan[:, tension_motion]}}


def print_execution(result):
    """Print the executed-against-planned table."""
    print(f'\n{"executed (simulator)":24s} {"this run":>14s} {"bound":>10s}')
    print(f'{"tracking max mm":24s} {1e3 * result["max_position_error"]:14.4f} {1.0:10.4f}')
    print(f'{"tracking at tf mm":24s} {1e3 * result["end_position_error"]:14.4f}')
    print(f'{"held at tf + {:.1f} s mm".format(result["held_time"] - result["final_time"]):24s}'
          f' {1e3 * result["held_position_error"]:14.4f}')
    for i, (dT, rel) in enumerate(zip(result['max_tension_error'],
                                      result['max_relative_tension_error'])):
        print(f'{f"T{i + 1} max |dT| N":24s} {dT:14.4f}')
        print(f'{f"T{i + 1} max rel. error %":24s} {100 * rel:14.3f} '
              f'{100 * TENSION_TOLERANCE:10.3f}')
    poses, tensions = result['samples']
    agree = 'yes' if result['tensions_agree'] else 'no'
    print(f'tensions within 1 % or 0.1 N over [0, tf]: {agree} ({poses} poses, {tensions} '
          'tension samples)')


def write_figure(result, path):
    """
    Write the figure of executed against planned motion and tensions to `path` (PNG).

    Returns the path, or None (with one printed line) if matplotlib is missing.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        print("figure skipped: it needs matplotlib (pip install 'cable_balance_planner[plot]')")
        return None
    data, tf = result['figure'], result['final_time']
    fig = Figure(figsize=(11.0, 7.0), dpi=100, layout='constrained')
    FigureCanvasAgg(fig)
    (ax_x, ax_e), (ax_t, ax_d) = fig.subplots(2, 2, sharex=True)
    for k, (name, color) in enumerate(zip('xyz', ('tab:red', 'tab:green', 'tab:blue'))):
        ax_x.plot(data['t'], data['X_plan'][k], color=color, label=f'{name} planned')
        ax_x.plot(data['t'], data['X'][k], color='k', linestyle=':', linewidth=1.5)
    ax_x.plot([], [], color='k', linestyle=':', label='executed')
    ax_x.set_ylabel('end-effector position X (m)')
    # log scale: the motion's hundredths of a millimetre and the held goal's offset
    ax_e.semilogy(data['t'], np.maximum(1e3 * data['error'], 1e-5), color='tab:purple')
    ax_e.set_ylabel(r'tracking error $\|X - X_{plan}\|$ (mm)')
    for i in range(data['T'].shape[0]):
        color = f'C{i}'
        ax_t.plot(data['t_T'], data['T_plan'][i], color=color, label=f'T{i + 1} planned')
        ax_t.plot(data['t_T'], data['T'][i], color='k', linestyle=':', linewidth=1.5)
        ax_d.plot(data['t_T'], data['T'][i] - data['T_plan'][i], color=color,
                  label=f'cable {i + 1}')
    ax_t.plot([], [], color='k', linestyle=':', label='measured')
    ax_t.set_ylabel('cable tension T (N)')
    ax_d.set_ylabel(r'$T_{measured} - T_{planned}$ (N)')
    for ax in (ax_x, ax_e, ax_t, ax_d):
        ax.axvline(tf, color='0.6', linewidth=0.8)
        ax.grid(True, alpha=0.3)
    for ax in (ax_x, ax_t, ax_d):
        ax.legend(fontsize='small')
    for ax in (ax_t, ax_d):
        ax.set_xlabel('time from the start t (s)')
    fig.suptitle('Path 1 executed in the simulator (cable_robot_sim) against the plan')
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    return path


def sim_command(root, counterweights, start, real_time_factor=1.0):
    """Return the command line of the simulator for this plan."""
    executable = os.path.join(os.path.dirname(sys.executable), 'cable-balance-sim')
    vector = ', '.join(repr(float(v)) for v in counterweights)
    return [executable, '--ros-args', '--params-file', os.path.join(root, 'config', 'robot.yaml'),
            '-p', f'counterweights:=[{vector}]',
            '-p', f'initial_position:=[{", ".join(repr(float(v)) for v in start)}]',
            '-p', f'trajectory_topic:={RELAY_TOPIC}', '-p', f'timestep:={TIMESTEP!r}',
            '-p', f'real_time_factor:={float(real_time_factor)!r}']


def wait_for_plan(recorder, timeout):
    """Return the plan from the planner's latched trajectories (RuntimeError if none)."""
    if not recorder.spin_until(lambda: {'end_effector_trajectory', 'cable_trajectory',
                                        'pulley_trajectory'} <= set(recorder.planned),
                               timeout):
        raise RuntimeError('the planner did not publish its trajectories')
    return planned_motion(recorder)


def run_trajectory(recorder, plan, process, timeout, real_time_factor=1.0):
    """Relay the plan once recording; return the comparison (RuntimeError on failure)."""
    ready = recorder.spin_until(lambda: recorder.find_status('ready') is not None
                                and recorder.relay.get_subscription_count() > 0
                                and recorder.recording(), timeout, process)
    if not ready:
        raise RuntimeError(f'the simulator did not get ready within {timeout:g} s')
    recorder.relay.publish(recorder.planned['pulley_trajectory'])
    if not recorder.spin_until(lambda: recorder.find_status('trajectory ') is not None,
                               timeout, process):
        raise RuntimeError('the simulator did not answer the trajectory')
    message, values = recorder.find_status('trajectory ')
    if message != 'trajectory accepted':
        raise RuntimeError(f'the simulator says: {message}')
    start = float(values['start'])
    end = start + plan['t'][-1] + HOLD
    # tf + HOLD simulated seconds, with room for a loaded machine
    if not recorder.spin_until(lambda: recorder.last_stamp() >= end,
                               timeout + 4 * (end - start) / real_time_factor, process):
        raise RuntimeError('the simulator did not execute the trajectory to its end')
    return compare(plan, executed_motion(recorder, start))


def execute_plan(node, values, root, record_dir, timeout=60.0, real_time_factor=1.0):
    """
    Execute the planned Path 1 in the simulator; print the table, write the figure.

    Parameters
    ----------
    node : rclpy.node.Node
        The demo's node (spun here).
    values : dict
        The plan status's key/values (``counterweights``).
    root, record_dir : str
        The repository root (config/robot.yaml) and where the figure goes.
    timeout : float
        Seconds to wait for each step (the plan's messages, the simulator's start, its
        answer to the trajectory; the execution gets (tf + HOLD) / real_time_factor
        more, times four).
    real_time_factor : float
        The simulator's simulated seconds per wall-clock second.

    Returns
    -------
    dict
        The comparison (`compare`) with ``figure_path`` and ``sim_exit_code``; or
        ``{'skipped': reason}`` (MuJoCo missing) or ``{'failed': reason}`` (the simulator
        could not run the plan); one line says so.

    """
    if importlib.util.find_spec('mujoco') is None:
        reason = "the simulator needs MuJoCo: pip install 'cable_balance_planner[sim]'"
        print(f'\nexecution skipped: {reason}')
        return {'skipped': reason}
    recorder = ExecutionRecorder(node)
    process, code, result = None, None, {}
    try:
        plan = wait_for_plan(recorder, timeout)
        process = subprocess.Popen(sim_command(root, json.loads(values['counterweights']),
                                               plan['X'][:, 0], real_time_factor))
        result = run_trajectory(recorder, plan, process, timeout, real_time_factor)
    except RuntimeError as error:
        print(f'\nexecution failed: {error}', file=sys.stderr)
        result = {'failed': str(error)}
    finally:
        if process is not None:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
            code = process.wait(timeout=30)
        for sub in recorder.subs + recorder.streams:
            node.destroy_subscription(sub)
        node.destroy_publisher(recorder.relay)
    result['sim_exit_code'] = code
    if 'failed' in result:
        return result
    print_execution(result)
    result['figure_path'] = write_figure(result, os.path.join(record_dir, FIGURE))
    if result['figure_path']:
        print(f'figure: {result["figure_path"]}')
    print(f'simulator exit code {code}')
    return result
