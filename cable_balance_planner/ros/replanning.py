"""
Where a plan starts, and replanning in motion: the splice time and state.

A ``~/goal_pose`` starts (`goal_start`):

- with ``start_source`` ``last_goal`` (or ``auto`` before any joint state): at the goal of
  the last plan, at rest, published with the node's usual stamp (today's behaviour);
- with the measured state in use, while the last published trajectory is still executing
  (now < its start + tf): at the *splice point*, the first sample of that trajectory at or
  after now + ``replan_margin``, from its published position and velocity (the velocity is
  the new plan's start velocity). The new trajectory is stamped with that sample's time, so
  that a driver that replaces the rest of a trajectory at the new one's first point (as
  joint_trajectory_controller does) continues without a jump: the splice is on a sample of
  the old trajectory, where any interpolating driver commands exactly the sample. If the
  plan is not published before the splice time, the request gets an ERROR and the current
  trajectory goes on (`in_time`);
- otherwise with the measured state: at the measured position and velocity
  (`measured_state.MeasuredState`), stamped as usual.

A ``~/plan_request`` keeps its explicit start; its first point's ``velocities[0].linear``
is the start velocity (`request_start_velocity`; no velocities, or zeros: rest).

Which trajectory is executing is the node's record of its last publication
(`PublishedPlan`): a header stamp of zero (``stamp_policy`` ``zero``: start on receipt)
counts from the publication time.
"""

from dataclasses import dataclass

import numpy as np

from .measured_state import uses_measured
from .messages import published_rates


@dataclass(frozen=True)
class PublishedPlan:
    """
    The samples of the last published trajectory and when its first point is commanded.

    Attributes
    ----------
    start_ns : int
        Header stamp (the publication time if the stamp is zero), ns of the node's clock.
    t_ns : ndarray, shape (m,)
        The points' time_from_start, ns (as published: rounded to the nanosecond).
    X, X_dot : ndarray, shape (3, m)
        End-effector positions and velocities of the points, as published.

    """

    start_ns: int
    t_ns: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray

    @classmethod
    def of(cls, header, published_ns, trajectory):
        """Return the PublishedPlan of `trajectory` published with `header` at `published_ns`."""
        stamp = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
        t_ns = np.array([int(round(t * 1e9)) for t in trajectory.t], dtype=np.int64)
        return cls(stamp or published_ns, t_ns, np.array(trajectory.X),
                   published_rates(trajectory.X_dot, trajectory))

    @property
    def end_ns(self):
        """When the last point is commanded, ns."""
        return self.start_ns + int(self.t_ns[-1])

    def executing(self, now_ns):
        """Whether the trajectory is still being executed at `now_ns`."""
        return now_ns < self.end_ns


@dataclass(frozen=True)
class Start:
    """
    Where a plan starts.

    Attributes
    ----------
    position, velocity : ndarray, shape (3,)
        X(0), m, and X_dot(0), m/s.
    source : str
        'last_goal', 'measured', 'splice' or 'request'.
    splice_ns : int or None
        For 'splice': the header stamp of the new trajectory, ns.

    """

    position: np.ndarray
    velocity: np.ndarray
    source: str
    splice_ns: int = None


def splice_point(published, now_ns, margin):
    """
    Return the Start of a plan that replaces `published` from now + `margin` on.

    The splice is the first point of `published` at or after now + margin (its last point
    if the motion ends before that; its first if it starts after that).

    Parameters
    ----------
    published : PublishedPlan
        The trajectory being executed.
    now_ns : int
        The node's clock, ns.
    margin : float
        Parameter ``replan_margin``, s.

    Returns
    -------
    Start

    """
    target = now_ns + int(round(margin * 1e9)) - published.start_ns
    k = min(int(np.searchsorted(published.t_ns, target, side='left')),
            published.t_ns.size - 1)
    return Start(published.X[:, k].copy(), published.X_dot[:, k].copy(), 'splice',
                 published.start_ns + int(published.t_ns[k]))


def goal_start(params, robot, last_goal, measured, published, now_ns):
    """
    Return where a ~/goal_pose request starts (see the module docstring).

    Parameters
    ----------
    params : dict
        The node's parameters (start_source, state_timeout, replan_margin).
    robot : RobotParameters
        The robot.
    last_goal : ndarray, shape (3,)
        The goal of the last plan (initially ``start_position``).
    measured : measured_state.MeasuredState
        The latest joint state.
    published : PublishedPlan or None
        The last published trajectory.
    now_ns : int
        The node's clock, ns.

    Raises
    ------
    ValueError
        When the measured state is in use and missing, stale or inconsistent.

    """
    if not uses_measured(params['start_source'], measured.received):
        return Start(np.array(last_goal, dtype=float), np.zeros(3), 'last_goal')
    X, X_dot = measured.end_effector_state(robot, now_ns, params['state_timeout'])
    if published is not None and published.executing(now_ns):
        return splice_point(published, now_ns, params['replan_margin'])
    return Start(X, X_dot, 'measured')


def plan_arguments(start, options):
    """
    Return the keyword arguments of `plan` for a plan from `start`.

    The node's solver options, and ``start_velocity`` when it is not zero (a rest start is
    today's call). The time budget is not cut to the time left until a splice: a solve
    given up early goes on to the next stages of the pipeline (the coarse direct solve),
    whose first use in a process costs seconds whatever the budget; a plan that is late
    is refused after the solve (`in_time`).

    Parameters
    ----------
    start : Start
        Where the plan starts.
    options : SolverOptions
        The node's solver options.

    """
    kwargs = dict(options.__dict__)
    if np.any(start.velocity != 0.0):
        kwargs['start_velocity'] = start.velocity
    return kwargs


def in_time(start, now_ns):
    """Whether a plan from `start` published at `now_ns` is in time (always, but a splice)."""
    return start.splice_ns is None or now_ns < start.splice_ns


def late_message(start, now_ns, margin):
    """Return the ERROR message of a plan in motion that missed its splice time."""
    late = (now_ns - start.splice_ns) * 1e-9
    return (f'not published: the plan in motion was ready {late:.3f} s after its splice time '
            f'(parameter replan_margin {margin:g} s); the current trajectory goes on')


def request_start_velocity(msg, task=False):
    """
    Return the start velocity of a ~/plan_request: points[0].velocities[0].linear, m/s.

    No velocities, or zeros: rest. A task (K + 1 > 2 points, `task`) starts at rest.

    Returns
    -------
    ndarray, shape (3,)

    Raises
    ------
    ValueError
        For a non-finite velocity, or a non-zero one of a task.

    """
    first = msg.points[0] if msg.points else None
    if first is None or not first.velocities:
        return np.zeros(3)
    v = first.velocities[0].linear
    velocity = np.array([v.x, v.y, v.z], dtype=float)
    if not np.all(np.isfinite(velocity)):
        raise ValueError('plan_request start velocity points[0].velocities[0].linear must be '
                         f'finite, got ({", ".join(f"{c:g}" for c in velocity)})')
    if task and np.any(velocity != 0.0):
        raise ValueError('a task (plan_request of more than 2 points) starts at rest: '
                         'points[0].velocities must be empty or zero')
    return velocity
