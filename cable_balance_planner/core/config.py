"""
The one place where `config/robot.yaml` becomes RobotParameters and SolverOptions.

The file is a ROS 2 parameters file::

    cable_balance_planner:
      ros__parameters:
        robot: {side_length: 2.0, anchor_height: 1.5, mass: 3.0, ...}
        solver: {tol: 1e-4, time_budget: 2.0, ...}
        mode: balanced
        ...

Nested keys are flattened with dots, as ROS 2 does (``robot.mass``). The node declares the
same names as ROS parameters and calls `robot_from_params` / `options_from_params` on them.
"""

from dataclasses import dataclass
import math

import numpy as np

from .bvp import SolverOptions
from .robot import RobotParameters, triangle_anchors

NODE_NAME = 'cable_balance_planner'

# Robot parameters: name -> (RobotParameters field, default, description).
ROBOT_PARAMETERS = {
    'robot.side_length': (None, 2.0, 'a, side of the anchor triangle of eq. (1), m'),
    'robot.anchor_height': (None, 1.5, 'h, height of the pulleys, m'),
    'robot.anchors': (None, [], 'anchors as x1, y1, z1, x2, ... (3 n values, n >= 3), m; '
                                'empty: the eq. (1) triangle'),
    'robot.mass': ('mass', 3.0, 'm, end-effector mass, kg'),
    'robot.pulley_radius': ('pulley_radius', 0.03, 'r, pulley radius, m'),
    'robot.pulley_inertia': ('pulley_inertia', 0.001, "j', pulley inertia, kg m^2"),
    'robot.damping': ('damping', 0.01, 'c, pulley viscous damping, N m s'),
    'robot.gravity': ('gravity', 9.81, 'g, gravitational acceleration, m/s^2'),
    'robot.counterweight_max': ('counterweight_max', math.inf,
                                'mc_max, upper bound of each counterweight, kg (.inf: none)'),
    'robot.min_tension': ('min_tension', 0.0, 'T_min, smallest admissible cable tension, N '
                                              '(-.inf: none)'),
    'robot.max_tension': ('max_tension', math.inf, "T_max, the cables' rated load, N "
                                                   '(.inf: none)'),
    'robot.max_torque': ('max_torque', math.inf, 'tau_max, motor saturation, N m: one value '
                                                 'or one per cable (.inf: none)'),
    'robot.min_height': ('min_height', 0.0, 'z_min, the floor: start, goal and motion keep '
                                            'z >= z_min, m (-.inf: none)'),
}
# Solver parameters: name -> (SolverOptions field, default, description).
_SOLVER_DOCS = {
    'tol': 'solve_bvp relative residual tolerance',
    'bc_tol': 'solve_bvp boundary-condition tolerance',
    'max_nodes': 'largest solve_bvp mesh',
    'initial_nodes': 'nodes of the initial mesh',
    'time_budget': 'seconds after which a solve gives up',
    'kkt_tol': 'tolerance of the counterweight KKT check, (N m)^2 s / kg',
    'max_active_set_iterations': 'largest number of active-set solves',
}
SOLVER_PARAMETERS = {
    f'solver.{name}': (name, SolverOptions.__dataclass_fields__[name].default, doc)
    for name, doc in _SOLVER_DOCS.items()
}
# Task and node parameters: name -> (default, description).
TASK_PARAMETERS = {
    'mode': ('balanced', "'balanced' (optimise counterweights) or 'fixed'"),
    'counterweights': ([], 'fixed-mode counterweights, kg, one per cable; empty: zeros'),
    'final_time': (1.0, 'motion time tf of a goal_pose request, s'),
    'start_position': ([0.5, -0.3, 1.1], 'start of the first goal_pose plan, m'),
    'frame_id': ('world', 'frame of all published poses and markers'),
    'sample_rate': (100.0, 'sampling rate of published trajectories, Hz'),
    'record': (True, 'record requests and results to MCAP'),
    'record_dir': ('recordings', 'directory of the recordings'),
    # Node only (the offline planner ignores them).
    'reject_slack_plans': (True, 'a plan whose cable tension falls below robot.min_tension is '
                                 'not published (ERROR status); false: published with WARN'),
    'pulley_trajectory_fields': (['positions', 'velocities', 'accelerations', 'effort'],
                                 'fields filled in ~/pulley_trajectory points, a non-empty '
                                 'subset of positions, velocities, accelerations, effort'),
    'stamp_policy': ('plan_time', "header stamp of all outputs of a plan: 'plan_time' (when "
                                  "it is published) or 'zero' (start on receipt)"),
    'compare': (True, 'also plan the task unbalanced for objective_unbalanced and '
                      'reduction_percent (published in plan_status, after the trajectories)'),
    'queue_size': (10, 'requests that may wait while a plan is solved; more get an ERROR'),
    'max_final_time': (60.0, 'largest tf a request may ask for, s; a longer one gets an ERROR'),
    'max_samples': (100000, 'largest number of points of one plan (tf x sample_rate + 1)'),
}
ALL_PARAMETERS = {**{k: v[1:] for k, v in ROBOT_PARAMETERS.items()},
                  **{k: v[1:] for k, v in SOLVER_PARAMETERS.items()}, **TASK_PARAMETERS}


@dataclass(frozen=True)
class PlannerConfig:
    """Everything a config file sets: the robot, the solver options, the task defaults."""

    robot: RobotParameters
    options: SolverOptions
    params: dict


def flatten(mapping, prefix=''):
    """Flatten nested dicts to dotted keys, as ROS 2 parameter names are."""
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def robot_from_params(params):
    """Build RobotParameters from flat parameters (missing ones take their defaults)."""
    values = {k: params.get(k, d) for k, (_, d, _) in ROBOT_PARAMETERS.items()}
    anchors = values['robot.anchors']
    if anchors is None or len(anchors) == 0:
        a, h = (_number(values, k) for k in ('robot.side_length', 'robot.anchor_height'))
        if a <= 0.0:
            raise ValueError(f'robot.side_length must be > 0, got {a:g}')
        anchors = triangle_anchors(a, h)
    else:
        try:
            anchors = np.array(anchors, dtype=float)
        except (TypeError, ValueError):
            raise ValueError('robot.anchors must be a list of numbers') from None
        if anchors.ndim != 1 or anchors.size % 3 or anchors.size < 9:
            raise ValueError('robot.anchors must hold 3 n numbers (x, y, z of each anchor, '
                             f'n >= 3), got {anchors.size}')
        anchors = anchors.reshape(-1, 3)
    fields = {field: (_numbers(values, k) if field == 'max_torque' else _number(values, k))
              for k, (field, _, _) in ROBOT_PARAMETERS.items() if field}
    try:
        return RobotParameters(anchors=anchors, **fields)
    except ValueError as error:
        raise ValueError(f'robot.{error}') from None


def options_from_params(params):
    """Build SolverOptions from flat parameters (missing ones take their defaults)."""
    fields = {}
    for key, (field, default, _) in SOLVER_PARAMETERS.items():
        value = params.get(key, default)
        fields[field] = value if isinstance(default, int) else _number({key: value}, key)
    try:
        return SolverOptions(**fields)
    except ValueError as error:
        raise ValueError(f'solver.{error}') from None


def config_from_params(params):
    """Check flat parameters and build the PlannerConfig; unknown names are an error."""
    unknown = sorted(set(params) - set(ALL_PARAMETERS))
    if unknown:
        raise ValueError(f'unknown parameter(s): {", ".join(unknown)}')
    task = {k: params.get(k, d) for k, (d, _) in TASK_PARAMETERS.items()}
    return PlannerConfig(robot_from_params(params), options_from_params(params), task)


def load_config(path):
    """
    Read a ROS 2 parameters file and return its PlannerConfig.

    Raises
    ------
    ValueError
        If the file cannot be read, is not YAML of the expected form, or holds an invalid
        or unknown parameter; the message names the file and the problem.

    """
    import yaml

    try:
        with open(path) as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read config {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'config {path} is not valid YAML: {_one_line(error)}') from None
    try:
        params = document[NODE_NAME]['ros__parameters']
        if not isinstance(params, dict):
            raise TypeError
    except (TypeError, KeyError):
        raise ValueError(f"config {path} must hold '{NODE_NAME}: ros__parameters: ...'") \
            from None
    try:
        return config_from_params(flatten(params))
    except ValueError as error:
        raise ValueError(f'config {path}: {error}') from None


def _number(values, key):
    value = values[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{key} must be a number, got {value!r}')
    return float(value)


def _numbers(values, key):
    """Return one number, or a list of numbers, as floats."""
    value = values[key]
    if isinstance(value, (list, tuple)):
        if len(value) == 1:
            return _number({key: value[0]}, key)
        return [_number({key: v}, key) for v in value]
    return _number(values, key)


def _one_line(error):
    return ' '.join(str(error).split())
