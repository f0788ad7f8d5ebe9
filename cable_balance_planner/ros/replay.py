"""
`cable-balance-replay`: play a recording back over ROS 2, or re-solve its requests.

``replay BAG`` republishes every recorded message on its topic, with the recorded relative
timing (scaled by ``--rate``) and the recorded QoS (latched topics stay latched: a late
subscriber still gets the last message while the replay runs, see ``--keep-alive``).

``replay --replan BAG`` needs no ROS graph: it re-solves every recorded request
(``~/goal_pose`` and ``~/plan_request``) with the current solver and compares the
counterweights and the objective with the recorded results (``~/plan_status``,
``~/counterweights``), prints a table, and exits 1 on any difference beyond tolerance.

``replay --rebuild-metadata BAG`` rewrites ``metadata.yaml`` from the MCAP file (after a
crash); ``--repair`` also rewrites the MCAP file with its summary.

Exit codes: 0 success, 1 differences found (--replan), 2 bad input (no such bag, ...).
"""

import argparse
from dataclasses import dataclass, field
import importlib
import math
import re
import sys
import time

from .bag_format import parse_qos_profiles
from .bag_reader import BagError, read_mcap, rebuild_metadata, repair_bag, resolve_bag
from ..console import run

NODE = 'cable_balance_planner'
GOAL_POSE = f'/{NODE}/goal_pose'
PLAN_REQUEST = f'/{NODE}/plan_request'
PLAN_STATUS = f'/{NODE}/plan_status'
COUNTERWEIGHTS = f'/{NODE}/counterweights'
END_EFFECTOR_TRAJECTORY = f'/{NODE}/end_effector_trajectory'
DIAGNOSTIC_ERROR = 2
# Discovery before playing (s): the graph must stay unchanged this long, within the timeout.
# Fast DDS on loopback was measured to match a subscriber that already runs 0.0-2.6 s after
# the publisher was created, on a loaded 2-core machine (benchmarks/bench_discovery.py).
DISCOVERY_SETTLE = 3.0
DISCOVERY_TIMEOUT = 10.0
POLL_PERIOD = 0.02
# Longest wait (s) for the subscribers to acknowledge the last reliable messages.
ACK_TIMEOUT = 5.0


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message}\n')


def _positive(text):
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f'must be > 0, got {text}')
    return value


def _non_negative(text):
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f'must be >= 0, got {text}')
    return value


def build_parser():
    """Return the argument parser of cable-balance-replay."""
    p = _Parser(prog='cable-balance-replay', description=(
        'Replay a cable_balance_planner recording (rosbag2 MCAP bag) over ROS 2, or re-solve '
        'its requests with the current solver and compare (--replan).'))
    p.add_argument('bag', metavar='BAG', help='bag directory (or its .mcap file)')
    p.add_argument('--rate', type=_positive, default=1.0,
                   help='playback speed factor (default 1)')
    p.add_argument('--loop', action='store_true', help='play again and again')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='play only these topics (full names, or relative to the node: '
                        'goal_pose)')
    p.add_argument('--start-offset', type=_non_negative, default=0.0, metavar='S',
                   help='skip the first S seconds of the recording')
    p.add_argument('--discovery-timeout', type=_non_negative, default=DISCOVERY_TIMEOUT,
                   metavar='S',
                   help='before playing, wait until the subscribers that exist are matched '
                        'and the ROS graph has been unchanged for '
                        f'{DISCOVERY_SETTLE:g} s, at most S seconds (default '
                        f'{DISCOVERY_TIMEOUT:g})')
    p.add_argument('--delay', type=_non_negative, default=0.0, metavar='S',
                   help='wait S more seconds after discovery (default 0)')
    p.add_argument('--wait-for-subscribers', type=_non_negative, default=0.0, metavar='S',
                   help='before playing, wait up to S seconds until each topic of --topics '
                        '(without --topics: any played topic) has a subscriber')
    p.add_argument('--keep-alive', type=_non_negative, default=0.0, metavar='S',
                   help='keep the publishers (and the latched messages) S seconds after '
                        'the last message; inf: until Ctrl-C (default 0)')
    p.add_argument('--replan', action='store_true',
                   help='re-solve every recorded request and compare with the recorded '
                        'results; exit 1 on a difference')
    p.add_argument('--config', metavar='YAML',
                   help="--replan: robot/solver parameters file (default: the paper's robot)")
    p.add_argument('--start-position', nargs=3, type=float, metavar=('X', 'Y', 'Z'),
                   help='--replan: start of the first goal_pose plan when the bag does not '
                        "show it (default: the config's start_position)")
    p.add_argument('--rtol', type=_non_negative, default=1e-3,
                   help='--replan: relative tolerance on the objective (default 1e-3)')
    p.add_argument('--atol', type=_non_negative, default=1e-3, metavar='KG',
                   help='--replan: absolute tolerance on the counterweights, kg '
                        '(default 1e-3)')
    p.add_argument('--rebuild-metadata', action='store_true',
                   help='rewrite metadata.yaml from the MCAP file and exit')
    p.add_argument('--repair', action='store_true',
                   help='rewrite an unfinished MCAP file with its summary, and '
                        'metadata.yaml, then exit')
    return p


# --- reading -------------------------------------------------------------------------------

def load(bag):
    """
    Read a bag; return (contents, messages sorted by log time, file order within ties).

    Raises
    ------
    BagError
        If `bag` is not a readable bag.

    """
    _, mcap_path = resolve_bag(bag)
    contents = read_mcap(mcap_path)
    order = sorted(range(len(contents.messages)),
                   key=lambda i: (contents.messages[i].log_time, i))
    return contents, [contents.messages[i] for i in order]


def message_class(name):
    """Return the rclpy message class of ``pkg/msg/Type``."""
    parts = name.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3:
        raise LookupError(f'not a ROS 2 type name: {name!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise LookupError(f'message type {name} is not installed') from None


def qos_from_dict(profile):
    """Return the rclpy QoSProfile of one rosbag2 QoS map (string or integer enums)."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile
    from rclpy.qos import ReliabilityPolicy

    def policy(enum, key, default):
        value = profile.get(key, default)
        try:
            if isinstance(value, int):
                return enum(value)
            return enum[str(value).upper()]
        except (KeyError, ValueError):
            return enum[default.upper()]

    def duration(key):
        value = profile.get(key) or {}
        ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
        return Duration(nanoseconds=min(ns, 2 ** 63 - 1))

    history = policy(HistoryPolicy, 'history', 'keep_last')
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history, depth=max(1, int(profile.get('depth', 10) or 10)),
        reliability=policy(ReliabilityPolicy, 'reliability', 'reliable'),
        durability=policy(DurabilityPolicy, 'durability', 'volatile'),
        deadline=duration('deadline'), lifespan=duration('lifespan'),
        liveliness=policy(LivelinessPolicy, 'liveliness', 'system_default'),
        liveliness_lease_duration=duration('liveliness_lease_duration'),
        avoid_ros_namespace_conventions=bool(
            profile.get('avoid_ros_namespace_conventions', False)))


# --- replay over ROS 2 ---------------------------------------------------------------------

def schedule(messages, start_offset=0.0, rate=1.0):
    """
    Return [(seconds after the replay start, message)] for the messages to play.

    Parameters
    ----------
    messages : list of mcap.records.Message
        Sorted by log time.
    start_offset : float
        Seconds of the recording skipped at its start.
    rate : float
        Playback speed factor.

    """
    if not messages:
        return []
    base = messages[0].log_time + int(round(start_offset * 1e9))
    return [((m.log_time - base) / 1e9 / rate, m) for m in messages if m.log_time >= base]


def _sleep_until(deadline, ok):
    """Sleep until time.monotonic() reaches `deadline`; return False if `ok()` turns False."""
    while ok():
        wait = deadline - time.monotonic()
        if wait <= 0:
            return True
        time.sleep(min(wait, 0.05))
    return False


def wait_for_discovery(node, publishers, timeout, settle=DISCOVERY_SETTLE, ok=lambda: True):
    """
    Wait until the subscribers that exist are matched, at most `timeout` seconds.

    Done when, for every topic, the publisher has matched as many subscriptions as the ROS
    graph lists, and the graph (nodes, subscription counts) has not changed for `settle`
    seconds: DDS finds the participants already running within its first announcements,
    so a listener that has just started is matched before the first message.

    Parameters
    ----------
    node : rclpy.node.Node
        The node of the publishers.
    publishers : dict
        Topic name -> rclpy Publisher.
    timeout, settle : float
        Seconds.
    ok : callable
        Stop waiting when it returns False.

    Returns
    -------
    bool
        Whether discovery settled before the timeout.

    """
    start = last_change = time.monotonic()
    last = None
    while ok():
        now = time.monotonic()
        counts = tuple((topic, node.count_subscribers(topic), pub.get_subscription_count())
                       for topic, pub in sorted(publishers.items()))
        state = (tuple(sorted(node.get_node_names_and_namespaces())), counts)
        if state != last:
            last, last_change = state, now
        if all(matched >= known for _, known, matched in counts) and \
                now - last_change >= min(settle, timeout):
            return True
        if now - start >= timeout:
            return False
        time.sleep(POLL_PERIOD)
    return False


def wait_for_subscribers(publishers, wanted, timeout, ok=lambda: True):
    """
    Wait up to `timeout` s until each topic of `wanted` has a subscriber (None: any topic).

    Returns
    -------
    bool
        Whether they have.

    """
    if wanted:
        chosen = [pub for topic, pub in publishers.items() if topic in wanted]

        def ready():
            return all(pub.get_subscription_count() > 0 for pub in chosen)
    else:
        def ready():
            return any(pub.get_subscription_count() > 0 for pub in publishers.values())
    deadline = time.monotonic() + timeout
    while ok() and not ready():
        if time.monotonic() >= deadline:
            return False
        time.sleep(POLL_PERIOD)
    return ready()


def _wait_for_acks(publishers):
    """Give the subscribers up to ACK_TIMEOUT s to acknowledge the reliable messages."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + ACK_TIMEOUT
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        try:
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:  # noqa: B902 - the context was shut down (SIGINT, SIGTERM)
            return


def play(contents, messages, args, log=print):
    """Publish `messages` over ROS 2 as `args` say; return the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .params import check_domain_id

    check_domain_id()
    wanted = None
    if args.topics:     # full names, or names relative to the node: 'goal_pose'
        wanted = {t if t.startswith('/') else f'/{NODE}/{t}' for t in args.topics}
    channels = {cid: c for cid, c in contents.channels.items()
                if wanted is None or c.topic in wanted}
    if wanted is not None:
        missing = wanted - {c.topic for c in channels.values()}
        if missing:
            log(f'cable-balance-replay: not in the bag: {", ".join(sorted(missing))}',
                file=sys.stderr)
            if not channels:
                return 2
    messages = [m for m in messages if m.channel_id in channels]
    rclpy.init(args=['--ros-args'])
    node = rclpy.create_node('cable_balance_replay')
    try:
        publishers = {}
        for cid, channel in channels.items():
            schema = contents.schemas.get(channel.schema_id)
            try:
                msg_type = message_class(schema.name if schema else '')
            except LookupError as error:
                log(f'cable-balance-replay: skipping {channel.topic}: {error}',
                    file=sys.stderr)
                continue
            profiles = parse_qos_profiles(channel.metadata.get('offered_qos_profiles', ''))
            qos = qos_from_dict(profiles[0] if profiles else {})
            publishers[cid] = node.create_publisher(msg_type, channel.topic, qos)
        by_topic = {channels[cid].topic: pub for cid, pub in publishers.items()}
        wait_for_discovery(node, by_topic, args.discovery_timeout, ok=rclpy.ok)
        if args.wait_for_subscribers > 0:
            wait_for_subscribers(by_topic, wanted, args.wait_for_subscribers, ok=rclpy.ok)
        _sleep_until(time.monotonic() + args.delay, rclpy.ok)
        plan = schedule(messages, args.start_offset, args.rate)
        while True:
            start = time.monotonic()
            for offset, message in plan:
                publisher = publishers.get(message.channel_id)
                if publisher is None:
                    continue
                if not _sleep_until(start + offset, rclpy.ok):
                    break
                publisher.publish(bytes(message.data))
            if not args.loop or not plan or not rclpy.ok():
                break
        _wait_for_acks(publishers.values())
        log(f'cable-balance-replay: published {len(plan)} messages on '
            f'{len(publishers)} topics')
        if args.keep_alive > 0:
            _sleep_until(time.monotonic() + args.keep_alive, rclpy.ok)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


# --- replan --------------------------------------------------------------------------------

_NUMBER = re.compile(r'[-+]?(?:inf|nan|(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)', re.IGNORECASE)


def _numbers(text):
    """Return (values, printed resolutions) of the numbers in `text`."""
    values, resolutions = [], []
    for token in _NUMBER.findall(text or ''):
        values.append(float(token))
        mantissa, _, exponent = token.lower().partition('e')
        decimals = len(mantissa.split('.')[1]) if '.' in mantissa else 0
        resolutions.append(0.5 * 10.0 ** (int(exponent or 0) - decimals))
    return values, resolutions


@dataclass
class Recorded:
    """What the node recorded for one request (see `recorded_result`)."""

    ok: bool
    message: str = ''
    mode: str = 'balanced'
    objective: float = None
    objective_resolution: float = 0.0
    objective_unbalanced: float = None
    counterweights: list = None
    counterweights_resolution: float = 0.0
    start: list = None
    goal: list = None
    final_time: float = None
    values: dict = field(default_factory=dict)
    index: int = None               # position of the status in the file (messages)
    trajectory: tuple = None        # (start, tf) of the plan's end-effector trajectory
    mismatch: str = None            # set when the status does not answer its request


def recorded_result(status):
    """
    Interpret one recorded ``diagnostic_msgs/DiagnosticStatus`` of ``~/plan_status``.

    The one place that knows the node's key names: keys are compared lower-case with
    spaces and dashes as underscores, so 'request id' and 'request_id' both work. Numbers
    are read from the value strings, with the resolution they were printed with.

    Parameters
    ----------
    status : diagnostic_msgs.msg.DiagnosticStatus
        A status of the node: level OK/ERROR, message, key/values ('mode', 'objective',
        'objective_unbalanced', 'counterweights', optionally 'start', 'goal',
        'final_time').

    Returns
    -------
    Recorded

    """
    level = status.level
    level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
    values = {re.sub(r'[\s\-]+', '_', kv.key.strip().lower()): kv.value
              for kv in status.values}
    out = Recorded(ok=level < DIAGNOSTIC_ERROR, message=status.message, values=values)
    out.mode = values.get('mode', 'balanced').strip().lower() or 'balanced'
    objective, res = _numbers(values.get('objective', values.get('j', '')))
    if objective:
        out.objective, out.objective_resolution = objective[0], res[0]
    unbalanced, _ = _numbers(values.get('objective_unbalanced', ''))
    if unbalanced and math.isfinite(unbalanced[0]):
        out.objective_unbalanced = unbalanced[0]
    mc, res = _numbers(values.get('counterweights', values.get('counterweights_kg', '')))
    if mc:
        out.counterweights, out.counterweights_resolution = mc, max(res)
    for key in ('start', 'goal'):
        point, _ = _numbers(values.get(key, ''))
        if len(point) == 3:
            setattr(out, key, point)
    tf, _ = _numbers(values.get('final_time', values.get('tf', '')))
    if tf:
        out.final_time = tf[0]
    out.ok = out.ok and out.objective is not None and math.isfinite(out.objective)
    return out


@dataclass
class Request:
    """One recorded request, what the node answered, and the parameters it ran with."""

    topic: str
    goal: list
    start: list = None
    final_time: float = None
    recorded: Recorded = None
    request_id: int = None
    task: bool = False
    index: int = None               # position of the request in the file (messages)
    configs: list = field(default_factory=list)


def _translation(point):
    t = point.transforms[0].translation
    return [t.x, t.y, t.z]


def _seconds(duration):
    return duration.sec + duration.nanosec * 1e-9


def collect_requests(contents, messages=None):
    """
    Pair the recorded requests with the recorded results by request id.

    The node numbers the requests it receives 1, 2, ... (both topics together) and records
    each one as it arrives, so the k-th request in the file has ``request_id`` k; its
    ``~/plan_status`` is the one with that id, wherever it is (a dropped request's status
    comes before those of requests queued earlier). The outputs of a successful plan
    (``~/counterweights``, ``~/end_effector_trajectory``) are the last ones recorded
    before its status. A ``goal_pose`` request's start and motion time come from its
    trajectory. Each request also gets `Request.configs`: see `attach_parameters`.

    Parameters
    ----------
    contents : McapContents
        The bag, messages in file order.
    messages : list, optional
        Unused (the file order is the order that counts); kept for callers.

    Returns
    -------
    list of Request

    """
    from rclpy.serialization import deserialize_message

    types = {}
    for cid, channel in contents.channels.items():
        schema = contents.schemas.get(channel.schema_id)
        if channel.topic in (GOAL_POSE, PLAN_REQUEST, PLAN_STATUS, COUNTERWEIGHTS,
                             END_EFFECTOR_TRAJECTORY) and schema is not None:
            types[cid] = (channel.topic, message_class(schema.name))
    requests, statuses = [], {}
    weights = trajectory = None
    for index, m in enumerate(contents.messages):
        if m.channel_id not in types:
            continue
        topic, msg_type = types[m.channel_id]
        msg = deserialize_message(bytes(m.data), msg_type)
        if topic == GOAL_POSE:
            p = msg.pose.position
            request = Request(topic, [p.x, p.y, p.z])
        elif topic == PLAN_REQUEST:
            points = msg.points
            if len(points) >= 2 and points[0].transforms and points[-1].transforms:
                request = Request(topic, _translation(points[-1]), _translation(points[0]),
                                  _seconds(points[-1].time_from_start),
                                  task=len(points) > 2)
            else:
                request = Request(topic, None)
        elif topic == PLAN_STATUS:
            for status in msg.status:
                recorded = recorded_result(status)
                try:
                    request_id = int(recorded.values.get('request_id', ''))
                except ValueError:
                    continue        # not the answer to a request (e.g. a recording error)
                if recorded.ok:
                    if weights is not None:
                        recorded.counterweights = weights
                        recorded.counterweights_resolution = 0.0
                    recorded.trajectory = trajectory
                    weights = trajectory = None
                recorded.index = index
                statuses.setdefault(request_id, recorded)
            continue
        elif topic == COUNTERWEIGHTS:
            weights = list(msg.data)
            continue
        else:
            if len(msg.points) >= 2 and msg.points[0].transforms:
                trajectory = (_translation(msg.points[0]),
                              _seconds(msg.points[-1].time_from_start))
            continue
        request.request_id, request.index = len(requests) + 1, index
        requests.append(request)
    for request in requests:
        recorded = request.recorded = statuses.get(request.request_id)
        if recorded is None:
            continue
        topic = recorded.values.get('request_topic')
        if topic and topic != request.topic.rsplit('/', 1)[-1]:
            recorded.mismatch = f'the status of request {request.request_id} is for {topic}'
        if request.topic == GOAL_POSE:
            start, tf = recorded.trajectory or (None, None)
            request.start = start or recorded.start
            request.final_time = tf or recorded.final_time
    return requests


def recorded_parameters(contents, err=None):
    """
    Return [(messages before it, PlannerConfig)] of the parameters records of a bag.

    The node writes a Metadata record `core.planning.config.PARAMETERS_METADATA` (key
    `core.planning.config.PARAMETERS_KEY`: a ROS 2 parameters file) when the recording opens and
    again after each parameter change. A record that does not read back is reported on
    `err` and left out.
    """
    from ..core.planning.config import config_from_yaml_text, PARAMETERS_KEY, PARAMETERS_METADATA

    err = sys.stderr if err is None else err
    out = []
    records = zip(contents.metadata, contents.metadata_positions)
    for k, (record, position) in enumerate(records):
        if record.name != PARAMETERS_METADATA:
            continue
        try:
            config = config_from_yaml_text(record.metadata.get(PARAMETERS_KEY, ''),
                                           f'recorded parameters #{len(out) + 1}')
        except ValueError as error:
            print(f'cable-balance-replay: warning: {error}; record ignored', file=err)
            continue
        out.append((position, config))
    return out


def attach_parameters(requests, records, override=None, override_name=None, err=None):
    """
    Set `Request.configs` of every request: the parameters to re-plan it with.

    A request is re-planned with the parameters in force when the node received it (the
    last record before it); if they do not reproduce it, the record before that one and
    those recorded between the request and its status (a change while it waited) are
    tried too. `override` (``--config``) replaces them, with a
    warning on `err` naming the parameters that differ. Without records and override: the
    paper's robot and the default solver options, with a warning.

    Returns
    -------
    PlannerConfig
        The first configuration in force (for the start of the first goal_pose plan).

    """
    from ..core.planning.config import config_from_params, differences

    err = sys.stderr if err is None else err
    if override is not None:
        differ = sorted({name for _, config in records
                         for name in differences(config, override)})
        if differ:
            print(f'cable-balance-replay: warning: --config {override_name} differs from the '
                  f'parameters recorded in the bag ({", ".join(differ)}); re-planning with '
                  '--config', file=err)
        for request in requests:
            request.configs = [override]
        return override
    if not records:
        print('cable-balance-replay: warning: the bag records no parameters (recorded by an '
              "older node); re-planning with the paper's robot and the default solver "
              'options (give --config)', file=err)
        default = config_from_params({})
        for request in requests:
            request.configs = [default]
        return default
    for request in requests:
        before = [c for position, c in records if position <= request.index]
        status = request.recorded.index if request.recorded is not None else request.index
        later = [c for position, c in records if request.index < position <= status]
        # in force at receipt first; around a change, the one before it too (a record
        # written while the request was still in the writer's open chunk precedes it)
        request.configs = (before[::-1][:2] or [records[0][1]]) + later
    return records[0][1]


def _differs(a, b, rtol, atol, resolution=0.0):
    return abs(a - b) > max(atol, rtol * abs(b), resolution)


# What a recorded ERROR status means for the replan: re-plan ('failed': the solver failed,
# it should fail again), or skip and count (the node did not plan it, or did not publish).
SKIPPED = {    # kind -> (result in the table, name in the summary)
    'dropped': ('skipped: dropped (queue full)', 'dropped'),
    'shutdown': ('skipped: not planned (shutdown)', 'shutdown'),
    'not planned': ('skipped: not planned', 'not planned'),
    'malformed': ('rejected as a bad request: not re-planned', 'bad request'),
    'slack': ('skipped: planned, not published (slack cable)', 'not published (slack)'),
    'rejected': ('rejected by the node: not re-planned', 'rejected'),
    'no status': ('skipped: no recorded status', 'no status'),
    'task': ('skipped: a task (several moves) is not re-planned', 'task'),
}


def classify(request):
    """Return 'plan', 'failed' or a key of `SKIPPED` for a collected request."""
    rec = request.recorded
    if rec is None:
        return 'no status'
    message, solver_status = rec.message, rec.values.get('status', '')
    if not rec.ok and message.startswith('bad request'):
        return 'malformed'          # a malformed task too: refused, not a task to skip
    if request.task:
        return 'task'
    if rec.ok:
        return 'plan'
    if 'dropped' in message or 'queue full' in message:
        return 'dropped'
    if 'shut down' in message:          # not planned, or not finished, at shutdown
        return 'shutdown'
    if message.startswith('not planned'):
        return 'not planned'
    if message.startswith('bad request') or request.goal is None:
        return 'malformed'
    if 'reject_slack_plans' in message or message.startswith('plan not published'):
        return 'slack'
    if message.startswith('plan failed') or solver_status not in ('', 'success'):
        return 'failed'
    return 'rejected'


def replan(requests, start_position, rtol, atol, out=None):
    """
    Re-solve `requests` with their parameters; print a table; return the exit code.

    Requests the node planned (OK/WARN) or failed to plan (a solver failure) are re-planned
    and compared; the others (dropped, shut down, malformed, not published) are listed,
    counted and not differences.

    Parameters
    ----------
    requests : list of Request
        From `collect_requests`, with `Request.configs` set (`attach_parameters`).
    start_position : list of float
        Start of the first goal_pose plan when the bag does not show it.
    rtol : float
        Relative tolerance on the objectives.
    atol : float
        Absolute tolerance on the counterweights, kg.
    out : file, optional
        Where the table goes (default sys.stdout).

    Returns
    -------
    int
        0 if every re-planned request agrees, 1 otherwise.

    """
    out = sys.stdout if out is None else out
    rows, bad, ok, skipped = [], 0, 0, {}
    current = list(start_position)
    for request in requests:
        rec = request.recorded
        kind = classify(request)
        row = {'k': request.request_id, 'name': request.topic.rsplit('/', 1)[-1],
               'mode': rec.mode if rec else '?', 'J_rec': None, 'J_now': None,
               'mc_rec': None, 'mc_now': None}
        if rec is not None and rec.mismatch:
            row['result'] = f'DIFF: not paired ({rec.mismatch})'
        elif kind in SKIPPED:
            row['mode'] = rec.mode if rec and 'mode' in rec.values else '-'
            row['result'], label = SKIPPED[kind]
            skipped[label] = skipped.get(label, 0) + 1
        else:
            start = request.start if request.start is not None else (
                current if request.topic == GOAL_POSE else None)
            row['J_rec'], row['mc_rec'] = rec.objective, rec.counterweights
            row['result'], result = _replan_one(request, start, rtol, atol)
            if result is not None:
                row['J_now'], row['mc_now'] = result.objective, list(result.counterweights)
            if rec.ok:
                current = list(request.goal)
        if row['result'] == 'ok':
            ok += 1
        elif row['result'].startswith('DIFF'):
            bad += 1
        rows.append(row)
    _print_table(rows, out)
    summary = f'{len(rows)} requests: {ok} ok, {bad} differ'
    if skipped:
        summary += '; not compared: ' + ', '.join(
            f'{label} {n}' for label, n in skipped.items())
    print(summary, file=out)
    return 0 if bad == 0 else 1


def _replan_one(request, start, rtol, atol):
    """Re-plan one request with each candidate configuration; return (result word, plan)."""
    from ..core.planning.pipeline import plan

    rec = request.recorded
    counterweights = rec.counterweights if rec.mode == 'fixed' else None
    word, shown = None, None
    for config in request.configs:
        tf = request.final_time
        if tf is None and request.topic == GOAL_POSE:
            tf = config.params['final_time']
        try:
            result = plan(start, request.goal, tf, mode=rec.mode,
                          counterweights=counterweights, robot=config.robot,
                          compare=rec.objective_unbalanced is not None,
                          **config.options.__dict__)
            success, error = result.success, result.message
        except ValueError as exc:
            result, success, error = None, False, str(exc)
        got = _compare(rec, result if success else None, error, rtol, atol)
        if word is None or got == 'ok':
            word, shown = got, (result if success else None)
        if got == 'ok':
            break
    return word, shown


def _compare(rec, result, error, rtol, atol):
    if not rec.ok:
        return 'ok' if result is None else 'DIFF: recorded ERROR, now solves'
    if result is None:
        return f'DIFF: now fails ({error})'
    problems = []
    if _differs(result.objective, rec.objective, rtol, 0.0, rec.objective_resolution):
        problems.append('objective')
    if rec.objective_unbalanced is not None and result.objective_unbalanced is not None and \
            _differs(result.objective_unbalanced, rec.objective_unbalanced, rtol, 0.0):
        problems.append('objective_unbalanced')
    if rec.counterweights is None:
        problems.append('no recorded counterweights')
    elif len(rec.counterweights) != len(result.counterweights) or any(
            _differs(a, b, 0.0, atol, rec.counterweights_resolution)
            for a, b in zip(result.counterweights, rec.counterweights)):
        problems.append('counterweights')
    return 'ok' if not problems else 'DIFF: ' + ', '.join(problems)


def _fmt(value, spec='.6g'):
    if value is None:
        return '-'
    if isinstance(value, (list, tuple)):
        return '[' + ' '.join(format(v, '.4f') for v in value) + ']'
    return format(value, spec)


def _print_table(rows, out):
    header = ('#', 'request', 'mode', 'J recorded', 'J replanned', 'mc recorded (kg)',
              'mc replanned (kg)', 'result')
    table = [header] + [(str(r['k']), r['name'], r['mode'], _fmt(r['J_rec']),
                         _fmt(r['J_now']), _fmt(r['mc_rec']), _fmt(r['mc_now']),
                         r['result']) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    for row in table:
        print('  '.join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip(), file=out)


def run_replan(contents, args, out=None, err=None):
    """Run ``--replan`` on a loaded bag; return the exit code (see `replan`)."""
    from ..core.planning.config import load_config

    require_ros('--replan')
    override = load_config(args.config) if args.config else None
    requests = collect_requests(contents)
    first = attach_parameters(requests, recorded_parameters(contents, err), override,
                              args.config, err)
    start = args.start_position or first.params['start_position']
    return replan(requests, start, args.rtol, args.atol, out)


class RosMissing(ValueError):
    """The ROS 2 Python packages (extra 'ros') are not installed."""


def require_ros(what):
    """
    Raise RosMissing unless rclpy imports.

    Raises
    ------
    RosMissing
        ``WHAT needs the ROS 2 Python packages (rclpy): pip install
        'cable_balance_planner[ros]'``.

    """
    try:
        import rclpy.serialization  # noqa: F401
    except ImportError:
        raise RosMissing(f'{what} needs the ROS 2 Python packages (rclpy): '
                         "pip install 'cable_balance_planner[ros]'") from None


# --- entry points --------------------------------------------------------------------------

def main(argv=None):
    """Run cable-balance-replay; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        if args.rebuild_metadata or args.repair:
            metadata = repair_bag(args.bag) if args.repair else rebuild_metadata(args.bag)
            print(f'cable-balance-replay: wrote metadata.yaml: {metadata["message_count"]} '
                  f'messages on {len(metadata["topics_with_message_count"])} topics')
            return 0
        contents, messages = load(args.bag)
        if args.replan:
            return run_replan(contents, args)
        require_ros('playing a bag')
        return play(contents, messages, args)
    except (BagError, ValueError, LookupError, OSError) as error:
        print(f'cable-balance-replay: error: {error}', file=sys.stderr)
        return 2


def main_entry():
    """Console-script entry point (a closed pipe or Ctrl-C ends it quietly)."""
    run(main)


if __name__ == '__main__':
    main_entry()
