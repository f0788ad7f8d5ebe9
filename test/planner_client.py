"""
Test helpers: start the installed planner node as a process and talk to it over DDS.

The environment (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a random ROS_DOMAIN_ID) comes
from conftest.py through os.environ; started processes inherit it.
"""

import contextlib
from dataclasses import dataclass
import filecmp
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Transform, Vector3
from nav_msgs.msg import Path
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from trajectory_msgs.msg import MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import MarkerArray

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXECUTABLE = 'cable-balance-planner'
NODE = '/cable_balance_planner'
OUTPUTS = {'pulley_trajectory': JointTrajectory, 'cable_trajectory': JointTrajectory,
           'end_effector_trajectory': MultiDOFJointTrajectory, 'end_effector_path': Path,
           'counterweights': Float64MultiArray, 'markers': MarkerArray,
           'plan_status': DiagnosticArray}
PLAN_OUTPUTS = [name for name in OUTPUTS if name != 'plan_status']
# A subscriber of latched topics: transient local; deep enough to keep every message.
LATCHED_SUB_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
REQUEST_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
LEVEL_NAMES = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
               DiagnosticStatus.ERROR: 'ERROR'}
# Generous bounds for a loaded 2-core machine.
START_TIMEOUT = 60.0
REPLY_TIMEOUT = 60.0     # once the node is ready: the compile is not in it
# The node's readiness (~/ready true, 'ready' in its log) comes after its model is loaded:
# on an empty compile cache after the compile, which takes what it takes on the machine.
# This is only a last resort: the waits end as soon as the node has ended.
READY_TIMEOUT = 1800.0
CALL_RETRY = 15.0        # s: a service call unanswered this long is sent again


@contextlib.contextmanager
def rclpy_context():
    """Yield an initialised rclpy Context of its own, and shut it down afterwards."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def check_installed_copy():
    """Fail unless the installed package is this checkout (the tests run the installed one)."""
    installed = os.path.join(sysconfig.get_paths()['purelib'], 'cable_balance_planner')
    if not os.path.isdir(installed) or os.path.samefile(installed, os.path.join(
            ROOT, 'cable_balance_planner')):
        return
    stale = []
    for folder, _, files in os.walk(os.path.join(ROOT, 'cable_balance_planner')):
        for name in files:
            if name.endswith('.py'):
                source = os.path.join(folder, name)
                copy = os.path.join(installed, os.path.relpath(source, os.path.join(
                    ROOT, 'cable_balance_planner')))
                if not os.path.exists(copy) or not filecmp.cmp(source, copy, shallow=False):
                    stale.append(os.path.relpath(source, ROOT))
    if stale:
        pytest.fail('the installed cable_balance_planner differs from this checkout '
                    f'({", ".join(stale)}): run `pip install --no-deps --force-reinstall .`')


def executable(name=EXECUTABLE):
    """Return the path of an installed console script (next to this interpreter)."""
    path = os.path.join(os.path.dirname(sys.executable), name)
    return path if os.path.exists(path) else shutil.which(name)


class NodeProcess:
    """A planner node process; its stderr (the log) goes to a file."""

    def __init__(self, *ros_args, command=None, env=None, cwd=None):
        """
        Start ``command`` (default the console script) with ``--ros-args *ros_args``.

        `env` updates the inherited environment (a value None removes a variable).
        """
        self._log = tempfile.TemporaryFile(mode='w+')
        argv = [command or executable()] + (['--ros-args', *ros_args] if ros_args else [])
        environ = dict(os.environ)
        for name, value in (env or {}).items():
            if value is None:
                environ.pop(name, None)
            else:
                environ[name] = value
        self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self._log,
                                        stderr=subprocess.STDOUT, env=environ, cwd=cwd)

    def rss_kb(self):
        """Return the resident set size of the process, kB (VmRSS of /proc/PID/status)."""
        with open(f'/proc/{self.process.pid}/status') as stream:
            for line in stream:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
        raise RuntimeError('no VmRSS in /proc status')

    def output(self):
        """Return everything the process printed so far."""
        self._log.seek(0)
        return self._log.read()

    def wait_for_output(self, text, timeout=START_TIMEOUT):
        """Wait until `text` is printed; return False on timeout or if the process ended."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.process.poll() is not None:
                return text in self.output()
            time.sleep(0.05)
        return False

    def wait_ready(self, timeout=READY_TIMEOUT):
        """Wait until the node has loaded its model ('ready' in its log), while it runs."""
        return self.wait_for_output('ready', timeout)

    def stop(self, sig=signal.SIGINT, timeout=30.0):
        """Send `sig` and return the exit code (killing the process after `timeout`)."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


def plan_request(start, goal, final_time, frame_id='world'):
    """Return a ~/plan_request message (MultiDOFJointTrajectory with two points)."""
    msg = MultiDOFJointTrajectory(joint_names=['end_effector'])
    msg.header.frame_id = frame_id
    for xyz, t in ((start, 0.0), (goal, final_time)):
        ns = int(round(t * 1e9))
        point = MultiDOFJointTrajectoryPoint()
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(ns, 10 ** 9)
        point.transforms = [Transform(translation=Vector3(x=float(xyz[0]), y=float(xyz[1]),
                                                          z=float(xyz[2])))]
        msg.points.append(point)
    return msg


def goal_pose(goal, frame_id='world'):
    """Return a ~/goal_pose message."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, goal)
    msg.pose.orientation.w = 1.0
    return msg


@dataclass
class Reply:
    """The plan_status of one request and the plan outputs it brought (if any)."""

    status: DiagnosticStatus
    header: object
    outputs: dict

    @property
    def level(self):
        """Return 'OK', 'WARN' or 'ERROR'."""
        return LEVEL_NAMES[self.status.level]

    @property
    def values(self):
        """Return the status key/values as a dict of strings."""
        return {kv.key: kv.value for kv in self.status.values}


class PlannerClient:
    """A test node that sends requests to a planner node and subscribes to all its outputs."""

    def __init__(self, context, node=NODE, name='cbp_test_client'):
        """Create the test node in `context`, talking to the planner node `node`."""
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.received = {name: [] for name in OUTPUTS}
        self.subs = [self.node.create_subscription(
            kind, f'{node}/{topic}', self.received[topic].append, LATCHED_SUB_QOS)
            for topic, kind in OUTPUTS.items()]
        self.ready = []
        self.ready_sub = self.node.create_subscription(
            Bool, f'{node}/ready', lambda msg: self.ready.append(msg.data), LATCHED_SUB_QOS)
        self.pubs = {'goal_pose': self.node.create_publisher(PoseStamped, f'{node}/goal_pose',
                                                             REQUEST_QOS),
                     'plan_request': self.node.create_publisher(
                         MultiDOFJointTrajectory, f'{node}/plan_request', REQUEST_QOS)}
        self.set_client = self.node.create_client(SetParameters, f'{node}/set_parameters')
        self.get_client = self.node.create_client(GetParameters, f'{node}/get_parameters')
        self.sent = 0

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

    def spin_for(self, seconds):
        """Spin for `seconds`."""
        self.spin_until(lambda: False, seconds)

    def wait_ready(self, timeout=START_TIMEOUT, ready_timeout=READY_TIMEOUT):
        """
        Wait until the planner is connected and ready; return whether it is.

        First its topics and parameter services are connected (at most `timeout` s), then
        it says ``~/ready`` true (its model loaded: after the compile on an empty cache),
        as long as its ``~/ready`` publisher exists (at most `ready_timeout` s).
        """
        connected = self.spin_until(lambda: all(
            p.get_subscription_count() > 0 for p in self.pubs.values()) and all(
            s.get_publisher_count() > 0 for s in self.subs) and
            self.ready_sub.get_publisher_count() > 0 and
            self.set_client.service_is_ready() and self.get_client.service_is_ready(), timeout)
        return connected and self.spin_until(
            lambda: (self.ready and self.ready[-1]) or
            self.ready_sub.get_publisher_count() == 0, ready_timeout) and bool(
            self.ready and self.ready[-1])

    def send(self, topic, msg, timeout=REPLY_TIMEOUT):
        """
        Publish a request and wait for its plan_status (and its plan outputs, if any).

        Requests are numbered by the planner in the order it receives them; this client is
        the planner's only requester, so the n-th request sent has request_id n.
        """
        before = {name: len(self.received[name]) for name in OUTPUTS}
        self.sent += 1
        request_id = str(self.sent)
        self.pubs[topic].publish(msg)
        return self.reply(request_id, before, timeout)

    def send_when_compiled(self, topic, msg, timeout=REPLY_TIMEOUT):
        """
        Send a request until it is not refused for a compile in progress; return its reply.

        After a parameter change that needs new compiled code (another number of cables),
        the node answers ``not planned: compiling ...`` until it has built it.
        """
        deadline = time.monotonic() + timeout
        while True:
            reply = self.send(topic, msg, timeout)
            if not reply.status.message.startswith('not planned: compiling'):
                return reply
            assert time.monotonic() < deadline, 'still compiling'
            self.spin_for(0.5)

    def reply(self, request_id, before, timeout=REPLY_TIMEOUT):
        """Wait for the plan_status of `request_id`; see `send`."""
        def find():
            for array in self.received['plan_status'][before['plan_status']:]:
                values = {kv.key: kv.value for kv in array.status[0].values}
                if values.get('request_id') == request_id:
                    return array
            return None

        assert self.spin_until(lambda: find() is not None, timeout), \
            f'no plan_status for request {request_id} within {timeout} s'
        array = find()
        reply = Reply(array.status[0], array.header, {})
        if reply.level != 'ERROR':
            assert self.spin_until(lambda: all(
                len(self.received[name]) > before[name] for name in PLAN_OUTPUTS), timeout), \
                'plan outputs missing after an OK/WARN status'
            reply.outputs = {name: self.received[name][-1] for name in PLAN_OUTPUTS}
        return reply

    def call(self, client, request, timeout=REPLY_TIMEOUT):
        """
        Call a service and return its response.

        Right after discovery a response can be lost although ``service_is_ready()`` holds
        (the server's reply writer has not yet matched this client's reader: a known DDS
        race; CI saw a get_parameters call time out after 60 s once). An unanswered call is
        therefore sent again every `CALL_RETRY` s until `timeout`: parameter get and set
        requests are idempotent.
        """
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            if self.spin_until(future.done, min(CALL_RETRY, deadline - time.monotonic())):
                return future.result()
            client.remove_pending_request(future)
            assert time.monotonic() < deadline, 'service call timed out'

    def set_parameters(self, values):
        """Set planner parameters (dict name -> value) one by one; return their results."""
        request = SetParameters.Request(parameters=[
            _parameter(name, value).to_parameter_msg() for name, value in values.items()])
        return self.call(self.set_client, request).results

    def get_parameters(self, *names):
        """Return name -> value of planner parameters."""
        response = self.call(self.get_client, GetParameters.Request(names=list(names)))
        return {name: plain(parameter_value_to_python(value))
                for name, value in zip(names, response.values)}


def plain(value):
    """Return a parameter value with arrays as lists."""
    return list(value) if hasattr(value, '__len__') and not isinstance(value, str) else value


def _parameter(name, value):
    if value is None or (isinstance(value, list) and not value):
        return Parameter(name, Parameter.Type.DOUBLE_ARRAY, [])     # untyped [] is ambiguous
    return Parameter(name, value=value)
