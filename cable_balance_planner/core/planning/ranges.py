"""
The physically meaningful range of every numeric parameter, and its one check.

The parameters file, the node's parameter callback and the offline programs refuse a value
outside its range with one line naming the parameter and the range (`check_range`).
"""

# Physically meaningful ranges of the numeric parameters: name -> (low, high, unit, the
# infinity allowed beyond them: .inf/-.inf, none). Closed bounds; a value outside is
# refused naming the parameter and its range (`check_range`). They keep every number of a
# plan far from overflow: forces below ~1e9 N, times below an hour.
RANGES = {
    'robot.side_length': (0.01, 1000.0, 'm', None),
    'robot.anchor_height': (-1000.0, 1000.0, 'm', None),
    'robot.anchors': (-1000.0, 1000.0, 'm', None),          # each coordinate
    'robot.mass': (0.001, 10000.0, 'kg', None),
    'robot.pulley_radius': (0.001, 10.0, 'm', None),
    'robot.pulley_inertia': (0.0, 1000.0, 'kg m^2', None),
    'robot.damping': (0.0, 10000.0, 'N m s', None),
    'robot.gravity': (0.1, 100.0, 'm/s^2', None),
    'robot.counterweight_max': (0.0, 1e5, 'kg', '.inf'),
    'robot.min_tension': (-1e7, 1e7, 'N', '-.inf'),
    'robot.max_tension': (0.0, 1e7, 'N', '.inf'),
    'robot.max_torque': (0.0, 1e6, 'N m', '.inf'),
    'robot.min_height': (-1000.0, 1000.0, 'm', '-.inf'),
    'robot.max_speed': (0.001, 1000.0, 'm/s', '.inf'),
    'solver.tol': (1e-10, 1.0, '', None),
    'solver.bc_tol': (1e-14, 1.0, '', None),
    'solver.max_nodes': (10, 50_000, 'nodes', None),
    'solver.initial_nodes': (3, 2000, 'nodes', None),
    'solver.time_budget': (0.001, 600.0, 's', None),
    'solver.kkt_tol': (1e-12, 1e3, '(N m)^2 s / kg', None),
    'solver.max_active_set_iterations': (1, 100, 'solves', None),
    'solver.balance_tolerance': (0.0, 1.0, '', None),
    'final_time': (0.001, 3600.0, 's', None),
    'sample_rate': (0.001, 10000.0, 'Hz', None),
    'max_final_time': (0.001, 3600.0, 's', None),
    'max_samples': (2, 1_000_000, 'points', None),
    'queue_size': (1, 10_000, 'requests', None),
    'max_moves': (1, 10_000, 'moves', None),
    'state_timeout': (0.001, 3600.0, 's', None),
    'replan_margin': (0.0, 60.0, 's', None),
}
# Most cables of a robot (the compiled exact law's CBP_PDAS_MAX_CABLES, indirect/pdas.c).
MAX_CABLES = 16
# Most points of one sampled trajectory, in any program (the range of max_samples).
MAX_SAMPLES = RANGES['max_samples'][1]
# Heaviest counterweight of any program, kg (the range of robot.counterweight_max).
MAX_COUNTERWEIGHT = RANGES['robot.counterweight_max'][1]
# Longest motion of a move or a task that any program plans (the range of final_time), s.
MAX_MOTION_TIME = RANGES['final_time'][1]


def check_range(name, value):
    """
    Return `value` if it lies in the range of parameter `name` (`RANGES`).

    Raises
    ------
    ValueError
        ``robot.mass must be from 0.001 to 10000 kg, got 1e+300``; NaN is refused too.

    """
    low, high, unit, beyond = RANGES[name]
    if beyond is not None and value == float(beyond.replace('.', '')):
        return value
    if not (low <= value <= high):      # NaN fails too
        unit = f' {unit}' if unit else ''
        extra = f' (or {beyond}: none)' if beyond else ''
        raise ValueError(f'{name} must be from {low:g} to {high:g}{unit}{extra}, got '
                         f'{value:g}')
    return value
