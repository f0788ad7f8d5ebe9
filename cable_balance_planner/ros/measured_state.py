"""
The robot's measured state: the latest ``sensor_msgs/JointState`` of its pulleys.

Motor drivers publish the pulley angles beta (rad, eq. 5) and rates (rad/s) of joints
``pulley_1..n`` on parameter ``joint_states_topic`` (default ``/joint_states``). The node
keeps the latest message (`MeasuredState`, written by the executor thread, read by the
worker) and turns it into the end-effector position and velocity only when a goal needs
it (`core.model.kinematics.forward_kinematics`).

With the measured state in use (parameter ``start_source``: ``measured``, or ``auto`` once
a joint state has been received), a goal is refused with a one-line reason when:

- no joint state has arrived yet;
- the latest is older than ``state_timeout`` (its ``header.stamp``, or its arrival when
  the stamp is zero, against the node's clock: give the planner ``use_sim_time`` when the
  drivers stamp in simulated time);
- its joints are not ``pulley_1..n`` of this robot (a missing, repeated or extra pulley;
  joints of other names are ignored), its positions or velocities do not match its names
  (velocities are required: without them the start velocity is unknown), or a value is
  NaN;
- its cable lengths or rates are inconsistent: no point has them (`kinematics`).
"""

import re
import threading

import numpy as np
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

from .messages import escape, joint_names
from ..core.model.kinematics import forward_kinematics

# Joint names that claim to be a pulley: pulley_1, pulley_2, ...
PULLEY_NAME = re.compile(r'pulley_([0-9]+)')


def uses_measured(start_source, received):
    """Whether a goal_pose starts at the measured state (parameter ``start_source``)."""
    return start_source == 'measured' or (start_source == 'auto' and received)


def pulley_state(msg, n):
    """
    Return the pulley angles and rates of a JointState message, in joint order 1..n.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Names ``pulley_1..n`` in any order (other, non-pulley joints are ignored); one
        position and one velocity per name.
    n : int
        Number of cables of the robot.

    Returns
    -------
    beta, beta_dot : ndarray, shape (n,)

    Raises
    ------
    ValueError
        For missing, repeated or extra pulleys, lengths that do not match the names, or
        no velocities.

    """
    names = list(msg.name)
    if len(msg.position) != len(names):
        raise ValueError(f'the joint state has {len(names)} names but {len(msg.position)} '
                         'positions')
    if len(msg.velocity) != len(names):
        what = 'no velocities (the start velocity is unknown)' if not len(msg.velocity) \
            else f'{len(msg.velocity)} velocities'
        raise ValueError(f'the joint state has {len(names)} names but {what}')
    expected = joint_names('pulley', n)
    pulleys = [name for name in names if PULLEY_NAME.fullmatch(name)]
    repeated = sorted({name for name in pulleys if pulleys.count(name) > 1})
    missing = [name for name in expected if name not in pulleys]
    extra = [name for name in pulleys if name not in expected]
    if repeated or missing or extra:
        problems = [f'{what} {", ".join(escape(v) for v in values)}' for what, values in
                    (('missing', missing), ('repeated', repeated), ('not of this robot', extra))
                    if values]
        raise ValueError(f'wrong joint names: the robot has {n} cables, joints '
                         f'pulley_1..pulley_{n}; {"; ".join(problems)} (joint state names: '
                         f'{", ".join(escape(v) for v in names) or "none"})')
    index = [names.index(name) for name in expected]
    return (np.array(msg.position, dtype=float)[index],
            np.array(msg.velocity, dtype=float)[index])


def stamp_ns(msg, received_ns):
    """Return when a JointState was measured: its header stamp, or `received_ns` if zero."""
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp if stamp else received_ns


class MeasuredState:
    """
    The latest joint state of the pulleys, and the end-effector state it gives.

    Parameters
    ----------
    topic : str
        The topic (for the messages).

    """

    def __init__(self, topic):
        self.topic = topic
        self._latest = None     # (JointState, received ns): replaced whole, read whole
        self._guess = None      # the last position found: where the next iteration starts
        self._lock = threading.Lock()

    @property
    def received(self):
        """Whether a joint state has been received."""
        return self._latest is not None

    def on_joint_state(self, msg, received_ns):
        """Keep `msg`, received at `received_ns` (the node's clock, ns)."""
        self._latest = (msg, received_ns)

    def end_effector_state(self, robot, now_ns, timeout):
        """
        Return the end-effector position and velocity of the latest joint state.

        Parameters
        ----------
        robot : RobotParameters
            The robot.
        now_ns : int
            The node's clock, ns.
        timeout : float
            Largest accepted age of the state, s (parameter ``state_timeout``).

        Returns
        -------
        X, X_dot : ndarray, shape (3,)

        Raises
        ------
        ValueError
            ``no measured state: ...``, ``stale measured state: ...``, ``inconsistent
            measured state: ...`` or ``the measured position ... is outside the
            workspace ...``.

        """
        latest = self._latest
        if latest is None:
            raise ValueError(f'no measured state: no sensor_msgs/JointState received on '
                             f'{self.topic} yet (parameter start_source)')
        msg, received_ns = latest
        age = (now_ns - stamp_ns(msg, received_ns)) * 1e-9
        if age > timeout:
            raise ValueError(f'stale measured state: the last joint state on {self.topic} is '
                             f'{age:.3f} s old, more than state_timeout {timeout:g} s')
        try:
            beta, beta_dot = pulley_state(msg, robot.n_cables)
            with self._lock:
                guess = self._guess
                if guess is not None and not _inside(guess, robot):
                    guess = None
                X, X_dot = forward_kinematics(beta, beta_dot, robot, guess)
                self._guess = X
        except ValueError as error:
            raise ValueError(f'inconsistent measured state on {self.topic}: {error}') from None
        robot.check_position(X, 'the measured position')
        return X, X_dot


def _inside(X, robot):
    try:
        robot.check_position(X)
    except ValueError:
        return False
    return True


def subscribe(node, topic, state):
    """
    Subscribe `node` to JointState messages on `topic`, kept by `state` (a MeasuredState).

    Sensor-data QoS (best effort, volatile): it matches reliable and best-effort drivers.
    """
    clock = node.get_clock()
    return node.create_subscription(
        JointState, topic, lambda msg: state.on_joint_state(msg, clock.now().nanoseconds),
        qos_profile_sensor_data)
