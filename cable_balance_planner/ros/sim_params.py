"""
Parameters of the simulator node ``cable_robot_sim``: names, defaults, validation.

The node reads the planner's parameters file: ``--params-file config/robot.yaml`` gives
it the planner section's ``robot.*``, ``counterweights`` (the mounted masses),
``start_position`` (the default ``initial_position``) and ``frame_id`` as its defaults
(`planner_defaults`); a section for ``cable_robot_sim`` (or ``/**``) and ``-p`` override
them as for any node. `sim_config` checks all values together.
"""

from dataclasses import dataclass
import math

import numpy as np

from ..core.planning.config import NODE_NAME as PLANNER_NODE_NAME
from ..core.planning.config import read_params_file, robot_from_params, ROBOT_PARAMETERS
from ..core.planning.config import TASK_PARAMETERS

SIM_NODE_NAME = 'cable_robot_sim'
# name -> (default, description); robot.* are the planner's (ROBOT_PARAMETERS)
SIM_PARAMETERS = {
    **{name: (default, doc) for name, (_, default, doc) in ROBOT_PARAMETERS.items()},
    'counterweights': ([], 'mounted counterweights mc_i, kg, one per cable; empty: zeros'),
    'initial_position': ([], 'end-effector position at start (and when set), at rest, m; '
                             "empty: the planner's start_position"),
    'rate': (200.0, 'publication rate of joint states, pose and tensions, Hz'),
    'timestep': (0.001, 'physics (and motor driver) time step, s'),
    'real_time_factor': (1.0, 'simulated seconds per wall-clock second'),
    'driver.kp': (50.0, 'pulley driver proportional gain, N m/rad'),
    'driver.kd': (1.0, 'pulley driver derivative gain, N m s/rad'),
    'driver.feedforward': (True, "add the trajectory's effort (the planned torque)"),
    'trajectory_topic': (f'/{PLANNER_NODE_NAME}/pulley_trajectory',
                         'pulley JointTrajectory to execute'),
    'frame_id': ('world', 'frame of the end-effector pose'),
    'publish_clock': (False, 'publish the simulated time on /clock (for use_sim_time)'),
}
# Changes taking effect at once; the others need a restart.
DYNAMIC = ('initial_position', 'real_time_factor', 'driver.kp', 'driver.kd',
           'driver.feedforward')
DEFAULT_START = TASK_PARAMETERS['start_position'][0]


@dataclass(frozen=True)
class SimConfig:
    """The simulator's validated parameters."""

    robot: object
    counterweights: np.ndarray
    initial_position: np.ndarray
    rate: float
    timestep: float
    real_time_factor: float
    kp: float
    kd: float
    feedforward: bool
    trajectory_topic: str
    frame_id: str
    publish_clock: bool


def planner_defaults(files):
    """
    Return the sim's parameter defaults taken from the planner section of `files`.

    Parameters
    ----------
    files : list of str
        ``--params-file`` paths of the command line (later ones override earlier ones).

    Raises
    ------
    ValueError
        If a file cannot be read (one line naming it).

    """
    params = {}
    for path in files:
        params.update(read_params_file(path, f'/{PLANNER_NODE_NAME}'))
    defaults = {name: default for name, (default, _) in SIM_PARAMETERS.items()}
    for name in list(ROBOT_PARAMETERS) + ['counterweights', 'frame_id']:
        if name in params and params[name] is not None:
            defaults[name] = params[name]
    if params.get('start_position') is not None:
        defaults['initial_position'] = params['start_position']
    return {name: (float(v) if isinstance(SIM_PARAMETERS[name][0], float)
                   and isinstance(v, int) and not isinstance(v, bool) else v)
            for name, v in defaults.items()}


def _positive(values, name):
    value = float(values[name])
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f'{name} must be finite and > 0, got {value:g}')
    return value


def sim_config(values):
    """
    Validate flat parameter values (name -> plain value) and return their SimConfig.

    Raises
    ------
    ValueError
        Naming the first invalid parameter and what is wrong with it.

    """
    robot = robot_from_params(values)
    n = robot.n_cables
    mc = np.array(values['counterweights'] or np.zeros(n), dtype=float)
    if mc.shape != (n,) or not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
        raise ValueError(f'counterweights must be empty or {n} finite masses >= 0 kg, got '
                         f'{list(values["counterweights"])}')
    start = np.array(values['initial_position'] or DEFAULT_START, dtype=float)
    if start.shape != (3,):
        raise ValueError(f'initial_position must be x, y, z, got {list(start)}')
    try:
        start = robot.check_position(start, 'initial_position')
    except ValueError as error:
        raise ValueError(str(error)) from None
    timestep = _positive(values, 'timestep')
    rate = _positive(values, 'rate')
    if 1.0 / rate < timestep:
        raise ValueError(f'rate must be at most 1 / timestep = {1.0 / timestep:g} Hz, got '
                         f'{rate:g}')
    gains = {}
    for name in ('driver.kp', 'driver.kd'):
        gains[name] = float(values[name])
        if not math.isfinite(gains[name]) or gains[name] < 0.0:
            raise ValueError(f'{name} must be finite and >= 0, got {gains[name]:g}')
    topic = str(values['trajectory_topic'])
    if not topic:
        raise ValueError('trajectory_topic must not be empty')
    return SimConfig(robot=robot, counterweights=mc, initial_position=start, rate=rate,
                     timestep=timestep,
                     real_time_factor=_positive(values, 'real_time_factor'),
                     kp=gains['driver.kp'], kd=gains['driver.kd'],
                     feedforward=bool(values['driver.feedforward']), trajectory_topic=topic,
                     frame_id=str(values['frame_id']),
                     publish_clock=bool(values['publish_clock']))
