"""
Tasks on ``~/plan_request``: a MultiDOFJointTrajectory with more than two points.

points[0] is the start (time_from_start 0) and points[k] waypoint k at its cumulative
time_from_start, so the request is a task of K = len(points) - 1 rest-to-rest moves
(`core.planning.task.plan_task`). The node plans it in its mode (balanced: one set of masses for
the whole task; fixed: parameter ``counterweights``) and publishes the moves back to back
as one trajectory per output topic (`TaskResult.sample_rate`: one time_from_start axis,
rest at every waypoint), one ``~/counterweights`` and one ``~/plan_status`` whose key/values
give the totals and the per-move J (`task_values`).

The conversions are pure functions (`is_task_request`, `parse_task_request`, `task_values`,
`describe_task`), tested without a ROS graph; `serve_task` is the node's path for such a
request.
"""

import math

import numpy as np
from std_msgs.msg import Header

from . import messages
from ..core.planning.task import plan_task


def is_task_request(msg):
    """Whether a ~/plan_request message is a task (more than two points)."""
    return len(msg.points) > 2


def check_moves(msg, max_moves):
    """
    Refuse a ~/plan_request of more than `max_moves` moves (before its points are read).

    Raises
    ------
    ValueError
        Naming the number of points and the parameter ``max_moves``.

    """
    moves = len(msg.points) - 1
    if moves > max_moves:
        raise ValueError(f'plan_request has {len(msg.points)} points ({moves} moves), more '
                         f'than max_moves {max_moves} (parameter max_moves)')


def parse_task_request(msg, frame_id):
    """
    Return (waypoints, times) of a task request.

    Parameters
    ----------
    msg : trajectory_msgs.msg.MultiDOFJointTrajectory
        At least two points, each with one transform (only the translation is used):
        points[0] the start at time_from_start 0, points[k] waypoint k at its cumulative
        time_from_start, strictly increasing.
    frame_id : str
        The planner's frame.

    Returns
    -------
    waypoints : list of ndarray, shape (3,)
        K + 1 positions.
    times : list of float
        K motion times, the differences of the time_from_start values, s.

    Raises
    ------
    ValueError
        Naming the point (``points[k]``) that is wrong: a foreign frame, fewer than two
        points, a point without exactly one transform, a start time other than 0, a time
        not after the one before, or a non-finite position.

    """
    messages.check_frame(msg.header.frame_id, frame_id, 'plan_request')
    if len(msg.points) < 2:
        raise ValueError('plan_request must have at least 2 points (start at time_from_start '
                         f'0, then each waypoint at its time), got {len(msg.points)}')
    waypoints, stamps = [], []
    for k, point in enumerate(msg.points):
        if len(point.transforms) != 1:
            raise ValueError(f'plan_request points[{k}] must hold one transform (the end '
                             f'effector), got {len(point.transforms)}')
        waypoints.append(messages._position(point.transforms[0].translation,
                                            f'plan_request points[{k}]'))
        stamps.append(messages.to_seconds(point.time_from_start))
    if stamps[0] != 0.0:
        raise ValueError(f'plan_request points[0].time_from_start must be 0 s, got '
                         f'{stamps[0]:g}')
    times = []
    for k in range(1, len(stamps)):
        tf = stamps[k] - stamps[k - 1]
        if not math.isfinite(tf) or tf <= 0.0:
            raise ValueError(f'plan_request points[{k}].time_from_start ({stamps[k]:g} s) '
                             f'must be after points[{k - 1}] ({stamps[k - 1]:g} s)')
        times.append(tf)
    return waypoints, times


def task_values(result):
    """
    Return the plan_status key/values of a task, in a fixed order.

    Totals under the keys of a single plan (``objective``, ``objective_unbalanced``,
    ``reduction_percent``, ``counterweights``, ``min_tension``, ...) plus ``moves`` (K),
    ``waypoints``, ``times``, ``objective_per_move_optimal`` (the lower bound) and the
    per-move lists ``move_objective``, ``move_objective_unbalanced`` and
    ``move_objective_per_move_optimal``.
    """
    J, J0 = result.objective, result.objective_unbalanced
    reduction = 100.0 * (1.0 - J / J0) if J0 and math.isfinite(J) else None
    values = {'status': result.status, 'mode': result.mode, 'moves': len(result.times),
              'waypoints': result.waypoints.ravel(), 'times': result.times,
              'final_time': result.final_time, 'objective': J, 'objective_unbalanced': J0,
              'objective_per_move_optimal': result.objective_per_move_optimal,
              'reduction_percent': reduction,
              'counterweights': result.counterweights if result.counterweights is not None
              else [], 'active_bounds': list(result.active_bounds)}
    if result.moves:
        values['move_objective'] = [m.objective for m in result.moves]
        values['move_objective_unbalanced'] = [
            math.nan if m.objective_unbalanced is None else m.objective_unbalanced
            for m in result.moves]
    if result.per_move_optimal:
        values['move_objective_per_move_optimal'] = [m.objective
                                                     for m in result.per_move_optimal]
    T_min = result.min_tension
    if T_min is not None:
        i = int(T_min.argmin())
        values.update(min_tension=float(T_min[i]), min_tension_cable=f'cable_{i + 1}',
                      min_tension_per_cable=T_min, tension_feasible=result.tension_feasible)
    values.update(solve_time_ms=result.solve_time_ms, iterations=result.iterations,
                  solves=result.solves)
    return values


def describe_task(result):
    """Return a one-line summary of a successful task."""
    text = (f'planned a task of {len(result.times)} moves in {result.final_time:g} s '
            f'({result.mode}): J = {result.objective:.4g} (N m)^2 s')
    if result.objective_unbalanced is not None:
        text += (f', unbalanced {result.objective_unbalanced:.4g}, reduction '
                 f'{100.0 * (1.0 - result.objective / result.objective_unbalanced):.1f} %')
    if result.objective_per_move_optimal is not None:
        text += f', per-move optima {result.objective_per_move_optimal:.4g}'
    masses = ', '.join(f'{m:.4g}' for m in result.counterweights)
    return text + f'; counterweights [{masses}] kg; min tension ' \
        f'{float(result.min_tension.min()):.4g} N'


def slack_report(result):
    """Describe the first move whose cable tension falls below min_tension, or None."""
    for k, move in enumerate(result.moves):
        text = messages.slack_report(move)
        if text:
            return f'move {k + 1}: {text}'
    return None


def serve_task(node, request):
    """
    Plan a task request and publish it: the node's path for a request of K + 1 > 2 points.

    ``request.task`` holds the waypoints and their cumulative times (parsed and checked
    against ``max_final_time`` and ``max_samples`` on receipt). Uses the node's current
    configuration and its publishing helpers, so the outputs, their header, the recording
    and the status follow the same rules as a two-point plan. The single-move solves run
    in the node's worker thread, one after the other.
    """
    config = node._config
    p = config.params
    waypoints, stamps = request.task.waypoints, request.task.times
    try:
        counterweights = (p['counterweights'] or None) if p['mode'] == 'fixed' else None
        result = plan_task(waypoints, np.diff(stamps), mode=p['mode'],
                           counterweights=counterweights, robot=config.robot,
                           compare=p['compare'], **config.options.__dict__)
    except ValueError as error:
        node._answer(request, 'ERROR', f'bad request: {error}')
        return
    values = task_values(result)
    if not result.success:
        node._answer(request, 'ERROR', f'task failed ({result.status}): {result.message}',
                     values)
        return
    slack = slack_report(result)
    if slack and p['reject_slack_plans']:
        node._answer(request, 'ERROR', f'plan not published: {slack} '
                     '(parameter reject_slack_plans)', values)
        return
    if request.answered:            # given up at shutdown meanwhile
        return
    trajectory = result.sample_rate(p['sample_rate'])
    header = Header(stamp=node._stamp(p['stamp_policy']), frame_id=p['frame_id'])
    node._publish_plan(header, result, trajectory, p['pulley_trajectory_fields'])
    node._start = result.goal.copy()
    values['samples'] = trajectory.t.size
    notes = [] if slack is None else [f'WARNING {slack}']
    node._answer(request, 'WARN' if slack else 'OK',
                 '; '.join([describe_task(result)] + notes), values, header)
