"""
The planner node ``cable_balance_planner`` (executable ``planner_node``).

Interface (DESIGN.md): requests on ``~/goal_pose`` (PoseStamped: from the current start to
this position in ``final_time`` s) and ``~/plan_request`` (MultiDOFJointTrajectory: start and
goal); outputs ``~/pulley_trajectory``, ``~/cable_trajectory``,
``~/end_effector_trajectory``, ``~/end_effector_path``, ``~/counterweights``, ``~/markers``
and ``~/plan_status``, all reliable and transient-local (latched, depth 1).

Queue policy: the subscription callbacks (executor thread) only number a request, record it
and put it on a FIFO queue; one worker thread solves the requests one at a time in the order
they arrived, so the node keeps servicing DDS (parameters, new requests) while it solves.
Up to ``queue_size`` requests may wait behind the one being solved; a request arriving when
the queue is full is not queued and gets an ERROR status at once. Every request gets
exactly one ``~/plan_status``; its ``request_id`` counts the requests the node received
(1, 2, ...; both topics together). At shutdown the waiting requests are dropped with an
ERROR status, and the plan being solved is finished, if the node can still publish (see
`PlannerNode.shutdown`).

Per request, the worker: parses it (a goal_pose starts at the end of the last published
plan, initially ``start_position``); plans it with the current parameters; rejects it if
it failed or, with ``reject_slack_plans``, if a cable tension falls below
``robot.min_tension``; samples it at ``sample_rate``; publishes the six plan outputs with
one header; then, with ``compare``, plans the same task unbalanced for
``objective_unbalanced``; and publishes ``~/plan_status`` last, with the same header. A
rejected request publishes nothing but its ERROR status.

Recording (parameter ``record``): a ``BagRecorder`` (module ``recorder``) gets every
received request and every published message, and is closed at shutdown. A plan's outputs
are flushed before its status is built, and the status is recorded and flushed before it
is published, so a plan whose status a client has received survives a ``kill -9``. A
recording failure (OSError) is logged and mentioned in that plan's status (a failure of
the status's own flush in the next one); planning goes on.
"""

from dataclasses import dataclass
import functools
import os
import queue
import signal
import sys
import threading
import time
import traceback

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from . import messages, task_messages
from .params import declare_parameters, ParameterGuard
from ..core.config import NODE_NAME
from ..core.planner import compare_unbalanced, plan

# Outputs: latched, so that a subscriber that joins after a plan still gets it.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Inputs: reliable and volatile (an old latched request is not replayed at start-up).
REQUEST_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
INPUTS = {'goal_pose': PoseStamped, 'plan_request': MultiDOFJointTrajectory}
# In publication order; plan_status comes last.
OUTPUTS = {'pulley_trajectory': JointTrajectory, 'cable_trajectory': JointTrajectory,
           'end_effector_trajectory': MultiDOFJointTrajectory, 'end_effector_path': Path,
           'counterweights': Float64MultiArray, 'markers': MarkerArray,
           'plan_status': DiagnosticArray}
# Seconds that shutdown waits for the plan in progress, while it can still be published
# and after a signal (when it cannot).
SHUTDOWN_TIMEOUT = 30.0
# Seconds between two looks of the spin loop at the stop event (SIGINT, SIGTERM).
SPIN_PERIOD = 0.1
SHUTDOWN_ABANDON = 2.0


@dataclass
class Request:
    """A received request: its number, input topic name and message."""

    request_id: int
    topic: str
    msg: object


class RecordingHook:
    """
    Guard a recorder: an OSError is logged and kept for the next plan_status, never raised.

    Parameters
    ----------
    recorder : BagRecorder or None
        None: recording is off and every call does nothing.
    logger : rclpy logger
        Where failures are logged.

    """

    def __init__(self, recorder, logger):
        """Wrap `recorder`; see the class docstring."""
        self.recorder, self._logger = recorder, logger
        self._errors, self._lock = [], threading.Lock()

    def call(self, method, *args):
        """Call ``recorder.method(*args)``; return False if it raised OSError."""
        if self.recorder is None:
            return True
        try:
            with self._lock:
                getattr(self.recorder, method)(*args)
        except OSError as error:
            self.fail(f'recording {method} failed: {error}')
            return False
        return True

    def fail(self, text):
        """Log a recording failure and keep it for the next status."""
        self._logger.error(text, throttle_duration_sec=5.0)
        with self._lock:
            self._errors.append(text)

    def take_errors(self):
        """Return the failures since the last call and forget them."""
        with self._lock:
            errors, self._errors = self._errors, []
        return errors


def open_recorder(record_dir, logger, factory=None):
    """
    Open the recording of this node run, or return None (logged) if that is impossible.

    Parameters
    ----------
    record_dir : str
        Parameter ``record_dir``.
    logger : rclpy logger
        Where a failure is logged.
    factory : callable, optional
        ``factory(record_dir, node_name)``; default ``recorder.BagRecorder``.

    Returns
    -------
    BagRecorder or None

    """
    try:
        if factory is None:
            from .recorder import BagRecorder as factory
        recorder = factory(record_dir, NODE_NAME)
    except ImportError as error:
        logger.error(f'recording is not available ({error}); planning without it')
        return None
    except OSError as error:
        logger.error(f'cannot record to {record_dir}: {error}; planning without recording')
        return None
    logger.info(f'recording to {recorder.bag_path}')
    return recorder


class PlannerNode(Node):
    """Serve plan requests with a worker thread; publish latched plan outputs."""

    def __init__(self, recorder_factory=None, **kwargs):
        """
        Declare the parameters, create the topics and start the worker.

        Parameters
        ----------
        recorder_factory : callable, optional
            Makes the recorder when parameter ``record`` is true, as
            ``recorder_factory(record_dir, node_name)``; default ``recorder.BagRecorder``.
        **kwargs
            Passed to ``rclpy.node.Node`` (for example ``cli_args``).

        """
        super().__init__(NODE_NAME, **kwargs)
        self._config = declare_parameters(self)
        self._start = np.array(self._config.params['start_position'], dtype=float)
        self._guard = ParameterGuard(self, self._on_config)
        self._pubs = {name: self.create_publisher(kind, f'~/{name}', LATCHED_QOS)
                      for name, kind in OUTPUTS.items()}
        self._subs = {name: self.create_subscription(
            kind, f'~/{name}', functools.partial(self._on_request, name), REQUEST_QOS)
            for name, kind in INPUTS.items()}
        recorder = None
        if self._config.params['record']:
            recorder = open_recorder(self._config.params['record_dir'], self.get_logger(),
                                     recorder_factory)
        self._recording = RecordingHook(recorder, self.get_logger())
        for topics, qos in ((self._subs, REQUEST_QOS), (self._pubs, LATCHED_QOS)):
            for name, endpoint in topics.items():
                kind = INPUTS.get(name) or OUTPUTS[name]
                self._recording.call('add_topic', endpoint.topic_name, kind, qos)
        self._publish_lock = threading.RLock()
        self._queue = queue.Queue()
        self._received = 0
        self._worker = threading.Thread(target=self._work, name='planner', daemon=True)
        self._worker.start()

    # Executor thread -------------------------------------------------------------------

    def _on_config(self, config, names):
        self._config = config
        if 'start_position' in names:
            self._start = np.array(config.params['start_position'], dtype=float)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(names))}')

    def _on_request(self, name, msg):
        self._received += 1
        request = Request(self._received, name, msg)
        self._recording.call('write', self._subs[name].topic_name, msg, self._now_ns())
        limit = self._config.params['queue_size']
        if self._queue.qsize() >= limit:
            self._publish_status(request, 'ERROR', f'request dropped: {limit} requests are '
                                 'already waiting (parameter queue_size)')
            return
        self._queue.put(request)

    # Worker thread ---------------------------------------------------------------------

    def _work(self):
        self._warm_up()
        while True:
            request = self._queue.get()
            if request is None:
                return
            try:
                self._serve(request)
            except Exception as error:  # keep serving; the status says why
                self._internal_error(request, error)

    def _internal_error(self, request, error):
        self.get_logger().error(f'request {request.request_id}: internal error:\n'
                                f'{traceback.format_exc()}')
        try:
            self._publish_status(request, 'ERROR', f'internal error: {error!r}')
        except Exception:  # nothing more to do for this request; the next one is served
            pass

    def _warm_up(self):
        """Solve one small task, so that the first request does not pay for loading."""
        config = self._config
        start = np.array(config.params['start_position'], dtype=float)
        try:
            plan(start, start + [0.01, 0.0, -0.01], 1.0, robot=config.robot, compare=False,
                 **config.options.__dict__)
        except ValueError:
            pass
        self.get_logger().info('ready')

    def _serve(self, request):
        if request.topic == 'plan_request' and task_messages.is_task_request(request.msg):
            return task_messages.serve_task(self, request)     # K + 1 > 2 points: a task
        config = self._config
        p = config.params
        try:
            start, goal, final_time = self._parse(request, p['frame_id'], p['final_time'])
            counterweights = (p['counterweights'] or None) if p['mode'] == 'fixed' else None
            result = plan(start, goal, final_time, mode=p['mode'],
                          counterweights=counterweights, robot=config.robot, compare=False,
                          **config.options.__dict__)
        except ValueError as error:
            self._publish_status(request, 'ERROR', f'bad request: {error}')
            return
        values = messages.result_values(result)
        if not result.success:
            self._publish_status(request, 'ERROR',
                                 f'plan failed ({result.status}): {result.message}', values)
            return
        slack = messages.slack_report(result)
        if slack and p['reject_slack_plans']:
            self._publish_status(request, 'ERROR', f'plan not published: {slack} '
                                 '(parameter reject_slack_plans)', values)
            return
        trajectory = result.sample_rate(p['sample_rate'])
        header = Header(stamp=self._stamp(p['stamp_policy']), frame_id=p['frame_id'])
        self._publish_plan(header, result, trajectory, p['pulley_trajectory_fields'])
        self._start = result.goal.copy()
        notes = [] if slack is None else [f'WARNING {slack}']
        compare_ms = self._compare(result, config, notes) if p['compare'] else 0.0
        values = messages.result_values(result)
        values.update(compare_time_ms=compare_ms, samples=trajectory.t.size)
        self._publish_status(request, 'WARN' if slack else 'OK',
                             '; '.join([_describe(result)] + notes), values, header)

    def _parse(self, request, frame_id, final_time):
        if request.topic == 'goal_pose':
            return self._start, messages.parse_goal_pose(request.msg, frame_id), final_time
        return messages.parse_plan_request(request.msg, frame_id)

    def _compare(self, result, config, notes):
        """Set result.objective_unbalanced; return the time it took, ms."""
        t0 = time.perf_counter()
        reference = compare_unbalanced(result, config.options)
        if not reference.success:
            notes.append(f'the unbalanced comparison failed ({reference.status})')
        return (time.perf_counter() - t0) * 1e3

    def _publish_plan(self, header, result, trajectory, fields):
        self._publish('pulley_trajectory',
                      messages.pulley_trajectory(header, trajectory, fields))
        self._publish('cable_trajectory', messages.cable_trajectory(header, trajectory))
        self._publish('end_effector_trajectory',
                      messages.end_effector_trajectory(header, trajectory))
        self._publish('end_effector_path', messages.end_effector_path(header, trajectory))
        self._publish('counterweights', messages.counterweights_array(result.counterweights))
        self._publish('markers', messages.plan_markers(header, result, trajectory))

    # Both threads ----------------------------------------------------------------------

    def _publish_status(self, request, level, message, values=None, header=None):
        if not rclpy.ok(context=self.context):
            return                  # the context is gone: nothing can be published
        if header is None:
            header = Header(stamp=self._stamp(self._config.params['stamp_policy']),
                            frame_id=self._config.params['frame_id'])
        # The plan's outputs reach the disk before the status is built, so that this status
        # reports a failure of that flush; the status itself is recorded and flushed before
        # it is published: a client that has the status can rely on both being on disk.
        self._recording.call('flush')
        errors = self._recording.take_errors()
        if errors:
            message += f'; recording failed: {errors[0]}'
            if len(errors) > 1:
                message += f' (and {len(errors) - 1} more)'
        values = {'request_id': request.request_id, 'request_topic': request.topic,
                  **(values or {})}
        if self._recording.recorder is not None:
            values['recording'] = 'failed' if errors else self._recording.recorder.bag_path
        # (an rclpy logging call site keeps one severity: two calls)
        if level == 'ERROR':
            self.get_logger().error(f'request {request.request_id} ({request.topic}): {message}')
        else:
            self.get_logger().info(f'request {request.request_id} ({request.topic}): {message}')
        status = messages.plan_status(header, level, message, values)
        with self._publish_lock:
            self._recording.call('write', self._pubs['plan_status'].topic_name, status,
                                 self._now_ns())
            self._recording.call('flush')
            self._publish('plan_status', status, record=False)

    def _publish(self, name, msg, record=True):
        with self._publish_lock:
            try:
                self._pubs[name].publish(msg)
            except Exception:  # the context may be shut down meanwhile (SIGINT, SIGTERM)
                if rclpy.ok(context=self.context):
                    raise
                return
            if record:
                self._recording.call('write', self._pubs[name].topic_name, msg,
                                     self._now_ns())

    def _stamp(self, policy):
        return Time() if policy == 'zero' else self.get_clock().now().to_msg()

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def shutdown(self, timeout=SHUTDOWN_TIMEOUT):
        """
        Stop the worker and close the recording.

        While the context is still valid (SIGINT, SIGTERM, or a call from code), the
        waiting requests get an ERROR status and the plan in progress is finished and
        published. If the context was shut down from outside, nothing can be published
        any more: the waiting requests are dropped and the plan in progress is waited for
        only briefly.
        """
        alive = rclpy.ok(context=self.context)
        while True:
            try:
                request = self._queue.get_nowait()
            except queue.Empty:
                break
            if request is not None:
                self._publish_status(request, 'ERROR', 'not planned: the node shut down')
        self._queue.put(None)
        self._worker.join(timeout if alive else min(timeout, SHUTDOWN_ABANDON))
        if self._worker.is_alive() and alive:
            self.get_logger().warning('the plan in progress did not finish before shutdown')
        self._recording.call('close')


def _describe(result):
    """Return a one-line summary of a successful plan."""
    fmt = messages.format_value
    text = (f'planned {fmt(result.start)} -> {fmt(result.goal)} m in {result.final_time:g} s '
            f'({result.mode}): J = {result.objective:.4g} (N m)^2 s')
    if result.objective_unbalanced is not None:
        text += (f', unbalanced {result.objective_unbalanced:.4g}, reduction '
                 f'{messages.reduction_percent(result):.1f} %')
    masses = ', '.join(f'{m:.4g}' for m in result.counterweights)
    return text + f'; counterweights [{masses}] kg; min tension ' \
        f'{float(np.min(result.min_tension)):.4g} N'


def main(args=None):
    """
    Run the node until SIGINT or SIGTERM; return the exit code.

    Returns
    -------
    int
        0 after a clean shutdown, 2 if the parameters given at start-up are invalid.

    """
    if not os.environ.get('AMENT_PREFIX_PATH'):
        os.environ['AMENT_PREFIX_PATH'] = sys.prefix
    # SIGINT and SIGTERM only set an event that the spin loop polls: rclpy's own handlers
    # were seen to leave the executor waiting in rcl_wait now and then, so that the node
    # never exited. The context stays valid until the node has shut down, so waiting
    # requests still get their status.
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node, code = None, 0
    try:
        node = PlannerNode()
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as error:
        print(f'{NODE_NAME}: error: invalid parameters: {error}', file=sys.stderr)
        code = 2
    try:
        if node is not None:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD)
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def main_entry():
    """Console-script entry point."""
    sys.exit(main())


if __name__ == '__main__':
    main_entry()
