"""
Physics simulator of the cable robot on MuJoCo (optional extra ``sim``: PyPI ``mujoco``).

Its physics is MuJoCo's, sharing no code with the planner's model: `mjcf` generates the
robot (end effector, pulleys, counterweights, cables that only pull) from
`RobotParameters`; `robot_sim.CableRobotSim` steps it and measures tensions; `driver`
holds the motor drivers that follow a pulley JointTrajectory as ros2_control's
joint_trajectory_controller would; `simulate` executes a plan. ROS-free (the node is
``cable_balance_planner.ros.sim_node``); imports only downwards into the core's robot
parameters.
"""

try:
    import mujoco  # noqa: F401
except ImportError as error:  # pragma: no cover - depends on the install
    raise ImportError("the simulator needs MuJoCo: pip install 'cable_balance_planner[sim]' "
                      f'({error})') from None

from .driver import MotorDriver, parse_trajectory, PulleyTrajectory, TrajectoryRefused
from .mjcf import build_mjcf, load_model
from .robot_sim import CableRobotSim, SLACK_TENSION
from .simulate import plan_trajectory, simulate, SimulationResult, slack_events

__all__ = ['build_mjcf', 'CableRobotSim', 'load_model', 'MotorDriver', 'parse_trajectory',
           'plan_trajectory', 'PulleyTrajectory', 'simulate', 'SimulationResult',
           'SLACK_TENSION', 'slack_events', 'TrajectoryRefused']
