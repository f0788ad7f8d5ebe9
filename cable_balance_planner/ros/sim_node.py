"""
The simulator node ``cable_robot_sim``: the MuJoCo robot executing pulley trajectories.

``ros2 run cable_balance_planner sim_node --ros-args --params-file config/robot.yaml``
(console script ``cable-balance-sim``). The robot is `cable_balance_planner.sim`'s, its
parameters the planner's (`sim_params`). Topics:

- subscribes parameter ``trajectory_topic`` (default
  ``/cable_balance_planner/pulley_trajectory``, trajectory_msgs/JointTrajectory, joints
  ``pulley_1..n``): executed by the motor drivers as joint_trajectory_controller would
  (``header.stamp`` 0: start now; a new trajectory replaces the rest of the current one
  from its first point's time);
- publishes at parameter ``rate`` ``/joint_states`` (sensor_msgs/JointState: pulley angle
  rad, rate rad/s, applied torque N m), ``~/end_effector_pose`` (geometry_msgs/PoseStamped)
  and ``~/cable_tensions`` (std_msgs/Float64MultiArray, N, measured);
- publishes ``~/status`` (diagnostic_msgs/DiagnosticArray) on events: ready, trajectory
  accepted or refused (with the reason), a cable gone slack or taut again, state set;
- with ``publish_clock``, ``/clock`` (rosgraph_msgs/Clock): the simulated time.

Time: simulated time t runs at ``real_time_factor`` x wall-clock time; its ROS time is
t0 + t, with t0 the wall-clock ROS time at start (0 with ``publish_clock``, so that nodes
with ``use_sim_time`` share it). Trajectory stamps are in that time. Setting parameter
``initial_position`` puts the robot there at rest (the drivers hold it).
"""

import dataclasses
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from .params import check_domain_id, plain, ros_argument_files
from .sim_params import DYNAMIC, planner_defaults, sim_config, SIM_NODE_NAME, SIM_PARAMETERS
from ..sim import CableRobotSim, MotorDriver, parse_trajectory, TrajectoryRefused

# Largest simulated time advanced in one timer tick, s: a late tick catches up over the
# next ones. Simulated time further behind than MAX_LAG (s x real_time_factor) is dropped
# (a WARN status says so once): the machine is too slow for the real-time factor.
MAX_TICK = 0.05
MAX_LAG = 1.0
STATUS_QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The planner publishes its trajectories latched (transient local, depth 1).
TRAJECTORY_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _kind(default):
    if isinstance(default, bool):
        return Parameter.Type.BOOL
    if isinstance(default, float):
        return Parameter.Type.DOUBLE
    if isinstance(default, str):
        return Parameter.Type.STRING
    return Parameter.Type.DOUBLE_ARRAY


class SimNode(Node):
    """The simulated robot as a ROS 2 node; see the module docstring."""

    def __init__(self, defaults=None):
        """Declare the parameters (defaults: `planner_defaults`), build the robot, start."""
        super().__init__(SIM_NODE_NAME)
        defaults = defaults or {k: d for k, (d, _) in SIM_PARAMETERS.items()}
        for name, (default, doc) in SIM_PARAMETERS.items():
            value = defaults[name]
            kind = _kind(default)
            descriptor = ParameterDescriptor(
                name=name, type=kind.value, description=doc, read_only=name not in DYNAMIC,
                dynamic_typing=name == 'robot.max_torque')
            # an empty list (a default, or `[]` in a file) stays unset and reads as []
            self.declare_parameter(name, value if value != [] else kind, descriptor)
        self.config = sim_config(self._values())
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._on_changed)
        config = self.config
        self.n = config.robot.n_cables
        self.names = [f'pulley_{i + 1}' for i in range(self.n)]
        self.sim = CableRobotSim(config.robot, config.counterweights, timestep=config.timestep)
        self.t0 = 0.0 if config.publish_clock else self.get_clock().now().nanoseconds * 1e-9
        self._reset(config.initial_position)
        self.pub_joints = self.create_publisher(JointState, '/joint_states', STATE_QOS)
        self.pub_pose = self.create_publisher(PoseStamped, '~/end_effector_pose', STATE_QOS)
        self.pub_tensions = self.create_publisher(Float64MultiArray, '~/cable_tensions',
                                                  STATE_QOS)
        self.pub_status = self.create_publisher(DiagnosticArray, '~/status', STATUS_QOS)
        self.pub_clock = (self.create_publisher(Clock, '/clock', 10)
                          if config.publish_clock else None)
        self.create_subscription(JointTrajectory, config.trajectory_topic, self._on_trajectory,
                                 TRAJECTORY_QOS)
        self._wall = time.monotonic()
        self._debt, self._behind = 0.0, False
        self.timer = self.create_timer(1.0 / config.rate, self._on_tick)
        self._status(DiagnosticStatus.OK, 'ready', cables=self.n,
                     initial_position=list(config.initial_position))
        self.get_logger().info(f'{SIM_NODE_NAME} ready: {self.n} cables, subscribed to '
                               f'{config.trajectory_topic}')

    def _values(self, changes=()):
        unset = Parameter('unset', Parameter.Type.NOT_SET)
        values = {name: plain(self.get_parameter_or(name, unset).value)
                  for name in SIM_PARAMETERS}
        values.update({p.name: plain(p.value) for p in changes})
        return values

    def _on_set(self, changes):
        """Accept a change only if every parameter together stays valid."""
        try:
            sim_config(self._values([p for p in changes if p.name in SIM_PARAMETERS]))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _on_changed(self, changes):
        """Apply accepted dynamic parameters (rclpy has stored them)."""
        if not any(p.name in SIM_PARAMETERS for p in changes):
            return
        old, self.config = self.config, sim_config(self._values())
        if not np.array_equal(old.initial_position, self.config.initial_position):
            self._reset(self.config.initial_position)
            self._status(DiagnosticStatus.OK, 'state set',
                         position=list(self.config.initial_position))
        self.driver.kp[:], self.driver.kd[:] = self.config.kp, self.config.kd
        self.driver.feedforward = self.config.feedforward

    def _reset(self, position):
        """Put the robot at `position` at rest; the drivers hold it with its statics."""
        t = self.sim.time
        self.sim.set_state(position, time=t)
        config = self.config
        self.driver = MotorDriver(self.n, self.sim.pulley_angles,
                                  self.sim.holding_torques(position), kp=config.kp,
                                  kd=config.kd, max_torque=config.robot.tau_max,
                                  feedforward=config.feedforward)
        self.slack = np.zeros(self.n, dtype=bool)
        self.slack_since = np.zeros(self.n)
        self.tensions = self.sim.tensions()

    def _on_trajectory(self, msg):
        """Hand a trajectory to the drivers, or refuse it with the reason."""
        try:
            trajectory = parse_trajectory(msg, self.n)
            stamp = trajectory.stamp - self.t0 if trajectory.stamp != 0.0 else 0.0
            trajectory = dataclasses.replace(trajectory, stamp=stamp)
            start = self.driver.submit(trajectory, now=self.sim.time)
        except TrajectoryRefused as error:
            self._status(DiagnosticStatus.ERROR, f'trajectory refused: {error}',
                         points=len(msg.points))
            self.get_logger().warning(f'trajectory refused: {error}')
            return
        self._status(DiagnosticStatus.OK, 'trajectory accepted', points=len(msg.points),
                     start=self.t0 + start, duration=trajectory.duration - trajectory.t[0])

    def _on_tick(self):
        """Advance the simulation by the elapsed time x real_time_factor; publish."""
        now = time.monotonic()
        self._debt += (now - self._wall) * self.config.real_time_factor
        self._wall = now
        if self._debt > MAX_LAG:
            if not self._behind:
                self._status(DiagnosticStatus.WARN, 'simulation behind real time',
                             dropped=self._debt - MAX_LAG)
            self._behind, self._debt = True, MAX_LAG
        dt = self.sim.timestep
        steps = min(int(self._debt / dt), int(MAX_TICK / dt))
        for _ in range(steps):
            self._step()
        self._debt -= steps * dt
        self._publish()

    def _step(self):
        sim = self.sim
        tau = self.driver.torque(sim.time, sim.pulley_angles, sim.pulley_rates)
        self.tensions = sim.step(tau)
        slack = sim.slack(self.tensions)
        for i in np.flatnonzero(slack != self.slack):
            t = sim.time - sim.timestep
            if slack[i]:
                self.slack_since[i] = t
                self._status(DiagnosticStatus.WARN, f'cable {i + 1} slack', cable=i + 1,
                             time=self.t0 + t, tension=float(self.tensions[i]))
            else:
                self._status(DiagnosticStatus.OK, f'cable {i + 1} taut again', cable=i + 1,
                             time=self.t0 + t, slack_duration=t - self.slack_since[i])
        self.slack = slack

    def _stamp(self):
        total = int(round((self.t0 + self.sim.time) * 1e9))
        return rclpy.time.Time(nanoseconds=total).to_msg()

    def _publish(self):
        stamp = self._stamp()
        joints = JointState(name=self.names, position=self.sim.pulley_angles.tolist(),
                            velocity=self.sim.pulley_rates.tolist(),
                            effort=self.sim.applied_torques.tolist())
        joints.header.stamp = stamp
        self.pub_joints.publish(joints)
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, self.config.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
            float(v) for v in self.sim.position)
        pose.pose.orientation.w = 1.0
        self.pub_pose.publish(pose)
        self.pub_tensions.publish(Float64MultiArray(data=self.tensions.tolist()))
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))

    def _status(self, level, message, **values):
        status = DiagnosticStatus(level=level, name=f'{SIM_NODE_NAME}: {message}',
                                  message=message, hardware_id=SIM_NODE_NAME)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._stamp()
        self.pub_status.publish(msg)


def main(args=None):
    """Run the node until SIGINT or SIGTERM; return the exit code (2: bad parameters)."""
    argv = list(sys.argv if args is None else args)
    if not os.environ.get('AMENT_PREFIX_PATH'):
        os.environ['AMENT_PREFIX_PATH'] = sys.prefix
    files, _ = ros_argument_files(argv)
    try:
        check_domain_id()
        defaults = planner_defaults(files)
    except ValueError as error:
        print(f'{SIM_NODE_NAME}: error: {error}', file=sys.stderr)
        return 2
    try:
        rclpy.init(args=argv)
    except Exception as error:  # noqa: B902 - rclpy's RCLError: bad --ros-args
        print(f'{SIM_NODE_NAME}: error: {str(error).splitlines()[0]}', file=sys.stderr)
        return 2
    node, code = None, 0
    try:
        node = SimNode(defaults)
        rclpy.spin(node)
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as error:
        print(f'{SIM_NODE_NAME}: error: invalid parameters: {error}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:   # noqa: B902 - rclpy's RCLError: a tick that raced the shutdown
        if rclpy.ok():  # (its publish found the context invalid); anything else is a bug
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def main_entry():
    """Console-script entry point (the installed scripts use ``sim_node_main.main_entry``)."""
    from .sim_node_main import main_entry as entry
    return entry()


if __name__ == '__main__':
    sys.exit(main_entry())
