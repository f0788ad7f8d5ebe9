"""
Console entry of the simulator node (``cable-balance-sim``, ``ros2 run ... sim_node``).

Before rclpy or MuJoCo is imported: ``-h`` / ``--help`` (outside ``--ros-args``) prints
the help and exits 0; a ``ROS_DOMAIN_ID`` outside 0-232, a missing ``ros`` extra (rclpy)
or a missing ``sim`` extra (mujoco) are one-line errors with exit code 2. Everything else
goes to `sim_node.main`.
"""

import sys

from .node_main import check_domain_id, require_ros, user_args
from .sim_params import SIM_NODE_NAME, SIM_PARAMETERS

USAGE = f"""\
usage: cable-balance-sim [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] ...]
       ros2 run cable_balance_planner sim_node [--ros-args ...]

The ROS 2 node {SIM_NODE_NAME}: the cable robot simulated in MuJoCo, executing the
planner's pulley trajectories like ros2_control's joint_trajectory_controller.
--params-file config/robot.yaml gives it the planner's robot.*, counterweights,
start_position (its initial_position) and frame_id.

Subscribes trajectory_topic (trajectory_msgs/msg/JointTrajectory, pulley_1..n).
Publishes /joint_states, ~/end_effector_pose, ~/cable_tensions, ~/status (and /clock with
publish_clock).

parameters (name, default):
"""


def require_mujoco(prog):
    """Exit with a one-line message and code 2 if MuJoCo cannot be imported."""
    try:
        import mujoco  # noqa: F401
    except ImportError as error:
        print(f'{prog}: error: MuJoCo is missing ({error}); install it with: '
              "pip install 'cable_balance_planner[sim]'", file=sys.stderr)
        sys.exit(2)


def main_entry(argv=None):
    """Console-script entry point; see the module docstring."""
    argv = sys.argv[1:] if argv is None else list(argv)
    prog = 'cable-balance-sim'
    if {'-h', '--help'} & set(user_args(argv)):
        rows = [f'  {name:26s} {default!r}' for name, (default, _) in SIM_PARAMETERS.items()]
        sys.stdout.write(USAGE + '\n'.join(rows) + '\n')
        sys.exit(0)
    error = check_domain_id()
    if error:
        print(f'{prog}: error: {error}', file=sys.stderr)
        sys.exit(2)
    require_ros(prog)
    require_mujoco(prog)
    from .sim_node import main
    sys.exit(main([sys.argv[0], *argv]))


if __name__ == '__main__':
    main_entry()
