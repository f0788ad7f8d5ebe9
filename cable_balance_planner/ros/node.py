"""
The planner node ``cable_balance_planner`` (executable ``planner_node``); see doc/node.md.

Interface: requests on ``~/goal_pose`` (PoseStamped: from the current start to this
position in ``final_time`` s) and ``~/plan_request`` (MultiDOFJointTrajectory: start and
goal), both reliable with KEEP_ALL history, so that a burst is not cut by the reader's
queue; outputs ``~/pulley_trajectory``, ``~/cable_trajectory``,
``~/end_effector_trajectory``, ``~/end_effector_path``, ``~/counterweights`` and
``~/markers`` (reliable, transient local, depth 1: the last plan) and ``~/plan_status``
(reliable, transient local, depth `STATUS_DEPTH`, so that a burst of statuses reaches a
reader with a deep enough queue).

Queue policy: the subscription callbacks (executor thread) number a request, hand it to the
recording, parse it and check it against ``max_final_time`` and ``max_samples``, and put it
on a FIFO queue; one worker thread solves the requests one at a time in the order they
arrived. A malformed request, one beyond the limits, and one arriving while ``queue_size``
requests are waiting get an ERROR status at once. Every request gets exactly one
``~/plan_status``; its ``request_id`` counts the requests the node received (1, 2, ...; both
topics together).

Per request, the worker: plans it with the current parameters (a goal_pose starts where
``start_source`` says, `replanning.goal_start`: the end of the last published plan,
initially ``start_position``, or the measured state of ``joint_states_topic``, or, while a
trajectory executes, its state at the splice time, stamped so); rejects it if it failed or, with
``reject_slack_plans``, if a cable tension falls below ``robot.min_tension``; samples it at
``sample_rate``; publishes the six plan outputs with one header; then, with ``compare``,
plans the same task unbalanced for ``objective_unbalanced``; and submits ``~/plan_status``
last, with the same header.

Recording (parameter ``record``): every received request and every published message goes to
a `recording.RecordingThread`, which does all disk work off the executor and worker threads
and publishes each status only after the status and everything before it is in the MCAP
file (group commit). The bag starts with a ``cable_balance_planner.parameters`` Metadata
record, written again after every accepted parameter change.

Shutdown (SIGINT, SIGTERM; a second signal cuts the waits short): waiting requests get an
ERROR status; the plan in progress is given `SHUTDOWN_GRACE` seconds, then answered with an
ERROR status and abandoned; the recording is drained and closed. A failed close makes the
exit code 1.
"""

import functools
import logging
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
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool, Float64MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from . import measured_state, messages, replanning, task_messages
from .node_log import LogBridge
from .node_main import PROG
from .params import check_command_line, current_values, declare_parameters, ParameterGuard
from .recording import open_recorder, RecordingHook, RecordingThread
from .requests import check_limits, parse_task, Request
from ..core.planning.config import NODE_NAME
from ..core.planning.pipeline import compare_unbalanced, plan
from ..core.planning.warmup import prepare_solvers, solver_kind

# Plan outputs: latched, so that a subscriber that joins after a plan still gets it.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# ~/plan_status: latched too, and deep, so that a burst of statuses is not overwritten in
# the writer's history before a reader has them.
STATUS_DEPTH = 1000
STATUS_QOS = QoSProfile(depth=STATUS_DEPTH, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Inputs: reliable and volatile (an old latched request is not replayed at start-up), and
# KEEP_ALL: a reliable writer is held back rather than a request dropped.
REQUEST_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_ALL,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
INPUTS = {'goal_pose': PoseStamped, 'plan_request': MultiDOFJointTrajectory}
# In publication order; plan_status comes last.
OUTPUTS = {'pulley_trajectory': JointTrajectory, 'cable_trajectory': JointTrajectory,
           'end_effector_trajectory': MultiDOFJointTrajectory, 'end_effector_path': Path,
           'counterweights': Float64MultiArray, 'markers': MarkerArray,
           'plan_status': DiagnosticArray}
# Published beside the outputs and not recorded: ~/ready (std_msgs/Bool, latched:
# false until the model is loaded or compiled, then true) and ~/last_plan_status (latched,
# depth 1: only the newest status, for `ros2 topic echo --once`).
READY_TOPIC = 'ready'
LAST_STATUS_TOPIC = 'last_plan_status'
# Seconds that shutdown gives the plan in progress before it answers it and leaves it.
SHUTDOWN_GRACE = 3.0
# Seconds that shutdown waits for the recording to reach the disk, and for readers to
# acknowledge the last statuses.
RECORDING_DRAIN = 10.0
ACK_WAIT = 2.0
# Seconds between two looks of the spin loop at the stop event (SIGINT, SIGTERM).
SPIN_PERIOD = 0.1
WARM_UP = object()      # on the worker's queue: warm up for the current parameters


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
        self._measured = measured_state.MeasuredState(self._config.params['joint_states_topic'])
        self._published = None          # replanning.PublishedPlan of the last publication
        self._pubs = {name: self.create_publisher(
            kind, f'~/{name}', STATUS_QOS if name == 'plan_status' else LATCHED_QOS)
            for name, kind in OUTPUTS.items()}
        self._ready = self.create_publisher(Bool, f'~/{READY_TOPIC}', LATCHED_QOS)
        self._ready.publish(Bool(data=False))
        self._last_status = self.create_publisher(DiagnosticArray, f'~/{LAST_STATUS_TOPIC}',
                                                  LATCHED_QOS)
        self._subs = {name: self.create_subscription(
            kind, f'~/{name}', functools.partial(self._on_request, name), REQUEST_QOS)
            for name, kind in INPUTS.items()}
        self._joint_states = measured_state.subscribe(self, self._measured.topic, self._measured)
        self._bridge = LogBridge(self.get_logger())
        logging.getLogger('cable_balance_planner').addHandler(self._bridge)
        logging.getLogger('cable_balance_planner').setLevel(logging.INFO)
        self._recording, self._writer = self._open_recording(recorder_factory)
        self._guard = ParameterGuard(self, self._on_config)
        self._publish_lock = threading.RLock()
        self._answer_lock = threading.Lock()
        self._queue = queue.Queue()
        self._received = 0
        self._current = None            # the request the worker is solving
        self._cannot_plan = None        # why the last warm-up failed (None: it did not)
        self._prepared = set()          # solver_kind of the robots warmed up
        self._compiling = None          # the parameters whose compile runs (None: none)
        self.abandoned = False          # shutdown left a solve running (daemon thread)
        self._worker = threading.Thread(target=self._work, name='planner', daemon=True)
        self._worker.start()

    def _open_recording(self, factory):
        """Return the RecordingHook and the RecordingThread (None when not recording)."""
        recorder = None
        if self._config.params['record']:
            recorder = open_recorder(self._config.params['record_dir'], self.get_logger(),
                                     factory)
        hook = RecordingHook(recorder, self.get_logger())
        if recorder is None:
            return hook, None
        for topics in (self._subs, self._pubs):
            for name, endpoint in topics.items():
                qos = REQUEST_QOS if name in INPUTS else (
                    STATUS_QOS if name == 'plan_status' else LATCHED_QOS)
                hook.call('add_topic', endpoint.topic_name, INPUTS.get(name) or OUTPUTS[name],
                          qos)
        writer = RecordingThread(hook, self.get_logger())
        self._record_parameters(writer)
        return hook, writer

    def _record_parameters(self, writer):
        # (here, not at the top: with record:=false the node needs no mcap)
        from .bag_format import PARAMETERS_KEY, PARAMETERS_RECORD, parameters_yaml

        writer.add_metadata(PARAMETERS_RECORD,
                            {PARAMETERS_KEY: parameters_yaml(current_values(self))})

    # Executor thread -------------------------------------------------------------------

    def _on_config(self, config, names):
        self._config = config
        if 'start_position' in names:
            self._start = np.array(config.params['start_position'], dtype=float)
        if self._writer is not None:
            self._record_parameters(self._writer)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(names))}')
        if self._cannot_plan is not None or solver_kind(config.robot) not in self._prepared:
            # compile what they need in the worker, before the requests that follow
            if solver_kind(config.robot) not in self._prepared:
                self._compiling = ', '.join(sorted(names))
            self._queue.put(WARM_UP)

    def _on_request(self, name, msg):
        self._received += 1
        request = Request(self._received, name, msg)
        self._record(self._subs[name].topic_name, msg)
        params = self._config.params
        try:
            request.task = parse_task(name, msg, params)
            check_limits(request.task, params)
        except ValueError as error:
            self._answer(request, 'ERROR', f'bad request: {error}')
            return
        if self._compiling is not None:
            self._answer(request, 'ERROR', 'not planned: compiling the planner for the new '
                         f'parameters ({self._compiling}); send it again once the node logs '
                         "'ready'")
            return
        limit = params['queue_size']
        if self._queue.qsize() >= limit:
            self._answer(request, 'ERROR', f'request dropped: queue full ({limit} requests '
                         'are already waiting, parameter queue_size)')
            return
        self._queue.put(request)

    # Worker thread ---------------------------------------------------------------------

    def _work(self):
        self._warm_up()
        while True:
            request = self._queue.get()
            if request is None:
                return
            if request is WARM_UP:
                self._warm_up()
                continue
            self._current = request
            try:
                self._serve(request)
            except Exception as error:  # keep serving; the status says why
                self._internal_error(request, error)
            self._current = None

    def _internal_error(self, request, error):
        self.get_logger().error(f'request {request.request_id}: internal error:\n'
                                f'{traceback.format_exc()}')
        note = '' if self._cannot_plan is None else \
            f' (the node cannot plan with its current parameters: {self._cannot_plan})'
        try:
            self._answer(request, 'ERROR', f'internal error: {error!r}{note}')
        except Exception:  # nothing more to do for this request; the next one is served
            pass

    def _warm_up(self):
        """Solve one small task, so that the first request does not pay for loading."""
        config = self._config
        start = np.array(config.params['start_position'], dtype=float)
        try:        # with the default solver options: they only load the model
            prepare_solvers(config.robot, coarse=False)
            result = plan(start, start + [0.01, 0.0, -0.01], 1.0, robot=config.robot,
                          compare=False)
            if result.status == 'numerical_error':
                raise ArithmeticError(result.message)
        except ValueError:
            pass
        except Exception as error:  # the worker goes on; requests are told why
            self._cannot_plan = f'the warm-up failed: {error!r}'
            self._compiling = None
            self.get_logger().error(f'not ready: the warm-up failed, requests will be '
                                    f'answered with the error:\n{traceback.format_exc()}')
            return
        self._prepared.add(solver_kind(config.robot))
        self._cannot_plan = self._compiling = None
        self.get_logger().info('ready')
        self._ready.publish(Bool(data=True))

    def _serve(self, request):
        if request.topic == 'plan_request' and task_messages.is_task_request(request.msg):
            return task_messages.serve_task(self, request)     # K + 1 > 2 points: a task
        config = self._config
        p = config.params
        start, goal = request.task.waypoints
        try:
            start = replanning.Start(start, np.array(request.task.start_velocity), 'request') \
                if start is not None else replanning.goal_start(p, config.robot, self._start,
                                                                self._measured, self._published,
                                                                self._now_ns())
        except ValueError as error:
            self._answer(request, 'ERROR', str(error))
            return
        try:
            counterweights = (p['counterweights'] or None) if p['mode'] == 'fixed' else None
            result = plan(start.position, goal, request.task.duration, mode=p['mode'],
                          counterweights=counterweights, robot=config.robot, compare=False,
                          **replanning.plan_arguments(start, config.options))
        except ValueError as error:
            self._answer(request, 'ERROR', f'bad request: {error}')
            return
        values = messages.result_values(result)
        if self._missed_splice(request, start, values):
            return
        if not result.has_plan:
            self._answer(request, 'ERROR', f'plan failed ({result.status}): {result.message}',
                         values)
            return
        slack = messages.slack_report(result)
        if slack and p['reject_slack_plans']:
            self._answer(request, 'ERROR', f'plan not published: {slack} '
                         '(parameter reject_slack_plans)', values)
            return
        if request.answered:            # given up at shutdown meanwhile
            return
        trajectory = result.sample_rate(p['sample_rate'])
        if self._missed_splice(request, start, values):
            return
        header = Header(stamp=self._stamp(p['stamp_policy'], start.splice_ns),
                        frame_id=p['frame_id'])
        self._publish_plan(header, result, trajectory, p['pulley_trajectory_fields'])
        self._start = result.goal.copy()
        notes = [] if slack is None else [f'WARNING {slack}']
        if not result.success:          # approximate: published, with why (and its gap)
            notes.append(result.message)
        compare_ms = (self._compare(result, config, notes)
                      if p['compare'] and result.success else 0.0)
        values = messages.result_values(result)
        values.update(compare_time_ms=compare_ms, samples=trajectory.t.size,
                      start_source=start.source, start_velocity=start.velocity)
        self._answer(request, 'WARN' if slack or not result.success else 'OK',
                     '; '.join([messages.describe_plan(result)] + notes), values, header)

    def _missed_splice(self, request, start, values):
        """Answer a plan in motion not ready by its splice time (ERROR); return if it was."""
        now = self._now_ns()
        if replanning.in_time(start, now):
            return False
        self._answer(request, 'ERROR', replanning.late_message(
            start, now, self._config.params['replan_margin']), values)
        return True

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
        self._published = replanning.PublishedPlan.of(header, self._now_ns(), trajectory)

    # All threads -----------------------------------------------------------------------

    def _answer(self, request, level, message, values=None, header=None):
        """
        Give `request` its one status (later calls for it do nothing); return if it did.

        With recording on, the status is built, recorded and published by the recording
        thread once the bag holds it (`RecordingThread.submit_status`).
        """
        with self._answer_lock:
            if request.answered:
                return False
            request.answered = True
        if header is None:
            header = Header(stamp=self._stamp(self._config.params['stamp_policy']),
                            frame_id=self._config.params['frame_id'])
        values = {'request_id': request.request_id, 'request_topic': request.topic,
                  **(values or {})}
        build = functools.partial(self._build_status, request, level,
                                  messages.bounded(messages.escape(message)), values, header)
        publish = functools.partial(self._publish, 'plan_status', record=False)
        if self._writer is None:
            publish(build([])[1])
        else:
            self._writer.submit_status(build, publish)
        return True

    def _build_status(self, request, level, message, values, header, errors):
        """Return (topic, status, time) of a status, with the recording failures noted."""
        if errors:
            message += f'; recording failed: {messages.escape(errors[0])}'
            if len(errors) > 1:
                message += f' (and {len(errors) - 1} more)'
        if self._recording.recorder is not None:
            values = {**values, 'recording': 'failed' if errors else
                      self._recording.recorder.bag_path}
        # (an rclpy logging call site keeps one severity: two calls)
        if level == 'ERROR':
            self.get_logger().error(f'request {request.request_id} ({request.topic}): {message}')
        else:
            self.get_logger().info(f'request {request.request_id} ({request.topic}): {message}')
        status = messages.plan_status(header, level, message, values)
        if self._writer is not None:        # recorded and published: serialized once
            status = serialize_message(status)
        return self._pubs['plan_status'].topic_name, status, self._now_ns()

    def _publish(self, name, msg, record=True):
        """Publish `msg` (or its CDR bytes); recorded, serialized once for both."""
        record = record and self._writer is not None
        if record and not isinstance(msg, bytes):
            msg = serialize_message(msg)
        with self._publish_lock:
            try:
                self._pubs[name].publish(msg)
                if name == 'plan_status':
                    self._last_status.publish(msg)
            except Exception:  # the context may be shut down meanwhile (SIGINT, SIGTERM)
                if rclpy.ok(context=self.context):
                    raise
                return
        if record:
            self._record(self._pubs[name].topic_name, msg)

    def _record(self, topic, msg):
        if self._writer is not None:
            self._writer.write(topic, msg, self._now_ns())

    def _stamp(self, policy, splice_ns=None):
        if splice_ns is not None:       # a plan in motion: stamped with its splice time
            return Time(sec=splice_ns // 1_000_000_000, nanosec=splice_ns % 1_000_000_000)
        return Time() if policy == 'zero' else self.get_clock().now().to_msg()

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def shutdown(self, grace=SHUTDOWN_GRACE, hurry=None):
        """
        Answer every request, stop the worker and close the recording; return if it closed.

        The waiting requests get an ERROR status; the plan in progress gets `grace` seconds
        (less once `hurry`, a threading.Event, is set), then an ERROR status, and is left to
        the daemon worker thread. The recording is then drained and closed.

        Returns
        -------
        bool
            False if the recording could not be completed (logged).

        """
        while True:
            try:
                request = self._queue.get_nowait()
            except queue.Empty:
                break
            if request is not None and request is not WARM_UP:
                self._answer(request, 'ERROR', 'not planned: the node shut down')
        self._queue.put(None)
        waited = time.monotonic()
        _wait(functools.partial(_join, self._worker), grace, hurry)
        waited = time.monotonic() - waited      # less than grace after a second signal
        current = self._current
        self.abandoned = self._worker.is_alive()
        if self._worker.is_alive() and current is not None and self._answer(
                current, 'ERROR', f'not finished: the node shut down while solving it '
                f'(waited {waited:.1f} s)'):
            self.get_logger().warning(f'request {current.request_id}: abandoned at shutdown')
        ok = True
        if self._writer is not None:
            self._writer.stop_soon()
            ok = _wait(self._writer.join, RECORDING_DRAIN, hurry)
            if not ok:
                self.get_logger().error('the recording did not reach the disk in '
                                        f'{RECORDING_DRAIN:g} s; closing it as it is')
        self._pubs['plan_status'].wait_for_all_acked(Duration(seconds=ACK_WAIT))
        logging.getLogger('cable_balance_planner').removeHandler(self._bridge)
        return self._recording.close() and ok


def _join(thread, timeout):
    thread.join(timeout)
    return not thread.is_alive()


def _wait(join, timeout, hurry=None):
    """Call join(step) until it returns True, `timeout` passes or `hurry` is set."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if join(0.05):
            return True
        if hurry is not None and hurry.is_set():
            break
    return join(0.0)


def main(args=None):
    """
    Run the node until SIGINT or SIGTERM; return the exit code.

    Returns
    -------
    int
        0 after a clean shutdown, 1 if the recording could not be completed, 2 if the
        parameters given at start-up are invalid.

    """
    if not os.environ.get('AMENT_PREFIX_PATH'):
        os.environ['AMENT_PREFIX_PATH'] = sys.prefix
    code = check_command_line(args, PROG)   # the parameters file as the offline planner reads it
    if code is not None:
        return code
    # SIGINT and SIGTERM only set an event that the spin loop polls: rclpy's own handlers
    # were seen to leave the executor waiting in rcl_wait now and then, so that the node
    # never exited. The context stays valid until the node has shut down, so waiting
    # requests still get their status. A second signal cuts the shutdown waits short.
    stop, hurry = threading.Event(), threading.Event()

    def on_signal(*_):
        (hurry if stop.is_set() else stop).set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # noqa: B902 - rclpy's RCLError: bad --ros-args, params file
        print(f'{PROG}: error: {_first_line(error)}', file=sys.stderr)
        return 2
    node, code = None, 0
    try:
        node = PlannerNode()
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as error:
        print(f'{PROG}: error: invalid parameters: {error}', file=sys.stderr)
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
        abandoned = False
        if node is not None:
            if not node.shutdown(hurry=hurry):
                code = code or 1
            abandoned = node.abandoned
            node.destroy_node()
        rclpy.try_shutdown()
    if abandoned:
        # a solve still runs in the daemon worker: the interpreter's finalization would race
        # with it (seen: a failed flush of stdout, exit code 120); everything is answered,
        # recorded and closed, so leave at once
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _first_line(error):
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return messages.escape(lines[0] if lines else repr(error))


def main_entry():
    """Console-script entry point (the installed scripts use ``node_main.main_entry``)."""
    from .node_main import main_entry as entry
    entry()


if __name__ == '__main__':
    main_entry()
