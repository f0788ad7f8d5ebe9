"""Plain-data views of a PlanResult: the JSON object (doc/cli.md) and the result table."""

import math

import numpy as np


def fixed(value, spec):
    """
    Format `value` with `spec` (e.g. ``'.2f'``); a value that rounds to zero has no sign.

    ``format(-0.001, '.2f')`` is ``'-0.00'``: a tension of -1e-9 N (rounding at a limit)
    then reads as a slack cable. Here it is ``'0.00'``.
    """
    text = format(value, spec)
    try:
        zero = float(text) == 0.0
    except ValueError:          # not a plain number (a unit, a thousands separator)
        zero = False
    return text[1:] if zero and text.startswith('-') else text


def reduction_percent(result):
    """Reduction of J against the unbalanced robot, percent (NaN if unknown)."""
    J, J0 = result.objective, result.objective_unbalanced
    if J0 is None or not math.isfinite(J0) or J0 <= 0.0 or not math.isfinite(J):
        return float('nan')
    return 100.0 * (1.0 - J / J0)


def summary(result):
    """Scalars and per-cable values of a result, JSON-ready (NaN becomes None)."""
    feasible_data = result.min_tension is not None
    return _clean({
        'status': result.status,
        'message': result.message,
        'mode': result.mode,
        'objective': result.objective,
        'objective_unbalanced': result.objective_unbalanced,
        'reduction_percent': reduction_percent(result),
        'counterweights': result.counterweights,
        'start': result.start,
        'goal': result.goal,
        'start_velocity': result.start_velocity,
        'final_time': result.final_time,
        'min_tension': float(np.min(result.min_tension)) if feasible_data else None,
        'min_tension_per_cable': result.min_tension,
        'min_tension_time': result.min_tension_time,
        'max_tension_per_cable': result.max_tension,
        'max_abs_torque': result.max_abs_torque,
        'max_abs_cable_speed': result.max_abs_cable_speed,
        'tension_feasible': result.tension_feasible,
        'limits_feasible': result.limits_feasible,
        'limits': limits_of(result.robot),
        'active_limits': list(result.active_limits),
        'constrained': result.constrained,
        'fastest_feasible_time': result.fastest_feasible_time,
        'active_bounds': list(result.active_bounds),
        'dJ_dmc': result.dJ_dmc,
        'unbalanced_status': result.unbalanced_status,
        'balance_gap': result.balance_gap,
        'optimality_check': result.optimality_check,
        'solve_time_ms': result.solve_time_ms,
        'compare_time_ms': result.compare_time_ms,
        'iterations': result.iterations,
        'nodes': result.nodes,
        'max_residual': result.max_residual,
    })


def limits_of(robot):
    """Return the robot's limits, JSON-ready (None for a limit that is off)."""
    return _clean({'min_tension': robot.min_tension, 'max_tension': robot.max_tension,
                   'max_torque': list(robot.max_torque), 'min_height': robot.min_height,
                   'max_speed': list(robot.max_speed)})


def to_json_dict(result, samples=101):
    """Return the JSON object of the offline planner (doc/cli.md), with the trajectory."""
    out = summary(result)
    if result.has_plan:
        tr = result.sample(samples)
        out['trajectory'] = _clean({
            't': tr.t, 'position': tr.X.T, 'velocity': tr.X_dot.T,
            'acceleration': tr.X_ddot.T, 'torque': tr.tau.T, 'tension': tr.T.T,
            'pulley_angle': tr.beta.T, 'cable_length': tr.L.T})
    return out


def format_table(result):
    """Format a table like the paper's Tables 3-4: objectives, counterweights, tensions."""
    fmt = _vector
    moving = np.any(result.start_velocity)
    start = (f'{fmt(result.start)} m moving at {fmt(result.start_velocity)} m/s' if moving
             else f'{fmt(result.start)}')
    lines = [f'plan {start} -> {fmt(result.goal)} m in {result.final_time:g} s, '
             f'mode {result.mode}: {result.status}']
    if not result.has_plan:
        lines.append(f'  {result.message}')
        if result.fastest_feasible_time is not None:
            lines.append(f'  fastest feasible motion time {result.fastest_feasible_time:.3f} s')
        return '\n'.join(lines)
    J0 = result.objective_unbalanced
    lines += [
        f'  objective J unbalanced      {_number(J0, ".4f")} (N m)^2 s',
        f'  objective J {result.mode:<16s}{fixed(result.objective, ".4f")} (N m)^2 s',
        f'  reduction                   {_number(reduction_percent(result), ".1f")} %',
        f'  balance gap                 {_number(result.balance_gap, ".2e")} (J / J_unb)',
        '  counterweights              ' + '  '.join(
            f'mc{i + 1} = {fixed(m, ".4f")}' for i, m in enumerate(result.counterweights))
        + ' kg',
        f'  active bounds               {list(result.active_bounds) or "none"}',
        '  min tension                 ' + '  '.join(
            f'T{i + 1} = {fixed(T, ".2f")} N @ {fixed(t, ".3f")} s' for i, (T, t) in
            enumerate(zip(result.min_tension, result.min_tension_time))),
        '  max |torque|                ' + '  '.join(
            f'tau{i + 1} = {fixed(v, ".3f")}' for i, v in enumerate(result.max_abs_torque))
        + ' N m',
        *_speed_line(result.max_abs_cable_speed),
        f'  limits                      {"kept" if result.limits_feasible else "VIOLATED"}'
        f' ({_limits_text(result.robot)})',
        '  active limits               ' + (', '.join(
            f"{a['limit']}{'' if a['cable'] is None else ' cable ' + str(a['cable'])} "
            f"{a['t_start']:.3f}-{a['t_end']:.3f} s" for a in result.active_limits[:6])
            + (' ...' if len(result.active_limits) > 6 else '') or 'none'),
        f'  solve time                  {result.solve_time_ms:.1f} ms '
        f'({result.iterations} iterations, {result.nodes} nodes, '
        f'max residual {result.max_residual:.1e})',
    ]
    return '\n'.join(lines)


def _speed_line(speeds):
    """Return the table's line of the largest cable speeds (none if unknown)."""
    if speeds is None:
        return []
    return ['  max |cable speed|           ' + '  '.join(
        f'v{i + 1} = {v:.3f}' for i, v in enumerate(speeds)) + ' m/s']


def _limits_text(robot):
    tau = sorted(set(robot.max_torque))
    parts = [f'T in [{robot.min_tension:g}, {robot.max_tension:g}] N',
             f"|tau| <= {', '.join(f'{v:g}' for v in tau)} N m",
             f'z >= {robot.min_height:g} m']
    speed = sorted(set(robot.max_speed))
    if any(math.isfinite(v) for v in speed):
        parts.append(f"|L_dot| <= {', '.join(f'{v:g}' for v in speed)} m/s")
    return '; '.join(parts)


def _vector(v):
    return '(' + ', '.join(f'{x:g}' for x in v) + ')'


def _number(value, spec):
    return 'n/a' if value is None or not math.isfinite(value) else fixed(value, spec)


def _clean(value):
    """Convert arrays to lists and non-finite floats to None, recursively."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value
