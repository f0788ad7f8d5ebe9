"""
Test helpers: start the installed simulator node and talk to it over DDS.

`start_sim` starts ``cable-balance-sim`` (a `planner_client.NodeProcess`); `SimClient` is a
test node that subscribes to everything the simulator publishes, publishes pulley
trajectories on its input topic and sets its parameters. The environment (loopback DDS, a
random domain) comes from conftest.py.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from planner_client import _parameter, CALL_RETRY, executable, LEVEL_NAMES, NodeProcess
from planner_client import REPLY_TIMEOUT
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

SIM_EXECUTABLE = 'cable-balance-sim'
SIM_NODE = '/cable_robot_sim'
TRAJECTORY_TOPIC = '/cable_balance_planner/pulley_trajectory'
STATUS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# as the planner publishes its trajectories: latched
TRAJECTORY_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def start_sim(*ros_args):
    """Start the installed simulator node with ``--ros-args *ros_args``."""
    return NodeProcess(*ros_args, command=executable(SIM_EXECUTABLE))


class SimClient:
    """A test node subscribed to the simulator's outputs; see the module docstring."""

    def __init__(self, context, name='cbp_sim_test_client'):
        """Create the test node in `context`."""
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.joint_states, self.poses, self.tensions, self.status = [], [], [], []
        node = self.node
        self.subs = [
            node.create_subscription(JointState, '/joint_states', self.joint_states.append,
                                     STATE_QOS),
            node.create_subscription(PoseStamped, f'{SIM_NODE}/end_effector_pose',
                                     self.poses.append, STATE_QOS),
            node.create_subscription(Float64MultiArray, f'{SIM_NODE}/cable_tensions',
                                     self.tensions.append, STATE_QOS),
            node.create_subscription(DiagnosticArray, f'{SIM_NODE}/status', self.status.append,
                                     STATUS_QOS)]
        self.trajectory_pub = node.create_publisher(JointTrajectory, TRAJECTORY_TOPIC,
                                                    TRAJECTORY_QOS)
        self.set_client = node.create_client(SetParameters, f'{SIM_NODE}/set_parameters')

    def destroy(self):
        """Destroy the test node."""
        self.executor.shutdown()
        self.node.destroy_node()

    def spin_until(self, predicate, timeout):
        """Spin until predicate() is true; return whether it became true in time."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def wait_ready(self, timeout=60.0):
        """Wait for the 'ready' status and the trajectory subscription."""
        return self.spin_until(lambda: self.find_status('ready') is not None
                               and self.trajectory_pub.get_subscription_count() > 0
                               and self.set_client.service_is_ready(), timeout)

    def find_status(self, message, after=0):
        """Return (level name, message, key/values) of the first status from `after`."""
        for array in self.status[after:]:
            for status in array.status:
                if status.message.startswith(message):
                    return (LEVEL_NAMES.get(status.level, status.level), status.message,
                            {kv.key: kv.value for kv in status.values})
        return None

    def wait_status(self, message, after=0, timeout=REPLY_TIMEOUT):
        """Wait for a status starting with `message` (from index `after`); return it."""
        assert self.spin_until(lambda: self.find_status(message, after) is not None,
                               timeout), f'no status {message!r} within {timeout} s'
        return self.find_status(message, after)

    def set_parameters(self, values):
        """Set simulator parameters (dict name -> value); return their results."""
        request = SetParameters.Request(parameters=[
            _parameter(name, value).to_parameter_msg() for name, value in values.items()])
        # an unanswered call is sent again (a reply can be lost right after discovery:
        # planner_client.PlannerClient.call); setting a parameter is idempotent
        deadline = time.monotonic() + REPLY_TIMEOUT
        while True:
            future = self.set_client.call_async(request)
            if self.spin_until(future.done, min(CALL_RETRY, deadline - time.monotonic())):
                return future.result().results
            self.set_client.remove_pending_request(future)
            assert time.monotonic() < deadline, 'set_parameters timed out'
