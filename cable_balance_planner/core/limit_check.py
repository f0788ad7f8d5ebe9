"""
The limits of a plan checked on a dense sampling of its continuous solution.

`check_limits` samples a solution (`DENSE_POINTS` per mesh interval) and returns, per limit
kind and cable, the worst margin in physical units and when it occurs, the intervals where
the limit is active, the largest torque and the tension range: what the result, the JSON
and the node's status report, and what decides whether a plan keeps its limits.
"""

from dataclasses import dataclass, field

import numpy as np

# Samples per mesh interval of the dense check (the ends of every interval included).
DENSE_POINTS = 16
# A limit is reported active where its margin is below this fraction of its scale (the
# weight m g for tensions, the limit for torques and speeds, 1 m for the floor).
ACTIVE_FRACTION = 1e-4
# Largest violation accepted in a successful plan: N, N m, m, m/s.
VIOLATION_TOL = 1e-6


@dataclass
class LimitCheck:
    """
    Limits of a plan on a dense sampling.

    Attributes
    ----------
    feasible : bool
        Every limit holds to `VIOLATION_TOL` at every sample.
    worst : dict or None
        The largest violation: limit, cable (1-based, None for the floor), time t, value,
        bound; None when feasible.
    active_limits : list of dict
        {limit, cable, t_start, t_end}: intervals where a limit is active (or violated).
    max_abs_torque, min_tension_per_cable, max_tension_per_cable : ndarray, shape (n,)
    max_abs_cable_speed : ndarray, shape (n,)
        Largest |L_dot_i| of the motion, m/s.
    min_height : float
        Lowest z of the motion, m.

    """

    feasible: bool
    worst: object
    active_limits: list = field(default_factory=list)
    max_abs_torque: np.ndarray = None
    min_tension_per_cable: np.ndarray = None
    max_tension_per_cable: np.ndarray = None
    max_abs_cable_speed: np.ndarray = None
    min_height: float = float('nan')


def dense_times(mesh, points=DENSE_POINTS):
    """Return `points` samples per mesh interval and the last node, shape (points (m-1) + 1,)."""
    h = np.diff(mesh)
    s = np.arange(points) / points
    return np.append((mesh[:-1, None] + h[:, None] * s).ravel(), mesh[-1])


def limit_margins(robot, X, tau, T, L_dot):
    """
    Margins of every finite limit at samples, in physical units (>= 0 where it holds).

    Parameters
    ----------
    robot : RobotParameters
        Its limits.
    X : ndarray, shape (3, m)
        Positions.
    tau : ndarray, shape (n, m)
        Torques, N m.
    T : ndarray, shape (n, m)
        Tensions, N.
    L_dot : ndarray, shape (n, m)
        Cable speeds, m/s.

    Returns
    -------
    list of (limit name, bound, margins (n, m) or (1, m), per_cable)

    """
    out = []
    if np.isfinite(robot.min_tension):
        out.append(('min_tension', robot.min_tension, T - robot.min_tension, True))
    if np.isfinite(robot.max_tension):
        out.append(('max_tension', robot.max_tension, robot.max_tension - T, True))
    tau_max = robot.tau_max[:, None]
    if np.any(np.isfinite(tau_max)):
        with np.errstate(invalid='ignore'):
            margin = np.where(np.isfinite(tau_max), tau_max - np.abs(tau), np.inf)
        out.append(('max_torque', robot.max_torque, margin, True))
    if np.isfinite(robot.min_height):
        out.append(('min_height', robot.min_height, X[2:3] - robot.min_height, False))
    v_max = robot.v_max[:, None]
    if np.any(np.isfinite(v_max)):
        with np.errstate(invalid='ignore'):
            margin = np.where(np.isfinite(v_max), v_max - np.abs(L_dot), np.inf)
        out.append(('max_speed', robot.max_speed, margin, True))
    return out


def _scale(robot, name, cable):
    if name in ('min_tension', 'max_tension'):
        return robot.mass * robot.gravity
    if name == 'max_torque':
        return robot.tau_max[cable]
    if name == 'max_speed':
        return robot.v_max[cable]
    return 1.0


def _intervals(t, mask):
    """Return the [t_start, t_end] runs of True in mask."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def check_limits(robot, trajectory, ceiling=False):
    """
    Check the limits of `robot` on a sampled trajectory.

    Parameters
    ----------
    robot : RobotParameters
        Its limits.
    trajectory : Trajectory
        Dense samples (see `dense_times`) with ``t``, ``X``, ``tau``, ``T``, ``L_dot``.
    ceiling : bool
        Also count a motion that rises above the workspace (`_above_the_workspace`).

    Returns
    -------
    LimitCheck

    """
    t, X, tau, T = trajectory.t, trajectory.X, trajectory.tau, trajectory.T
    L_dot = trajectory.L_dot
    worst, active = None, []
    for name, bound, margin, per_cable in limit_margins(robot, X, tau, T, L_dot):
        for row in range(margin.shape[0]):
            cable = row if per_cable else None
            values = margin[row]
            scale = _scale(robot, name, row if per_cable else 0)
            if not np.isfinite(scale):
                continue
            for t_start, t_end in _intervals(t, values <= ACTIVE_FRACTION * scale):
                active.append({'limit': name, 'cable': None if cable is None else cable + 1,
                               't_start': t_start, 't_end': t_end})
            k = int(np.argmin(values))
            if values[k] < -VIOLATION_TOL and (worst is None or
                                               values[k] / scale < worst['relative']):
                value = {'min_tension': T, 'max_tension': T, 'max_torque': tau,
                         'min_height': X[2:3], 'max_speed': L_dot}[name][row, k]
                limit = bound[row] if name in ('max_torque', 'max_speed') else bound
                worst = {'limit': name, 'cable': None if cable is None else cable + 1,
                         't': float(t[k]), 'value': float(value), 'bound': float(limit),
                         'relative': values[k] / scale}
    if ceiling:
        worst = _above_the_workspace(robot, t, X, worst)
    return LimitCheck(feasible=worst is None, worst=worst, active_limits=active,
                      max_abs_torque=np.max(np.abs(tau), axis=1),
                      min_tension_per_cable=np.min(T, axis=1),
                      max_tension_per_cable=np.max(T, axis=1),
                      max_abs_cable_speed=np.max(np.abs(L_dot), axis=1),
                      min_height=float(np.min(X[2])))


def _above_the_workspace(robot, t, X, worst):
    """
    Return the worst violation, counting a motion that rises out of the workspace.

    The model holds below the anchors (`RobotParameters.workspace_top`); a plan that
    starts moving upwards fast may rise above them, and is then no plan of this robot.
    Checked for moves from a moving start only: the optima of some slow balanced moves
    from rest swing above the anchors too, and the indirect law has no ceiling to keep them
    below it (a known limit, doc/robustness.md).
    """
    top = robot.workspace_top
    k = int(np.argmax(X[2]))
    margin = top - float(X[2, k])
    if margin < -VIOLATION_TOL and (worst is None or margin < worst['relative']):
        return {'limit': 'max_height', 'cable': None, 't': float(t[k]),
                'value': float(X[2, k]), 'bound': top, 'relative': margin}
    return worst


def violation_message(worst):
    """
    Describe a violation of `check_limits` in one sentence.

    For example ``cable 2 would need -3.1 N at t = 0.12 s with T_min = 0 N``.
    """
    w = worst
    if w['limit'] == 'min_tension':
        return (f"cable {w['cable']} would need {w['value']:.4g} N at t = {w['t']:.3f} s "
                f"with T_min = {w['bound']:g} N")
    if w['limit'] == 'max_tension':
        return (f"cable {w['cable']} would need {w['value']:.4g} N at t = {w['t']:.3f} s "
                f"with T_max = {w['bound']:g} N")
    if w['limit'] == 'max_torque':
        return (f"pulley {w['cable']} would need {w['value']:.4g} N m at t = {w['t']:.3f} s "
                f"with tau_max = {w['bound']:g} N m")
    if w['limit'] == 'max_height':
        return (f"the end effector would rise to z = {w['value']:.4g} m at t = {w['t']:.3f} s, "
                f"above the workspace (z <= {w['bound']:g} m, below the anchors)")
    if w['limit'] == 'max_speed':
        return (f"cable {w['cable']} would need a speed of {abs(w['value']):.4g} m/s at "
                f"t = {w['t']:.3f} s with max_speed = {w['bound']:g} m/s")
    return (f"the end effector would reach z = {w['value']:.4g} m at t = {w['t']:.3f} s "
            f"with min_height = {w['bound']:g} m")
