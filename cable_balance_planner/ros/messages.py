"""
Pure conversions between plan results and ROS 2 messages (no node, no ROS graph).

Outputs (doc/node.md, "Topics"): a sampled `Trajectory` of a `PlanResult` becomes

- `pulley_trajectory`: JointTrajectory, joints ``pulley_1..n``, positions beta (rad),
  velocities, accelerations, effort tau (N m); the filled fields are selectable for
  ros2_control's joint_trajectory_controller;
- `cable_trajectory`: JointTrajectory, joints ``cable_1..n``, positions L (m), velocities,
  accelerations, effort T (N);
- `end_effector_trajectory`: MultiDOFJointTrajectory, joint ``end_effector``;
- `end_effector_path`: nav_msgs Path;
- `counterweights_array`: Float64MultiArray with a labelled layout, kg;
- `plan_status`: DiagnosticArray with one DiagnosticStatus;
- `plan_markers`: MarkerArray of anchors, cables, path and counterweights.

Every function takes the header (stamp and frame) from its caller, so that all outputs of
one plan share it. Points are the uniform samples of the trajectory: ``time_from_start`` is
t rounded to the nanosecond. The motion ends at rest (eq. 29), so the velocities of the last
point are set to exactly zero, as joint_trajectory_controller expects, and so are those of
the first point of a plan that starts at rest (`published_rates`; a plan with a start
velocity keeps it); everything else is the solver's value.

Inputs: `parse_goal_pose` and `parse_plan_request` turn requests into positions and a motion
time, raising ValueError with a message that says what is wrong.
"""

import json
import math
import re

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, Transform, Twist, Vector3
from nav_msgs.msg import Path
import numpy as np
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from ..core.limit_check import VIOLATION_TOL
from ..core.planning.config import check_fields, JOINT_FIELDS  # noqa: F401 (check_fields: API)
from ..core.report import reduction_percent

# Point fields of a JointTrajectory, in message order.
END_EFFECTOR_JOINT = 'end_effector'
# Name of the DiagnosticStatus of ~/plan_status.
STATUS_NAME = 'cable_balance_planner: plan'
# Label of the one dimension of ~/counterweights: one value per cable, kg.
COUNTERWEIGHT_LABEL = 'cable'
# Largest start speed component (m/s) of a plan that starts at rest: the boundary residual
# of a rest start (solver.bc_tol); a plan with a start velocity has a larger one.
REST_SPEED = 1e-7
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR}


# Control characters (C0, DEL, C1) and the Unicode line and paragraph separators.
# Longest frame_id a request may carry (characters); a longer one is a bad request.
MAX_FRAME_ID = 256
# Most characters of a request's field that a message quotes (`quote`), and of a status
# message as a whole (`bounded`).
QUOTE_LIMIT = 200
MAX_MESSAGE = 4000
_CONTROL = re.compile('[\x00-\x1f\x7f-\x9f\u2028\u2029]')
_ESCAPES = {'\n': '\\n', '\r': '\\r', '\t': '\\t'}


def escape(text):
    r"""
    Return `text` with its control characters written as escapes, so it stays one line.

    Newline, carriage return and tab become ``\n``, ``\r``, ``\t``; other control
    characters ``\xNN`` (``\u2028``, ``\u2029`` for the Unicode line separators).
    Strings taken from messages (frame ids, joint names) go through it before they reach
    a log line or a status.
    """
    def replace(match):
        char = match.group()
        code = ord(char)
        return _ESCAPES.get(char) or (f'\\x{code:02x}' if code < 0x100 else f'\\u{code:04x}')

    return _CONTROL.sub(replace, str(text))


def quote(text, limit=QUOTE_LIMIT):
    """
    Return `text` escaped (`escape`) and cut to `limit` characters for a message.

    A longer text keeps its first `limit` characters, followed by ``...`` and its length.
    """
    text = str(text)
    if len(text) > limit:
        return f'{escape(text[:limit])}... ({len(text)} characters)'
    return escape(text)


def bounded(message, limit=MAX_MESSAGE):
    """Return a status message cut to `limit` characters (with ``...`` and the cut size)."""
    if len(message) <= limit:
        return message
    return f'{message[:limit]}... ({len(message) - limit} more characters)'


def joint_names(prefix, n):
    """Return the joint names ``prefix_1 .. prefix_n``."""
    return [f'{prefix}_{i + 1}' for i in range(n)]


def duration(seconds):
    """Return a builtin_interfaces Duration of `seconds`, rounded to the nanosecond."""
    ns = int(round(float(seconds) * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def to_seconds(stamp):
    """Return the seconds of a builtin_interfaces Duration or Time."""
    return stamp.sec + stamp.nanosec * 1e-9


def starts_at_rest(trajectory):
    """Whether a sampled plan starts at rest: |X_dot(0)| <= `REST_SPEED` (no start velocity)."""
    return bool(np.max(np.abs(trajectory.X_dot[:, 0])) <= REST_SPEED)


def published_rates(rates, trajectory):
    """
    Return a copy of `rates` (k, m) of `trajectory` as published: the ends at rest exactly.

    The last column is zero (every plan ends at rest), the first too unless the plan has
    a start velocity (`starts_at_rest`).
    """
    rates = np.array(rates, dtype=float)
    rates[:, [0, -1] if starts_at_rest(trajectory) else [-1]] = 0.0
    return rates


def joint_trajectory(header, names, t, columns):
    """
    Build a JointTrajectory with one point per sample.

    Parameters
    ----------
    header : std_msgs.msg.Header
        Stamp and frame of the message.
    names : list of str
        Joint names, n of them.
    t : ndarray, shape (m,)
        Sample times, s, from 0.
    columns : dict
        Point field name (one of `JOINT_FIELDS`) -> ndarray, shape (n, m); fields left out
        stay empty.

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory

    """
    unknown = set(columns) - set(JOINT_FIELDS)
    if unknown:
        raise ValueError(f'unknown JointTrajectoryPoint field(s): {sorted(unknown)}')
    rows = {name: np.asarray(values, dtype=float).T.tolist()
            for name, values in columns.items()}
    points = []
    for k, tk in enumerate(t):
        point = JointTrajectoryPoint(time_from_start=duration(tk))
        for name, values in rows.items():
            setattr(point, name, values[k])
        points.append(point)
    return JointTrajectory(header=header, joint_names=list(names), points=points)


def pulley_trajectory(header, trajectory, fields=JOINT_FIELDS):
    """
    Return ~/pulley_trajectory: pulley angles beta (eq. 5), their rates and torques tau.

    Parameters
    ----------
    header : std_msgs.msg.Header
        Stamp and frame of the message.
    trajectory : Trajectory
        Uniform samples of the plan.
    fields : sequence of str
        Point fields to fill, a subset of `JOINT_FIELDS`; effort is the motor torque
        tau (eq. 27), N m.

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory

    """
    values = {'positions': trajectory.beta,
              'velocities': published_rates(trajectory.beta_dot, trajectory),
              'accelerations': trajectory.beta_ddot, 'effort': trajectory.tau}
    fields = check_fields(fields)
    return joint_trajectory(header, joint_names('pulley', trajectory.tau.shape[0]),
                            trajectory.t, {name: values[name] for name in fields})


def cable_trajectory(header, trajectory):
    """Return ~/cable_trajectory: cable lengths L (eq. 2), their rates, tensions T (eq. 15)."""
    return joint_trajectory(header, joint_names('cable', trajectory.T.shape[0]), trajectory.t, {
        'positions': trajectory.L, 'velocities': published_rates(trajectory.L_dot, trajectory),
        'accelerations': trajectory.L_ddot, 'effort': trajectory.T})


def end_effector_trajectory(header, trajectory):
    """Return ~/end_effector_trajectory: positions X, velocities and accelerations."""
    X_dot = published_rates(trajectory.X_dot, trajectory)
    points = [MultiDOFJointTrajectoryPoint(
        transforms=[Transform(translation=Vector3(x=x, y=y, z=z))],
        velocities=[Twist(linear=Vector3(x=vx, y=vy, z=vz))],
        accelerations=[Twist(linear=Vector3(x=ax, y=ay, z=az))],
        time_from_start=duration(tk))
        for tk, (x, y, z), (vx, vy, vz), (ax, ay, az) in zip(
            trajectory.t, trajectory.X.T.tolist(), X_dot.T.tolist(),
            trajectory.X_ddot.T.tolist())]
    return MultiDOFJointTrajectory(header=header, joint_names=[END_EFFECTOR_JOINT],
                                   points=points)


def end_effector_path(header, trajectory):
    """Return ~/end_effector_path; every pose carries the plan's header."""
    poses = []
    for x, y, z in trajectory.X.T.tolist():
        pose = PoseStamped(header=header)
        pose.pose.position = Point(x=x, y=y, z=z)
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    return Path(header=header, poses=poses)


def counterweights_array(counterweights):
    """Return ~/counterweights: kg, one per cable, in a layout labelled `COUNTERWEIGHT_LABEL`."""
    data = [float(m) for m in counterweights]
    msg = Float64MultiArray(data=data)
    msg.layout.dim = [MultiArrayDimension(label=COUNTERWEIGHT_LABEL, size=len(data),
                                          stride=len(data))]
    msg.layout.data_offset = 0
    return msg


def format_value(value):
    """
    Format a status value as a string that parses back to the same value.

    Floats use repr (exact round trip; NaN, inf and None become 'nan', 'inf'); sequences
    become JSON lists; booleans 'true' / 'false'.
    """
    if value is None:
        return 'nan'
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        items = [float(v) if isinstance(v, (float, np.floating)) else v
                 for v in np.asarray(value).tolist()]
        return json.dumps(items)
    return str(value)


def plan_status(header, level, message, values):
    """
    Return ~/plan_status: one DiagnosticStatus named `STATUS_NAME`.

    Parameters
    ----------
    header : std_msgs.msg.Header
        Stamp and frame of the message.
    level : {'OK', 'WARN', 'ERROR'}
        Diagnostic level.
    message : str
        What happened, in one line.
    values : dict
        Key -> value, each formatted by `format_value`.

    Returns
    -------
    diagnostic_msgs.msg.DiagnosticArray

    """
    status = DiagnosticStatus(level=LEVELS[level], name=STATUS_NAME, message=message,
                              hardware_id='',
                              values=[KeyValue(key=k, value=format_value(v))
                                      for k, v in values.items()])
    return DiagnosticArray(header=header, status=[status])


def result_values(result):
    """
    Return the plan_status key/values of a plan result (doc/node.md), in a fixed order.

    ``min_tension`` is the smallest tension of all cables, ``min_tension_cable`` its cable
    and ``min_tension_time`` its time; the per-cable values are in ``min_tension_per_cable``.
    """
    values = {'status': result.status, 'mode': result.mode, 'start': result.start,
              'goal': result.goal, 'final_time': result.final_time,
              'objective': result.objective,
              'objective_unbalanced': result.objective_unbalanced,
              'reduction_percent': reduction_percent(result),
              'balance_gap': result.balance_gap,
              'counterweights': result.counterweights,
              'active_bounds': list(result.active_bounds)}
    if result.min_tension is not None:
        i = int(np.argmin(result.min_tension))
        values.update(min_tension=float(result.min_tension[i]),
                      min_tension_cable=f'cable_{i + 1}',
                      min_tension_time=float(result.min_tension_time[i]),
                      min_tension_per_cable=result.min_tension,
                      tension_feasible=result.tension_feasible)
    if result.max_abs_torque is not None:
        values.update(max_abs_torque=result.max_abs_torque,
                      max_tension_per_cable=result.max_tension,
                      limits_feasible=result.limits_feasible,
                      active_limits=active_limits_json(result.active_limits))
    if result.max_abs_cable_speed is not None:
        values.update(max_abs_cable_speed=result.max_abs_cable_speed)
    values.update(constrained=result.constrained)
    if result.fastest_feasible_time is not None:
        values.update(fastest_feasible_time=result.fastest_feasible_time)
    checks = result.optimality_check.get('checks')
    if checks:
        if result.optimality_check.get('level') == 'objective_floor':
            verdict = 'passed: J within the objective floor'
        elif result.optimality_check.get('replaced'):
            verdict = 'replaced by a better minimum'
        elif all(c['passed'] for c in checks):
            verdict = 'passed'
        else:
            verdict = 'incomplete: no answer from the ' + ', '.join(
                c['check'] for c in checks if c['passed'] is None)
        values.update(optimality_check=verdict)
    values.update(solve_time_ms=result.solve_time_ms,
                  compare_time_ms=getattr(result, 'compare_time_ms', 0.0),
                  iterations=result.iterations, nodes=result.nodes,
                  max_residual=result.max_residual)
    return values


def active_limits_json(active_limits):
    """
    Return the active limits as the JSON list of the offline planner's ``active_limits``.

    Objects ``{"limit", "cable", "t_start", "t_end"}``; ``[]`` when none is active.
    """
    return json.dumps([{'limit': a['limit'],
                        'cable': None if a['cable'] is None else int(a['cable']),
                        't_start': float(a['t_start']), 't_end': float(a['t_end'])}
                       for a in active_limits])


def slack_report(result):
    """
    Describe where a plan's cable tensions fall below ``robot.min_tension``.

    Returns
    -------
    str or None
        None if every tension stays >= min_tension for the whole motion (to the limits'
        tolerance `VIOLATION_TOL`: a plan whose cable runs along its limit holds it to
        rounding); otherwise a sentence naming the cable with the smallest tension, that
        tension and its time, and the other cables that fall below.

    """
    if result.min_tension is None:
        return None
    limit = result.robot.min_tension
    low = np.flatnonzero(result.min_tension < limit - VIOLATION_TOL)
    if low.size == 0:
        return None
    i = int(low[np.argmin(result.min_tension[low])])
    text = (f'cable_{i + 1} would slacken: its tension falls to '
            f'{result.min_tension[i]:.4g} N at t = {result.min_tension_time[i]:.3f} s, below '
            f'min_tension {limit:g} N')
    others = [f'cable_{j + 1}' for j in low if j != i]
    if others:
        text += f' (also below: {", ".join(others)})'
    return text


def _color(r, g, b, a=1.0):
    return ColorRGBA(r=r, g=g, b=b, a=a)


def plan_markers(header, result, trajectory):
    """
    Return ~/markers: anchors, cables at the goal, the end-effector path, counterweights.

    The first marker is a DELETEALL, so that a plan's markers replace the last plan's.
    """
    anchors = [Point(x=x, y=y, z=z) for x, y, z in result.robot.P.tolist()]
    goal = Point(x=float(result.goal[0]), y=float(result.goal[1]), z=float(result.goal[2]))
    markers = [Marker(header=header, action=Marker.DELETEALL)]

    def add(ns, kind, **fields):
        marker = Marker(header=header, ns=ns, id=len(markers), type=kind, action=Marker.ADD,
                        **fields)
        marker.pose.orientation.w = 1.0
        markers.append(marker)
        return marker

    add('anchors', Marker.SPHERE_LIST, points=anchors, scale=Vector3(x=0.06, y=0.06, z=0.06),
        color=_color(0.6, 0.6, 0.6))
    add('cables', Marker.LINE_LIST, points=[p for a in anchors for p in (a, goal)],
        scale=Vector3(x=0.005), color=_color(0.9, 0.6, 0.1))
    add('end_effector_path', Marker.LINE_STRIP,
        points=[Point(x=x, y=y, z=z) for x, y, z in trajectory.X.T.tolist()],
        scale=Vector3(x=0.01), color=_color(0.1, 0.5, 1.0))
    add('end_effector', Marker.SPHERE, scale=Vector3(x=0.05, y=0.05, z=0.05),
        color=_color(0.1, 0.5, 1.0)).pose.position = goal
    for i, (anchor, mass) in enumerate(zip(anchors, result.counterweights)):
        text = add('counterweights', Marker.TEXT_VIEW_FACING, text=f'mc{i + 1} = {mass:.3f} kg',
                   scale=Vector3(z=0.08), color=_color(1.0, 1.0, 1.0))
        text.pose.position = Point(x=anchor.x, y=anchor.y, z=anchor.z + 0.12)
    return MarkerArray(markers=markers)


def check_frame(frame_id, expected, what):
    """Raise ValueError unless `frame_id` is empty (the configured frame) or `expected`."""
    if len(frame_id) > MAX_FRAME_ID:
        raise ValueError(f'{what} frame_id is {len(frame_id)} characters long, more than '
                         f'{MAX_FRAME_ID}')
    if frame_id and frame_id != expected:
        raise ValueError(f"{what} is in frame '{quote(frame_id)}', but the planner works in "
                         f"'{quote(expected)}' (parameter frame_id; an empty frame_id means "
                         'it)')


def _position(vector, what):
    X = np.array([vector.x, vector.y, vector.z], dtype=float)
    if not np.all(np.isfinite(X)):
        raise ValueError(f'{what} must be finite, got ({", ".join(f"{v:g}" for v in X)})')
    return X


def parse_goal_pose(msg, frame_id):
    """
    Return the goal position of a ~/goal_pose request (orientation is ignored).

    Parameters
    ----------
    msg : geometry_msgs.msg.PoseStamped
        The request.
    frame_id : str
        The planner's frame.

    Returns
    -------
    ndarray, shape (3,)

    Raises
    ------
    ValueError
        For a foreign frame or a non-finite position.

    """
    check_frame(msg.header.frame_id, frame_id, 'goal_pose')
    return _position(msg.pose.position, 'goal_pose position')


def parse_plan_request(msg, frame_id):
    """
    Return (start, goal, final_time) of a ~/plan_request.

    Parameters
    ----------
    msg : trajectory_msgs.msg.MultiDOFJointTrajectory
        Exactly two points, each with one transform (the end effector; only the
        translation is used): points[0] the start at time_from_start 0, points[1] the goal
        at time_from_start = tf.
    frame_id : str
        The planner's frame.

    Returns
    -------
    start, goal : ndarray, shape (3,)
    final_time : float

    Raises
    ------
    ValueError
        For a foreign frame, a number of points other than two, a point without exactly
        one transform, a start time other than 0, tf <= 0 or a non-finite position.

    """
    check_frame(msg.header.frame_id, frame_id, 'plan_request')
    if len(msg.points) != 2:
        raise ValueError('plan_request must have exactly 2 points (start at time_from_start '
                         f'0, goal at tf), got {len(msg.points)}')
    for i, point in enumerate(msg.points):
        if len(point.transforms) != 1:
            raise ValueError(f'plan_request points[{i}] must hold one transform (the end '
                             f'effector), got {len(point.transforms)}')
    t0, tf = (to_seconds(p.time_from_start) for p in msg.points)
    if t0 != 0.0:
        raise ValueError(f'plan_request points[0].time_from_start must be 0 s, got {t0:g}')
    if not math.isfinite(tf) or tf <= 0.0:
        raise ValueError('plan_request final time points[1].time_from_start must be > 0 s, '
                         f'got {tf:g}')
    start = _position(msg.points[0].transforms[0].translation, 'plan_request start')
    goal = _position(msg.points[1].transforms[0].translation, 'plan_request goal')
    return start, goal, tf


def describe_plan(result):
    """Return a one-line summary of a successful plan."""
    fmt = format_value
    text = (f'planned {fmt(result.start)} -> {fmt(result.goal)} m in {result.final_time:g} s '
            f'({result.mode}): J = {result.objective:.4g} (N m)^2 s')
    if result.objective_unbalanced is not None:
        text += (f', unbalanced {result.objective_unbalanced:.4g}, reduction '
                 f'{reduction_percent(result):.1f} %')
    masses = ', '.join(f'{m:.4g}' for m in result.counterweights)
    return text + f'; counterweights [{masses}] kg; min tension ' \
        f'{float(np.min(result.min_tension)):.4g} N'
