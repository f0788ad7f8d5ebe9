"""
Console entry of the planner node (``cable-balance-planner``, ``ros2 run ... planner_node``).

Before rclpy is imported: ``-h`` / ``--help`` (outside ``--ros-args``) prints the help and
exits 0; a ``ROS_DOMAIN_ID`` outside 0-232 and a missing ``ros`` extra (rclpy not
importable) are one-line errors with exit code 2. Everything else, the ROS arguments
included, goes to `node.main` untouched.
"""

import os
import sys

from ..core.planning.config import ALL_PARAMETERS, NODE_NAME

#: The program name that starts every one-line error of the node (``PROG: error: ...``).
PROG = 'cable-balance-planner'
#: Valid ROS_DOMAIN_ID values (Fast DDS's port mapping: 7400 + 250 x id + 0..; < 65536).
DOMAIN_ID_RANGE = (0, 232)
INSTALL_HINT = "pip install 'cable_balance_planner[ros]'"

USAGE = f"""\
usage: cable-balance-planner [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] ...]
       ros2 run cable_balance_planner planner_node [--ros-args ...]

The ROS 2 node {NODE_NAME}: plans optimal point-to-point motions of a suspended cable robot
with optimal counterweights and publishes torque and tension trajectories.

Requests (in the node's private namespace):
  ~/goal_pose      geometry_msgs/msg/PoseStamped: from the end of the last plan to this
                   position, in parameter final_time seconds
  ~/plan_request   trajectory_msgs/msg/MultiDOFJointTrajectory: points[0] start (t = 0),
                   points[1] goal (t = tf)
Outputs: ~/pulley_trajectory, ~/cable_trajectory, ~/end_effector_trajectory,
  ~/end_effector_path, ~/counterweights, ~/markers and ~/plan_status (one per request).

options:
  -h, --help       show this help and exit (the node is not started)
  --ros-args ...   ROS arguments: -p NAME:=VALUE, --params-file config/robot.yaml,
                   -r __ns:=/NAMESPACE, ...

environment:
  ROS_DOMAIN_ID    an integer from {DOMAIN_ID_RANGE[0]} to {DOMAIN_ID_RANGE[1]}
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps DDS on this machine

parameters (name, default):
"""


def user_args(argv):
    """Return the arguments of `argv` outside ``--ros-args ... [--]`` blocks."""
    out, inside = [], False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
        elif inside and arg == '--':
            inside = False
        elif not inside:
            out.append(arg)
    return out


def help_text():
    """Return the help: usage, topics and every parameter with its default."""
    rows = [f'  {name:34s} {default!r}' for name, (default, _) in ALL_PARAMETERS.items()]
    return USAGE + '\n'.join(rows) + '\n\nSee doc/node.md for the topics, QoS and parameters.\n'


def check_domain_id(environ=os.environ):
    """Return None if ``ROS_DOMAIN_ID`` is unset or valid, else a one-line error."""
    value = environ.get('ROS_DOMAIN_ID', '').strip()
    if not value:
        return None
    low, high = DOMAIN_ID_RANGE
    try:
        number = int(value)
    except ValueError:
        number = None
    if number is None or not low <= number <= high:
        return (f'ROS_DOMAIN_ID must be an integer from {low} to {high} (the DDS port range), '
                f'got {value!r}')
    return None


def require_ros(prog):
    """
    Exit with a one-line message and code 2 if rclpy cannot be imported.

    Parameters
    ----------
    prog : str
        The program name that starts the message.

    """
    try:
        import rclpy  # noqa: F401
    except ImportError as error:
        print(f'{prog}: error: the ROS 2 Python packages are missing ({error}); install them '
              f'with: {INSTALL_HINT}', file=sys.stderr)
        sys.exit(2)


def main_entry(argv=None):
    """Console-script entry point; see the module docstring."""
    argv = sys.argv[1:] if argv is None else list(argv)
    prog = PROG
    if {'-h', '--help'} & set(user_args(argv)):
        sys.stdout.write(help_text())
        sys.exit(0)
    error = check_domain_id()
    if error:
        print(f'{prog}: error: {error}', file=sys.stderr)
        sys.exit(2)
    require_ros(prog)
    from .node import main
    sys.exit(main([sys.argv[0], *argv]))


if __name__ == '__main__':
    main_entry()
