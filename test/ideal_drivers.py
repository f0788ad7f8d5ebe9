"""
Test helper: motor drivers that track perfectly, over DDS.

`IdealDrivers` subscribes to the planner's ``~/pulley_trajectory`` and publishes
``/joint_states`` (joints pulley_1..n, angle and rate) with the commanded state, as
ros2_control's joint_trajectory_controller commands it: a trajectory starts at its header
stamp (0: on receipt), a newer one replaces the rest of the current one from its first
point's time on, between points the state is the cubic Hermite interpolant of the points'
positions and velocities, after the last point it holds. Before any trajectory it holds a
given start. `splice_jumps` measures the commanded state's jumps where one trajectory
replaces another.
"""

from dataclasses import dataclass

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

LATCHED = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass
class Commanded:
    """One received JointTrajectory: start (ns), point times (ns), positions, velocities."""

    start_ns: int
    t_ns: np.ndarray
    positions: np.ndarray       # (m, n)
    velocities: np.ndarray      # (m, n)
    received_ns: int

    @classmethod
    def of(cls, msg, received_ns):
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        t = np.array([p.time_from_start.sec * 10 ** 9 + p.time_from_start.nanosec
                      for p in msg.points], dtype=np.int64)
        return cls(stamp or received_ns, t, np.array([p.positions for p in msg.points]),
                   np.array([p.velocities for p in msg.points]), received_ns)

    def state(self, t_ns):
        """Commanded (beta, beta_dot) at node time `t_ns` (held before and after)."""
        tau = t_ns - self.start_ns
        if tau <= 0:
            return self.positions[0].copy(), self.velocities[0].copy()
        if tau >= self.t_ns[-1]:
            return self.positions[-1].copy(), self.velocities[-1].copy()
        k = int(np.searchsorted(self.t_ns, tau, side='right')) - 1
        if tau == self.t_ns[k]:
            return self.positions[k].copy(), self.velocities[k].copy()
        h = (self.t_ns[k + 1] - self.t_ns[k]) * 1e-9
        s = (tau - self.t_ns[k]) * 1e-9 / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        m0, m1 = self.velocities[k] * h, self.velocities[k + 1] * h
        h00, h10, h01, h11 = (2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s,
                              -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2)
        d00, d10, d01, d11 = (6 * s ** 2 - 6 * s, 3 * s ** 2 - 4 * s + 1,
                              -6 * s ** 2 + 6 * s, 3 * s ** 2 - 2 * s)
        return (h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1,
                (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h)


class IdealDrivers:
    """Publish the commanded pulley state on /joint_states every `period` s."""

    def __init__(self, node, beta0, planner='/cable_balance_planner', period=0.01,
                 topic='/joint_states'):
        """
        Start on `node` (spun by the caller), holding angles `beta0` (rad) at rest.

        Parameters
        ----------
        node : rclpy.node.Node
            The node that publishes and subscribes.
        beta0 : array_like, shape (n,)
            The angles held before the first trajectory, rad.
        planner : str
            The planner node's name (its ``~/pulley_trajectory``).
        period : float
            Publication period, s.
        topic : str
            The joint states topic.

        """
        self.node = node
        self.beta0 = np.asarray(beta0, dtype=float)
        self.trajectories = []
        self.pub = node.create_publisher(JointState, topic, 10)
        self.sub = node.create_subscription(JointTrajectory, f'{planner}/pulley_trajectory',
                                            self._on_trajectory, LATCHED)
        self.timer = node.create_timer(period, self._tick)

    def _now(self):
        return self.node.get_clock().now().nanoseconds

    def _on_trajectory(self, msg):
        self.trajectories.append(Commanded.of(msg, self._now()))

    def commanded(self, t_ns):
        """Return the commanded angles and rates at `t_ns`."""
        active = [c for c in self.trajectories if c.start_ns <= t_ns]
        if not active:
            if self.trajectories:
                return self.trajectories[0].state(t_ns)
            return self.beta0.copy(), np.zeros_like(self.beta0)
        return active[-1].state(t_ns)

    def _tick(self):
        now = self._now()
        beta, beta_dot = self.commanded(now)
        msg = JointState(name=[f'pulley_{i + 1}' for i in range(beta.size)],
                         position=beta.tolist(), velocity=beta_dot.tolist())
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)


def splice_jumps(trajectories, starts=None):
    """
    Return, for each trajectory after the first, the jump of the commanded state at its start.

    The previous trajectory's state at the new one's start time (`Commanded.state`) against
    the new one's first point.

    Parameters
    ----------
    trajectories : list of Commanded
        In the order received.
    starts : set of int, optional
        Only the trajectories with these start stamps (ns; the splices: a plan from the
        measured state starts where the robot is, off the command by the tracking error).

    Returns
    -------
    list of (float, float)
        Largest |beta| jump (rad) and |beta_dot| jump (rad/s).

    """
    jumps = []
    for old, new in zip(trajectories, trajectories[1:]):
        if starts is not None and new.start_ns not in starts:
            continue
        beta, beta_dot = old.state(new.start_ns)
        jumps.append((float(np.max(np.abs(new.positions[0] - beta))),
                      float(np.max(np.abs(new.velocities[0] - beta_dot)))))
    return jumps


def goal_walk(robot, start, count, seed, step=0.12):
    """
    Return seeded goals of a moving target: each within `step` m of the last.

    Inside the workspace of `robot`, 0.4-1.2 m high, the first within `step` of `start`.
    """
    rng = np.random.default_rng(seed)
    goals, X = [], np.array(start, dtype=float)
    while len(goals) < count:
        candidate = X + rng.uniform(-step, step, 3)
        try:
            robot.check_position(candidate)
        except ValueError:
            continue
        if 0.4 <= candidate[2] <= 1.2:
            X = candidate
            goals.append(X)
    return goals


def goals_in_motion(client, goals, timeout=120.0):
    """
    Publish ``goals`` on ~/goal_pose 0.1 s apart (the first 0.3 s from now); await statuses.

    The goal before them is already executing, so each is planned in motion. Returns the
    statuses that arrived meanwhile, {request_id: (DiagnosticStatus, key/values)}, once
    there are as many as goals (or the timeout passed: fewer).
    """
    from planner_client import goal_pose
    before = len(client.received['plan_status'])
    for k, goal in enumerate(goals):
        client.spin_for(0.1 if k else 0.3)
        client.sent += 1
        client.pubs['goal_pose'].publish(goal_pose(goal))

    def statuses():
        out = {}
        for array in client.received['plan_status'][before:]:
            values = {kv.key: kv.value for kv in array.status[0].values}
            out[int(values['request_id'])] = (array.status[0], values)
        return out

    client.spin_until(lambda: len(statuses()) >= len(goals), timeout)
    return statuses()
