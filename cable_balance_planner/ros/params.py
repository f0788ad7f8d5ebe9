"""
ROS parameters of the node: declared from `config.ALL_PARAMETERS`, validated as a whole.

The names, defaults and descriptions are those of ``config/robot.yaml`` (the one
description, shared with the offline planner). A change is checked together with the
current values of all other parameters by `node_config` (robot and solver by
`config_from_params`, task and node parameters by `check_task`); an invalid one is
rejected with the reason and the node keeps its previous values.

A parameters file cannot express an empty list: ``counterweights: []`` arrives as an unset
parameter, which `declare_parameters` stores as an empty list, as it does for the empty
defaults (``counterweights``, ``robot.anchors``).

The parameters file reads as the offline planner reads it (`check_command_line`, called by
the node's ``main`` before ``rclpy.init``): an unknown name is an error (rclpy alone would
ignore it), an integer is accepted for a float (rclpy alone refuses ``mass: 3``), and a
missing or malformed file is one line and exit code 2 (rclpy alone raises an RCLError).
``robot.max_torque`` and ``robot.max_speed`` are dynamically typed: one double or a double
array of n values (an integer or an integer array too); `config_from_params` checks them.
"""

import array
import os
import re
import sys

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.parameter import Parameter

from ..core.planning.config import ALL_PARAMETERS, check_task, config_from_params, NODE_NAME
from ..core.planning.config import read_params_file, STAMP_POLICIES, START_SOURCES
from ..core.result import MODES

__all__ = ['check_command_line', 'check_domain_id', 'check_task', 'declare_parameters',
           'node_config', 'ParameterGuard', 'STAMP_POLICIES']
# Ranges enforced by rclpy before `node_config` sees a value (inclusive bounds).
FLOAT_RANGES = {
    'final_time': (0.0, 3600.0),
    'sample_rate': (0.0, 10000.0),
    'solver.time_budget': (0.0, 600.0),
    'solver.balance_tolerance': (0.0, 1.0),
    'max_final_time': (0.0, 1e6),
    'state_timeout': (0.0, 3600.0),
    'replan_margin': (0.0, 60.0),
}
INTEGER_RANGES = {
    'solver.max_nodes': (10, 1_000_000),
    'solver.initial_nodes': (3, 100_000),
    'solver.max_active_set_iterations': (1, 100),
    'queue_size': (1, 10_000),
    'max_samples': (2, 100_000_000),
}
# Chosen at start-up: the recording is one bag per node run; the joint states' subscription.
READ_ONLY = ('record', 'record_dir', 'joint_states_topic')
# Largest ROS_DOMAIN_ID whose DDS ports fit in 16 bits (Fast DDS port mapping).
MAX_DOMAIN_ID = 232
# One double or an array of doubles (one per cable): checked by config_from_params.
DYNAMIC = ('robot.max_torque', 'robot.max_speed')
CONSTRAINTS = {
    'mode': 'one of: ' + ', '.join(MODES),
    'stamp_policy': 'one of: ' + ', '.join(STAMP_POLICIES),
    'start_source': 'one of: ' + ', '.join(START_SOURCES),
    'counterweights': 'empty, or one value >= 0 per cable',
    'start_position': 'x, y, z inside the workspace',
    'robot.anchors': 'empty, or 3 n values (n >= 3)',
    'final_time': '> 0',
    'sample_rate': '> 0',
}


def parameter_type(default):
    """Return the rclpy parameter type of a default value ([] is a double array)."""
    if isinstance(default, bool):
        return Parameter.Type.BOOL
    if isinstance(default, int):
        return Parameter.Type.INTEGER
    if isinstance(default, float):
        return Parameter.Type.DOUBLE
    if isinstance(default, str):
        return Parameter.Type.STRING
    if default and all(isinstance(v, str) for v in default):
        return Parameter.Type.STRING_ARRAY
    return Parameter.Type.DOUBLE_ARRAY


def descriptor(name):
    """Return the ParameterDescriptor of parameter `name`."""
    default, description = ALL_PARAMETERS[name]
    out = ParameterDescriptor(name=name, type=parameter_type(default).value,
                              description=description,
                              additional_constraints=CONSTRAINTS.get(name, ''),
                              read_only=name in READ_ONLY,
                              dynamic_typing=name in DYNAMIC)
    if name in FLOAT_RANGES:
        low, high = FLOAT_RANGES[name]
        out.floating_point_range = [FloatingPointRange(from_value=low, to_value=high,
                                                       step=0.0)]
    if name in INTEGER_RANGES:
        low, high = INTEGER_RANGES[name]
        out.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return out


def plain(value):
    """Return a parameter value as plain Python: arrays as lists, unset (None) as []."""
    if value is None:
        return []
    if isinstance(value, (array.array, tuple, list)):
        return list(value)
    return value


def declare_parameters(node):
    """
    Declare every parameter of `ALL_PARAMETERS` on `node` and return the PlannerConfig.

    An integer (array) given for a double (array) parameter, in a parameters file or with
    ``-p``, is declared as the same value(s) in floating point.

    Raises
    ------
    ValueError
        If the values given at start-up (parameters file, ``-p``) are invalid.
    rclpy.exceptions.InvalidParameterTypeException
        If one has the wrong type (for example a string for a double).
    rclpy.exceptions.InvalidParameterValueException
        If one is outside its range.

    """
    for name, (default, _) in ALL_PARAMETERS.items():
        kind = parameter_type(default)
        declared = _declare(node, name, default if default != [] else kind)
        if declared.type_ == Parameter.Type.NOT_SET:
            # an empty default, or an empty list in the parameters file: store []
            node.set_parameters([Parameter(name, kind, [])])
    return node_config(current_values(node))


def _declare(node, name, default):
    """Declare one parameter; an integer override of a double one becomes a double."""
    try:
        return node.declare_parameter(name, default, descriptor(name))
    except InvalidParameterTypeException as error:
        kind = descriptor(name).type
        if kind not in (Parameter.Type.DOUBLE.value, Parameter.Type.DOUBLE_ARRAY.value):
            raise
        refused = error
    # Read the override with a dynamically typed declaration, then declare the parameter
    # with its type and the value in floating point.
    given = node.declare_parameter(name, None, ParameterDescriptor(name=name,
                                                                   dynamic_typing=True))
    node.undeclare_parameter(name)
    if given.type_ == Parameter.Type.INTEGER and kind == Parameter.Type.DOUBLE.value:
        value = float(given.value)
    elif given.type_ == Parameter.Type.INTEGER_ARRAY and \
            kind == Parameter.Type.DOUBLE_ARRAY.value:
        value = [float(v) for v in given.value]
    else:
        raise refused
    return node.declare_parameter(name, value, descriptor(name), ignore_override=True)


def as_declared_floats(parameters):
    """
    Return `parameters` with an integer (array) for a double (array) parameter as doubles.

    A pre-set callback (``add_pre_set_parameters_callback``): ``ros2 param set ...
    final_time 2`` is then accepted as 2.0, as ``-p final_time:=2`` is at start-up
    (`declare_parameters`). Other types and names pass unchanged.
    """
    out = []
    for parameter in parameters:
        kind = (parameter_type(ALL_PARAMETERS[parameter.name][0])
                if parameter.name in ALL_PARAMETERS and parameter.name not in DYNAMIC
                else None)
        if kind == Parameter.Type.DOUBLE and parameter.type_ == Parameter.Type.INTEGER:
            parameter = Parameter(parameter.name, kind, float(parameter.value))
        elif (kind == Parameter.Type.DOUBLE_ARRAY
              and parameter.type_ == Parameter.Type.INTEGER_ARRAY):
            parameter = Parameter(parameter.name, kind, [float(v) for v in parameter.value])
        out.append(parameter)
    return out


def check_command_line(args=None, prog=NODE_NAME, err=None):
    """
    Check the ROS arguments of the node's command line before ``rclpy.init``.

    ``ROS_DOMAIN_ID`` must be valid (`check_domain_id`). Every ``--params-file`` is read
    as ``cable-balance-plan --config`` reads its file
    (`core.planning.config.read_params_file`: sections for this node, unknown names, types), the
    files together (a later one overrides an earlier one) are checked as the node checks
    its parameters (`node_config`), and rcl's own parse of the ROS arguments must succeed.
    A failure is printed as one line on `err`.

    Parameters
    ----------
    args : list of str, optional
        The command line (default ``sys.argv``).
    prog : str
        First word of the message.
    err : file, optional
        Where the message goes (default ``sys.stderr``).

    Returns
    -------
    int or None
        2 after a failure (the exit code), None if the arguments are fine.

    """
    argv = list(sys.argv if args is None else args)
    err = sys.stderr if err is None else err
    files, node = ros_argument_files(argv)
    try:
        check_domain_id()
        params = {}
        for path in files:
            params.update(read_params_file(path, node))
        if files:
            try:
                node_config(params)
            except ValueError as error:
                raise ValueError(f'config {", ".join(files)}: {error}') from None
        _rcl_parse(argv)
    except ValueError as error:
        print(f'{prog}: error: {error}', file=err)
        return 2
    return None


def check_domain_id(environ=None):
    """
    Check ``ROS_DOMAIN_ID``: unset, empty, or an integer from 0 to `MAX_DOMAIN_ID`.

    Fast DDS maps domain d to UDP ports 7400 + 250 d + ...; above 232 they pass 65535 and
    the participant cannot be created (a cryptic port error deep in the middleware).

    Raises
    ------
    ValueError
        ``ROS_DOMAIN_ID must be an integer from 0 to 232 (the DDS port range), got '300'``.

    """
    value = (os.environ if environ is None else environ).get('ROS_DOMAIN_ID', '').strip()
    if value and (not value.isdigit() or int(value) > MAX_DOMAIN_ID):
        raise ValueError(f'ROS_DOMAIN_ID must be an integer from 0 to {MAX_DOMAIN_ID} (the '
                         f'DDS port range), got {value!r}')


def ros_argument_files(argv):
    """
    Return (the ``--params-file`` paths, the fully qualified node name) of a command line.

    Only the ``--ros-args`` sections count (up to ``--``); the node name and namespace
    follow ``-r``/``--remap`` ``__node:=`` and ``__ns:=`` if given.
    """
    files, name, namespace = [], NODE_NAME, '/'
    ros, k = False, 0
    while k < len(argv):
        token = argv[k]
        if token == '--ros-args':
            ros = True
        elif token == '--':
            ros = False
        elif ros and token in ('--params-file', '-r', '--remap') and k + 1 < len(argv):
            k += 1
            value = argv[k]
            if token == '--params-file':
                files.append(value)
            else:
                match = re.fullmatch(r'(?:[^:=]+:)?(__node|__name|__ns):=(.+)', value)
                if match and match.group(1) == '__ns':
                    namespace = match.group(2)
                elif match:
                    name = match.group(2)
        k += 1
    return files, f'/{namespace.strip("/")}/{name}'.replace('//', '/')


def _rcl_parse(argv):
    """Let rcl parse the ROS arguments (as ``rclpy.init`` will); ValueError if it fails."""
    from rclpy.utilities import remove_ros_args

    try:
        remove_ros_args(argv)
    except Exception as error:  # noqa: B902 - rclpy's RCLInvalidROSArgsError and kin
        text = re.sub(r', at /\S+:\d+', '', ' '.join(str(error).split()))
        raise ValueError(f'invalid ROS arguments: {text}') from None


def current_values(node):
    """Return name -> plain value of every parameter of `ALL_PARAMETERS` on `node`."""
    unset = Parameter('unset', Parameter.Type.NOT_SET)
    return {name: plain(node.get_parameter_or(name, unset).value) for name in ALL_PARAMETERS}


def node_config(values):
    """
    Validate flat parameter values and return their PlannerConfig.

    Raises
    ------
    ValueError
        Naming the first invalid parameter and what is wrong with it.

    """
    config = config_from_params(values)
    check_task(config)
    return config


class ParameterGuard:
    """
    Keep a node's PlannerConfig in step with its parameters.

    `on_set` (an ``add_on_set_parameters_callback``) accepts a change only if all
    parameters together stay valid; `post_set` (an ``add_post_set_parameters_callback``)
    then builds the new PlannerConfig and hands it to `on_change`. Parameters outside
    `ALL_PARAMETERS` (``use_sim_time``) are left to rclpy.
    """

    def __init__(self, node, on_change):
        """
        Register the callbacks on `node`.

        Parameters
        ----------
        node : rclpy.node.Node
            A node on which `declare_parameters` was called.
        on_change : callable
            Called as ``on_change(config, names)`` with the new PlannerConfig and the set
            of changed parameter names.

        """
        self._node, self._on_change = node, on_change
        node.add_pre_set_parameters_callback(as_declared_floats)
        node.add_on_set_parameters_callback(self.on_set)
        node.add_post_set_parameters_callback(self.post_set)

    def on_set(self, parameters):
        """Accept `parameters` if all parameters stay valid together; else give the reason."""
        ours = [p for p in parameters if p.name in ALL_PARAMETERS]
        if not ours:
            return SetParametersResult(successful=True)
        values = current_values(self._node)
        values.update({p.name: plain(p.value) for p in ours})
        try:
            node_config(values)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def post_set(self, parameters):
        """Build the new PlannerConfig after an accepted change and hand it on."""
        names = {p.name for p in parameters if p.name in ALL_PARAMETERS}
        if names:
            self._on_change(node_config(current_values(self._node)), names)
