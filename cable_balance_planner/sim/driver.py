"""
Motor drivers of the pulleys: follow a joint trajectory as ros2_control's controller would.

`PulleyTrajectory` is a validated trajectory_msgs/JointTrajectory (joints ``pulley_1..n``;
`parse_trajectory` reads the message or any object shaped like it). `MotorDriver` executes
trajectories like ros2_control's joint_trajectory_controller:

- between points it interpolates the angles: quintic with positions, velocities and
  accelerations given, cubic with positions and velocities, linear with positions only;
  the effort (the planned torque tau, eq. 27) linearly;
- ``header.stamp`` 0 means "start now" (on receipt), a later stamp "start then": point k
  is due at stamp + time_from_start_k;
- a new trajectory replaces the rest of the current one (and any queued one) from its
  first point's time; until then the current one goes on; after the last point the
  driver holds it;
- the torque is the effort (feed-forward) plus PD feedback on angle and rate, saturated
  at ``robot.max_torque``: tau = sat(tau_ff + kp (beta_ref - beta) + kd (beta_dot_ref -
  beta_dot)).

A trajectory with wrong joint names or count, no points, non-increasing times, fields of
the wrong length, or NaN is refused (`TrajectoryRefused`, with the reason).
"""

from dataclasses import dataclass

import numpy as np

# Default PD gains of every pulley: kp in N m/rad, kd in N m s/rad.
DEFAULT_KP = 50.0
DEFAULT_KD = 1.0
POINT_FIELDS = ('positions', 'velocities', 'accelerations', 'effort')


class TrajectoryRefused(ValueError):
    """A joint trajectory the driver does not execute; the message says why."""


def _seconds(value):
    """Seconds of a builtin_interfaces Time/Duration (sec, nanosec) or of a number."""
    if hasattr(value, 'sec'):
        return float(value.sec) + 1e-9 * float(value.nanosec)
    return float(value)


@dataclass(frozen=True)
class PulleyTrajectory:
    """
    A validated pulley trajectory (n joints, k points).

    Attributes
    ----------
    stamp : float
        Header stamp, s (0: start on receipt).
    t : ndarray, shape (k,)
        time_from_start of the points, s, strictly increasing.
    positions : ndarray, shape (k, n)
        Pulley angles beta, rad.
    velocities, accelerations : ndarray, shape (k, n) or None
        Their rates (rad/s, rad/s^2), when given.
    effort : ndarray, shape (k, n) or None
        Motor torques tau, N m (feed-forward), when given.

    """

    stamp: float
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray = None
    accelerations: np.ndarray = None
    effort: np.ndarray = None

    @property
    def duration(self):
        """time_from_start of the last point, s."""
        return float(self.t[-1])

    def sample(self, tau_time):
        """
        Interpolate at time_from_start `tau_time` (clamped to the points' span).

        Returns
        -------
        beta, beta_dot, effort : ndarray, shape (n,)

        """
        t = self.t
        s = min(max(float(tau_time), t[0]), t[-1])
        k = int(np.clip(np.searchsorted(t, s, side='right') - 1, 0, max(t.size - 2, 0)))
        n = self.positions.shape[1]
        if t.size == 1:
            effort = np.zeros(n) if self.effort is None else self.effort[0]
            return self.positions[0].copy(), np.zeros(n), effort.copy()
        h = t[k + 1] - t[k]
        u = (s - t[k]) / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        if self.velocities is None:
            beta, beta_dot = p0 + u * (p1 - p0), (p1 - p0) / h
        else:
            v0, v1 = self.velocities[k] * h, self.velocities[k + 1] * h
            a0 = a1 = np.zeros(n)
            if self.accelerations is not None:
                a0, a1 = self.accelerations[k] * h * h, self.accelerations[k + 1] * h * h
            beta, d_beta = _hermite(u, p0, v0, a0, p1, v1, a1,
                                    quintic=self.accelerations is not None)
            beta_dot = d_beta / h
        if float(tau_time) >= t[-1]:
            # after the last point: hold it
            beta, beta_dot = self.positions[-1].copy(), np.zeros(n)
        if self.effort is None:
            effort = np.zeros(n)
        else:
            effort = self.effort[k] + u * (self.effort[k + 1] - self.effort[k])
        return beta, beta_dot, effort


def _hermite(u, p0, v0, a0, p1, v1, a1, quintic):
    """Hermite polynomial on u in [0, 1] (rates scaled to the unit interval) and d/du."""
    if quintic:
        # the quintic through p, v, a at both ends
        c0, c1, c2 = p0, v0, 0.5 * a0
        d = p1 - (c0 + c1 + c2)
        e = v1 - (c1 + 2.0 * c2)
        f = a1 - 2.0 * c2
        c3 = 10.0 * d - 4.0 * e + 0.5 * f
        c4 = -15.0 * d + 7.0 * e - f
        c5 = 6.0 * d - 3.0 * e + 0.5 * f
        coeffs = (c0, c1, c2, c3, c4, c5)
    else:
        c2 = 3.0 * (p1 - p0) - 2.0 * v0 - v1
        c3 = 2.0 * (p0 - p1) + v0 + v1
        coeffs = (p0, v0, c2, c3)
    value = sum(c * u ** i for i, c in enumerate(coeffs))
    slope = sum(i * c * u ** (i - 1) for i, c in enumerate(coeffs) if i)
    return value, slope


def parse_trajectory(message, n):
    """
    Validate a JointTrajectory (or an object shaped like it) for n pulleys.

    Parameters
    ----------
    message : trajectory_msgs.msg.JointTrajectory or similar
        ``joint_names``, ``points`` (``positions``, ``velocities``, ``accelerations``,
        ``effort``, ``time_from_start``), optional ``header.stamp``; times as
        builtin_interfaces types or seconds.
    n : int
        Number of pulleys.

    Returns
    -------
    PulleyTrajectory
        With the joints in the order pulley_1..n.

    Raises
    ------
    TrajectoryRefused
        Naming what is wrong.

    """
    expected = [f'pulley_{i + 1}' for i in range(n)]
    names = list(message.joint_names)
    if len(names) != n or sorted(names) != sorted(expected) or len(set(names)) != n:
        raise TrajectoryRefused(f'joint names must be {", ".join(expected)} (in any order), '
                                f'got {names}')
    order = [names.index(name) for name in expected]
    points = list(message.points)
    if not points:
        raise TrajectoryRefused('the trajectory has no points')
    header = getattr(message, 'header', None)
    stamp = _seconds(header.stamp) if header is not None else 0.0
    t = np.array([_seconds(p.time_from_start) for p in points])
    if not np.all(np.isfinite(t)) or not np.isfinite(stamp):
        raise TrajectoryRefused('time_from_start and header.stamp must be finite')
    if t[0] < 0.0 or np.any(np.diff(t) <= 0.0):
        raise TrajectoryRefused('time_from_start must be >= 0 and strictly increasing, got '
                                f'{t[:8].tolist()}')
    fields = {}
    for name in POINT_FIELDS:
        rows = [list(getattr(p, name)) for p in points]
        sizes = {len(row) for row in rows}
        if sizes == {0} and name != 'positions':
            fields[name] = None
            continue
        if sizes != {n}:
            raise TrajectoryRefused(f'every point needs {n} {name}'
                                    + (' or none' if name != 'positions' else '')
                                    + f', got lengths {sorted(sizes)}')
        values = np.array(rows, dtype=float)[:, order]
        if not np.all(np.isfinite(values)):
            raise TrajectoryRefused(f'{name} must be finite (NaN or inf found)')
        fields[name] = values
    if fields['accelerations'] is not None and fields['velocities'] is None:
        raise TrajectoryRefused('accelerations need velocities as well')
    return PulleyTrajectory(stamp=stamp, t=t, **fields)


class MotorDriver:
    """
    PD-plus-feed-forward drivers of n pulleys following `PulleyTrajectory` objects.

    Parameters
    ----------
    n : int
        Number of pulleys.
    hold_position : array_like, shape (n,)
        Angles held before the first trajectory, rad.
    hold_effort : array_like, shape (n,), optional
        Torque fed forward while holding them, N m (default 0).
    kp, kd : float or array_like, shape (n,)
        PD gains, N m/rad and N m s/rad.
    max_torque : float or array_like, shape (n,)
        Saturation, N m (inf: none).
    feedforward, feedback : bool
        Use the trajectory's effort; use the PD terms.

    """

    def __init__(self, n, hold_position, hold_effort=None, *, kp=DEFAULT_KP, kd=DEFAULT_KD,
                 max_torque=np.inf, feedforward=True, feedback=True):
        self.n = n
        self.kp = np.broadcast_to(np.asarray(kp, dtype=float), (n,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=float), (n,)).copy()
        self.max_torque = np.broadcast_to(np.asarray(max_torque, dtype=float), (n,)).copy()
        for name, value in (('kp', self.kp), ('kd', self.kd)):
            if not np.all(np.isfinite(value)) or np.any(value < 0.0):
                raise ValueError(f'{name} must be finite and >= 0, got {value.tolist()}')
        if np.any(np.isnan(self.max_torque)) or np.any(self.max_torque <= 0.0):
            raise ValueError(f'max_torque must be > 0, got {self.max_torque.tolist()}')
        self.feedforward, self.feedback = bool(feedforward), bool(feedback)
        effort = np.zeros(n) if hold_effort is None else np.asarray(hold_effort, dtype=float)
        self._hold = (np.asarray(hold_position, dtype=float).copy(), np.zeros(n),
                      effort.copy())
        self._queue = []  # (absolute start time, PulleyTrajectory), by start time
        self.saturated = np.zeros(n, dtype=bool)

    def submit(self, trajectory, now):
        """
        Queue `trajectory` (a `PulleyTrajectory` or a message for `parse_trajectory`).

        Parameters
        ----------
        trajectory : PulleyTrajectory or JointTrajectory-like
            The trajectory (a message is validated first).
        now : float
            Current time, s (the time base of the stamps).

        Returns
        -------
        float
            Absolute time its first point is due, s: from then on it replaces the rest
            of the current trajectory.

        Raises
        ------
        TrajectoryRefused
            When it is malformed or ends before `now`.

        """
        if not isinstance(trajectory, PulleyTrajectory):
            trajectory = parse_trajectory(trajectory, self.n)
        origin = float(now) if trajectory.stamp == 0.0 else trajectory.stamp
        if origin + trajectory.duration < now:
            late = now - origin - trajectory.duration
            raise TrajectoryRefused(f'the trajectory ended {late:.3f} s ago')
        start = origin + float(trajectory.t[0])
        self._queue = [entry for entry in self._queue if entry[0] < start]
        self._queue.append((start, origin, trajectory))
        return start

    def _active(self, t):
        """Drop trajectories superseded by t; return (origin, trajectory) or None."""
        while len(self._queue) > 1 and self._queue[1][0] <= t:
            self._queue.pop(0)
        if self._queue and self._queue[0][0] <= t:
            return self._queue[0][1:]
        return None

    def setpoint(self, t):
        """
        Commanded angle, rate and feed-forward torque at time t.

        Returns
        -------
        beta, beta_dot, effort : ndarray, shape (n,)

        """
        active = self._active(t)
        if active is None:
            return tuple(v.copy() for v in self._hold)
        origin, trajectory = active
        return trajectory.sample(t - origin)

    def torque(self, t, beta, beta_dot):
        """
        Motor torques at time t for measured angles beta and rates beta_dot, shape (n,).

        tau = sat(tau_ff + kp (beta_ref - beta) + kd (beta_dot_ref - beta_dot)); the
        saturated pulleys are in `saturated`.
        """
        beta_ref, rate_ref, effort = self.setpoint(t)
        tau = effort if self.feedforward else np.zeros(self.n)
        if self.feedback:
            tau = tau + self.kp * (beta_ref - beta) + self.kd * (rate_ref - beta_dot)
        limited = np.clip(tau, -self.max_torque, self.max_torque)
        self.saturated = limited != tau
        return limited
