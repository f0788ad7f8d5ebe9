"""
The one place where `config/robot.yaml` becomes RobotParameters and SolverOptions.

The file is a ROS 2 parameters file::

    cable_balance_planner:        # or /cable_balance_planner: or /**: (any node)
      ros__parameters:
        robot: {side_length: 2.0, anchor_height: 1.5, mass: 3.0, ...}
        solver: {tol: 1.0e-4, time_budget: 2.0, ...}
        mode: balanced
        ...

Nested keys are flattened with dots, as ROS 2 does (``robot.mass``). The node declares the
same names as ROS parameters and calls `robot_from_params` / `options_from_params` on them.

The offline planner (`load_config`), the node (its ``--params-file``, checked before
``rclpy.init`` by ``ros.params.check_command_line``) and the replay of a recording
(`config_from_yaml_text` of the parameters the bag recorded, written by `params_to_yaml`)
read a file the same way:

- the sections that apply are those whose header names the node as ROS 2 matches it:
  ``cable_balance_planner``, ``/cable_balance_planner``, ``/**``, ``/*``,
  ``/**/cable_balance_planner``; other nodes' sections are ignored; later sections
  override earlier ones, key by key (as rclpy does);
- an unknown name is an error with the closest known name as a suggestion;
- an integer is accepted where a float is expected (``mass: 3``), and ``1e-4`` is a float
  (as in YAML 1.2 and in rcl's parser);
- an array mixing integers and floats is refused (rcl refuses it: write ``1.0``, not ``1``).
"""

from dataclasses import dataclass
import difflib
import math
import re

import numpy as np
import yaml

from .ranges import check_range, MAX_CABLES, MAX_COUNTERWEIGHT
from ..indirect.bvp import SolverOptions
from ..model.robot import RobotParameters, triangle_anchors
from ..result import MODES

NODE_NAME = 'cable_balance_planner'
# Name of the MCAP Metadata record in which the node's recording holds the parameters it ran
# with (one key, PARAMETERS_KEY: a parameters file written by `params_to_yaml`).
PARAMETERS_METADATA = 'cable_balance_planner.parameters'
PARAMETERS_KEY = 'yaml'
# Header stamp policies of the node's outputs; fields of a ~/pulley_trajectory point.
STAMP_POLICIES = ('plan_time', 'zero')
# Where a goal_pose starts (parameter start_source).
START_SOURCES = ('auto', 'measured', 'last_goal')
JOINT_FIELDS = ('positions', 'velocities', 'accelerations', 'effort')
# Parameters that every rclpy node declares: accepted in a file, not used by the planner.
ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')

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
    'robot.max_speed': ('max_speed', math.inf, 'v_max, motor speed limit in m/s of cable: '
                                               '|L_dot_i| <= v_max_i along the motion; one '
                                               'value or one per cable (.inf: none)'),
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
    'balance_tolerance': 'balanced mode: a certified gap J / J_unb at most this is a success '
                         '(0: off)',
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
    # Closed loop (node only): the measured state and replanning in motion.
    'start_source': ('auto', "start of a goal_pose: 'measured' (the joint state), 'last_goal' "
                             "(the end of the last plan) or 'auto' (measured once a joint "
                             'state has been received, last_goal until then)'),
    'joint_states_topic': ('/joint_states', 'sensor_msgs/JointState topic of the pulley angles '
                                            'and rates (joints pulley_1..n); set at start-up'),
    'state_timeout': (0.5, 'a measured state older than this is refused (ERROR), s'),
    'replan_margin': (0.1, 'a goal received while a trajectory executes is planned from its '
                           'state this far ahead and stamped so, s'),
    'max_moves': (100, 'largest number of moves of one task request (points - 1); more get '
                       'an ERROR'),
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
        a, h = (check_range(k, _number(values, k))
                for k in ('robot.side_length', 'robot.anchor_height'))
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
        if anchors.size > 3 * MAX_CABLES:
            raise ValueError(f'robot.anchors must hold at most {MAX_CABLES} anchors (3 '
                             f'{MAX_CABLES} numbers), got {anchors.size // 3}')
        for value in anchors:
            check_range('robot.anchors', float(value))
        anchors = anchors.reshape(-1, 3)
    per_cable = ('max_torque', 'max_speed')
    fields = {field: (_numbers(values, k) if field in per_cable else _number(values, k))
              for k, (field, _, _) in ROBOT_PARAMETERS.items() if field}
    for key, (field, _, _) in ROBOT_PARAMETERS.items():
        if field:
            for value in np.atleast_1d(fields[field]):
                check_range(key, float(value))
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
        if not isinstance(value, bool) and isinstance(value, (int, float)):
            check_range(key, value)
    try:
        return SolverOptions(**fields)
    except ValueError as error:
        raise ValueError(f'solver.{error}') from None


def config_from_params(params):
    """Check flat parameters and build the PlannerConfig; unknown names are an error."""
    unknown = [k for k in params if k not in ALL_PARAMETERS and k not in ROS_PARAMETERS]
    if unknown:
        raise ValueError(unknown_parameters(unknown))
    task = {k: params.get(k, d) for k, (d, _) in TASK_PARAMETERS.items()}
    return PlannerConfig(robot_from_params(params), options_from_params(params), task)


def unknown_parameters(names):
    """
    Return the message for unknown parameter names, with the closest known name of each.

    ``unknown parameter robot.side_lenght (did you mean robot.side_length?)``
    """
    known = list(ALL_PARAMETERS) + list(ROS_PARAMETERS)
    parts = []
    for name in names:
        # the last part among the names of the same group, else the whole name
        group, _, leaf = name.rpartition('.')
        leaves = {k.rpartition('.')[2]: k for k in known if k.rpartition('.')[0] == group}
        close = [leaves[c] for c in difflib.get_close_matches(leaf, leaves, n=1)] or \
            difflib.get_close_matches(name, known, n=1, cutoff=0.8)
        parts.append(f'{name} (did you mean {close[0]}?)' if close else name)
    return f'unknown parameter{"s" if len(parts) > 1 else ""} {", ".join(parts)}'


def load_config(path):
    """
    Read a ROS 2 parameters file and return its PlannerConfig.

    Raises
    ------
    ValueError
        If the file cannot be read, is not YAML of the expected form, or holds an invalid
        or unknown parameter; the message names the file and the problem, in one line.

    """
    return config_from_params_checked(read_params_file(path), path)


def read_params_file(path, node=f'/{NODE_NAME}'):
    """
    Return the flat parameters that a ROS 2 parameters file gives node `node`.

    Only the form is checked here (readable YAML, a section for the node, arrays of one
    type); `config_from_params_checked` checks the values.

    Raises
    ------
    ValueError
        ``cannot read config PATH: REASON``, ``config PATH is not valid YAML: ...`` or
        ``config PATH must hold ...``.

    """
    try:
        with open(path, encoding='utf-8') as stream:
            text = stream.read()
    except OSError as error:
        raise ValueError(f'cannot read config {path}: {error.strerror}') from None
    except UnicodeDecodeError:
        raise ValueError(f'config {path} is not valid YAML: not UTF-8 text') from None
    return params_from_yaml_text(text, path, node)


def params_from_yaml_text(text, name='parameters', node=f'/{NODE_NAME}'):
    """
    Return the flat parameters that the parameters-file text `text` gives node `node`.

    Parameters
    ----------
    text : str
        A ROS 2 parameters file.
    name : str
        What the messages call the text (a file name).
    node : str
        Fully qualified node name, to match the section headers.

    """
    try:
        document = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as error:
        raise ValueError(f'config {name} is not valid YAML: {_yaml_error(error)}') from None
    sections = list(_sections(document, node)) if isinstance(document, dict) else []
    if not sections or not all(isinstance(p, dict) for p in sections):
        if node != f'/{NODE_NAME}':     # a node in a namespace: rclpy would ignore the file
            raise ValueError(f"config {name} must hold '{node}: ros__parameters: ...' (or "
                             f"the header '/**:'): the node runs as {node}")
        raise ValueError(f"config {name} must hold '{NODE_NAME}: ros__parameters: ...' "
                         f"(or the header '/{NODE_NAME}:' or '/**:')")
    params = {}
    for section in sections:
        params.update(flatten(section))
    try:
        for key, value in params.items():
            _check_array(key, value)
    except ValueError as error:
        raise ValueError(f'config {name}: {error}') from None
    return params


def config_from_params_checked(params, name='parameters'):
    """
    Return the PlannerConfig of the flat parameters of a file, all of them checked.

    The robot and solver parameters by `config_from_params`, the task and node parameters
    by `check_task`, as the node checks its parameters; a ValueError names the source
    `name`.
    """
    try:
        config = config_from_params(params)
        check_task(config)
        return config
    except ValueError as error:
        raise ValueError(f'config {name}: {error}') from None


def check_task(config):
    """
    Check the task and node parameters of a PlannerConfig against its robot.

    Raises
    ------
    ValueError
        Naming the parameter and what is wrong with it.

    """
    p, robot = config.params, config.robot
    if p['mode'] not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {p['mode']!r}")
    mc = _plain(p['counterweights'])
    if mc:
        n = robot.n_cables
        if len(mc) != n or not all(_finite(m) and 0.0 <= m <= MAX_COUNTERWEIGHT
                                   for m in mc):
            raise ValueError(f'counterweights must be empty or {n} values from 0 to '
                             f'{MAX_COUNTERWEIGHT:g} kg (one per cable), got {mc}')
    for name in ('final_time', 'sample_rate'):
        if not _finite(p[name]) or p[name] <= 0.0:
            raise ValueError(f'{name} must be finite and > 0, got {p[name]!r}')
    for name in ('final_time', 'sample_rate', 'max_final_time', 'max_samples', 'queue_size',
                 'max_moves'):
        value = p[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name} must be a number, got {value!r}')
        check_range(name, value)
    robot.check_position(_plain(p['start_position']), 'start_position')
    if not isinstance(p['frame_id'], str) or not p['frame_id']:
        raise ValueError('frame_id must be a non-empty frame name')
    if not isinstance(p['record_dir'], str) or not p['record_dir']:
        raise ValueError('record_dir must be a non-empty directory name')
    check_fields(_plain(p['pulley_trajectory_fields']))
    if p['stamp_policy'] not in STAMP_POLICIES:
        raise ValueError(f"stamp_policy must be one of {', '.join(STAMP_POLICIES)}, got "
                         f"{p['stamp_policy']!r}")
    for name in ('queue_size', 'max_moves', 'max_samples'):
        size = p[name]
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f'{name} must be an integer >= 1, got {size!r}')
    check_closed_loop(p)


def check_closed_loop(p):
    """Check start_source, joint_states_topic, state_timeout and replan_margin."""
    if p['start_source'] not in START_SOURCES:
        raise ValueError(f"start_source must be one of {', '.join(START_SOURCES)}, got "
                         f"{p['start_source']!r}")
    if not isinstance(p['joint_states_topic'], str) or not p['joint_states_topic']:
        raise ValueError('joint_states_topic must be a non-empty topic name')
    if not _finite(p['state_timeout']) or p['state_timeout'] <= 0.0:
        raise ValueError(f"state_timeout must be finite and > 0 s, got {p['state_timeout']!r}")
    if not _finite(p['replan_margin']) or p['replan_margin'] < 0.0:
        raise ValueError(f"replan_margin must be finite and >= 0 s, got {p['replan_margin']!r}")
    check_range('state_timeout', float(p['state_timeout']))
    check_range('replan_margin', float(p['replan_margin']))


def check_fields(fields):
    """
    Return `fields` as a tuple if it is a valid choice of pulley_trajectory point fields.

    Raises
    ------
    ValueError
        For an empty choice, an unknown name or a repeated name.

    """
    fields = tuple(fields or ())
    if not fields:
        raise ValueError('pulley_trajectory_fields must name at least one of '
                         f'{", ".join(JOINT_FIELDS)}')
    unknown = [f for f in fields if f not in JOINT_FIELDS]
    if unknown:
        raise ValueError(f'pulley_trajectory_fields: unknown field(s) {", ".join(unknown)}; '
                         f'choose from {", ".join(JOINT_FIELDS)}')
    if len(set(fields)) != len(fields):
        raise ValueError('pulley_trajectory_fields must not repeat a field')
    return fields


def _finite(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


def config_from_yaml_text(text, name='parameters'):
    """
    Return the PlannerConfig of parameters-file text (e.g. recorded by `params_to_yaml`).

    Raises
    ------
    ValueError
        As `load_config`, the source called `name`.

    """
    return config_from_params_checked(params_from_yaml_text(text, name), name)


def params_to_yaml(params, header=NODE_NAME):
    """
    Return a ROS 2 parameters file that sets the flat parameters `params`.

    The text reads back with `config_from_yaml_text` (and ``--params-file``) to the same
    values: floats are written so that they read back exactly, a float parameter given as
    an integer is written as a float, arrays (lists, tuples, ``array.array``, numpy) as
    lists. Empty arrays are left out: a ROS 2 parameters file cannot hold one, and every
    array parameter whose default is empty takes it when absent.

    Parameters
    ----------
    params : dict
        Name (``robot.mass``) -> value, e.g. the node's current parameters.
    header : str
        The node section's header.

    Returns
    -------
    str

    """
    nested = {}
    for name, value in params.items():
        value = _plain(value, ALL_PARAMETERS.get(name, (None,))[0])
        if isinstance(value, list) and not value:
            continue
        node = nested
        *parents, leaf = name.split('.')
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    return yaml.safe_dump({header: {'ros__parameters': nested}}, sort_keys=False,
                          default_flow_style=None, width=100)


def differences(a, b):
    """
    Return the names of the robot and solver parameters in which two PlannerConfigs differ.

    The anchors are compared as points (``robot.anchors``, whether they came from
    ``side_length`` and ``anchor_height`` or were given).
    """
    out = []
    for prefix, x, y in (('robot', a.robot, b.robot), ('solver', a.options, b.options)):
        for name in x.__dataclass_fields__:
            if getattr(x, name) != getattr(y, name):
                out.append(f'{prefix}.{name}')
    return out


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


def _yaml_error(error):
    """Return a YAMLError as one line: 'line L, column C: problem (context)'."""
    mark, problem = getattr(error, 'problem_mark', None), getattr(error, 'problem', None)
    if mark is None or not problem:
        return _one_line(error)
    text = f'line {mark.line + 1}, column {mark.column + 1}: {_one_line(problem)}'
    context = getattr(error, 'context', None)
    return text + (f' ({_one_line(context)})' if context else '')


def _sections(document, node, prefix=''):
    """Yield the ``ros__parameters`` mappings of `document` whose header matches `node`."""
    for key, value in document.items():
        if key == 'ros__parameters':
            if _header_matches(prefix, node):
                yield value
        elif isinstance(value, dict) and isinstance(key, str):
            yield from _sections(value, node, f'{prefix}/{key.strip("/")}')


def _header_matches(header, node):
    """Whether a section header (``/**``, ``/ns/name``, ``name``) applies to `node`."""
    pattern = [p for p in header.split('/') if p]
    name = [p for p in node.split('/') if p]

    def match(i, j):
        if i == len(pattern):
            return j == len(name)
        if pattern[i] == '**':
            return any(match(i + 1, k) for k in range(j, len(name) + 1))
        return j < len(name) and pattern[i] in ('*', name[j]) and match(i + 1, j + 1)

    return bool(pattern) and match(0, 0)


def _check_array(key, value):
    """Refuse a parameter array that ROS 2 cannot hold: mixed types, nested values."""
    if not isinstance(value, list):
        return
    kinds = {type(v) for v in value}
    if not kinds <= {bool, int, float, str}:
        raise ValueError(f'{key}: an array holds numbers, booleans or strings, got {value!r}')
    if kinds == {int, float}:
        raise ValueError(f'{key} must not mix integers and floats (a ROS 2 array holds one '
                         'type): write 1.0, not 1')
    if len(kinds) > 1:
        raise ValueError(f'{key} must hold values of one type, got {value!r}')


def _plain(value, default=None):
    """Return a parameter value as plain YAML data; a float parameter's integers as floats."""
    floats = isinstance(default, float) or (
        isinstance(default, list) and all(isinstance(v, float) for v in default))
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        integer = isinstance(value, (int, np.integer)) and not floats
        return int(value) if integer else float(value)
    values = [_plain(v) for v in value]
    if floats and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        values = [float(v) for v in values]
    return values


class _Loader(yaml.SafeLoader):
    """A SafeLoader that reads ``1e-4`` and ``1.0e5`` as floats, as rcl does."""


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+$'),
    list('-+0123456789.'))
