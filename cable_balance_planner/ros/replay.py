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

NODE = 'cable_balance_planner'
GOAL_POSE = f'/{NODE}/goal_pose'
PLAN_REQUEST = f'/{NODE}/plan_request'
PLAN_STATUS = f'/{NODE}/plan_status'
COUNTERWEIGHTS = f'/{NODE}/counterweights'
END_EFFECTOR_TRAJECTORY = f'/{NODE}/end_effector_trajectory'
DIAGNOSTIC_ERROR = 2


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
    p.add_argument('--delay', type=_non_negative, default=0.5, metavar='S',
                   help='wait S seconds after creating the publishers, for discovery '
                        '(default 0.5)')
    p.add_argument('--wait-for-subscribers', type=_non_negative, default=0.0, metavar='S',
                   help='before playing, wait up to S seconds until every played topic has '
                        'a subscriber (DDS discovery can take a few seconds)')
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


def play(contents, messages, args, log=print):
    """Publish `messages` over ROS 2 as `args` say; return the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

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
        if args.wait_for_subscribers > 0:
            deadline = time.monotonic() + args.wait_for_subscribers
            _sleep_until(deadline, lambda: rclpy.ok() and any(
                p.get_subscription_count() == 0 for p in publishers.values()))
        time.sleep(args.delay)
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
    if unbalanced:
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
    """One recorded request and what the node answered."""

    topic: str
    goal: list
    start: list = None
    final_time: float = None
    recorded: Recorded = None


def _translation(point):
    t = point.transforms[0].translation
    return [t.x, t.y, t.z]


def _seconds(duration):
    return duration.sec + duration.nanosec * 1e-9


def collect_requests(contents, messages):
    """
    Pair the recorded requests with the recorded results, in order.

    The k-th status of ``~/plan_status`` answers the k-th request; the outputs of the
    successful ones (``~/counterweights``, ``~/end_effector_trajectory``) come in the same
    order. A ``goal_pose`` request's start and motion time come from its trajectory.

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
    requests, statuses, counterweights, trajectories = [], [], [], []
    for m in messages:
        if m.channel_id not in types:
            continue
        topic, msg_type = types[m.channel_id]
        msg = deserialize_message(bytes(m.data), msg_type)
        if topic == GOAL_POSE:
            p = msg.pose.position
            requests.append(Request(topic, [p.x, p.y, p.z]))
        elif topic == PLAN_REQUEST:
            if len(msg.points) >= 2 and msg.points[0].transforms and msg.points[1].transforms:
                requests.append(Request(topic, _translation(msg.points[1]),
                                        _translation(msg.points[0]),
                                        _seconds(msg.points[1].time_from_start)))
            else:
                requests.append(Request(topic, None))
        elif topic == PLAN_STATUS and msg.status:
            # one status per request; other statuses (e.g. a recording error) have no id
            parsed = [recorded_result(s) for s in msg.status]
            with_id = [r for r in parsed if 'request_id' in r.values]
            statuses.extend(with_id or parsed[:1])
        elif topic == COUNTERWEIGHTS:
            counterweights.append(list(msg.data))
        elif len(msg.points) >= 2 and msg.points[0].transforms:
            trajectories.append((_translation(msg.points[0]),
                                 _seconds(msg.points[-1].time_from_start)))
    successes = 0
    for request, recorded in zip(requests, statuses):
        request.recorded = recorded
        if not recorded.ok:
            continue
        if successes < len(counterweights):
            recorded.counterweights = counterweights[successes]
            recorded.counterweights_resolution = 0.0
        if successes < len(trajectories) and request.topic == GOAL_POSE:
            request.start, request.final_time = trajectories[successes]
        successes += 1
    for request in requests:
        recorded = request.recorded
        if recorded is not None and request.topic == GOAL_POSE:
            request.start = request.start or recorded.start
            request.final_time = request.final_time or recorded.final_time
    return requests


def _differs(a, b, rtol, atol, resolution=0.0):
    return abs(a - b) > max(atol, rtol * abs(b), resolution)


def replan(requests, config, start_position, rtol, atol, out=None):
    """
    Re-solve `requests` with the current solver; print a table; return the exit code.

    Parameters
    ----------
    requests : list of Request
        From `collect_requests`.
    config : cable_balance_planner.core.config.PlannerConfig
        Robot and solver options of the re-solve.
    start_position : list of float
        Start of the first goal_pose plan when the bag does not show it.
    rtol : float
        Relative tolerance on the objectives.
    atol : float
        Absolute tolerance on the counterweights, kg.
    out : file, optional
        Where the table goes (default sys.stdout).

    """
    from ..core.planner import plan

    out = sys.stdout if out is None else out
    rows, bad = [], 0
    current = list(start_position)
    for k, request in enumerate(requests, 1):
        rec = request.recorded
        name = request.topic.rsplit('/', 1)[-1]
        start = request.start if request.start is not None else (
            current if request.topic == GOAL_POSE else None)
        tf = request.final_time
        if request.topic == GOAL_POSE and tf is None:
            tf = config.params['final_time']
        row = {'k': k, 'name': name, 'mode': rec.mode if rec else '?', 'J_rec': None,
               'J_now': None, 'mc_rec': None, 'mc_now': None, 'result': ''}
        if rec is None:
            row['result'] = 'no recorded status'
        elif request.goal is None or start is None:
            row['result'] = 'request not understood'
        else:
            row['J_rec'], row['mc_rec'] = rec.objective, rec.counterweights
            counterweights = rec.counterweights if rec.mode == 'fixed' else None
            try:
                result = plan(start, request.goal, tf, mode=rec.mode,
                              counterweights=counterweights, robot=config.robot,
                              **config.options.__dict__)
                success, error = result.success, result.message
            except ValueError as exc:
                result, success, error = None, False, str(exc)
            if success:
                row['J_now'], row['mc_now'] = result.objective, list(result.counterweights)
            row['result'] = _compare(rec, result if success else None, error, rtol, atol)
            if rec.ok:
                current = list(request.goal)
        if row['result'] != 'ok':
            bad += 1
        rows.append(row)
    _print_table(rows, out)
    print(f'{len(rows)} requests: {len(rows) - bad} ok, {bad} differ', file=out)
    return 0 if bad == 0 else 1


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
            from ..core.config import config_from_params, load_config
            config = load_config(args.config) if args.config else config_from_params({})
            start = args.start_position or config.params['start_position']
            requests = collect_requests(contents, messages)
            return replan(requests, config, start, args.rtol, args.atol)
        return play(contents, messages, args)
    except (BagError, ValueError, LookupError, OSError) as error:
        print(f'cable-balance-replay: error: {error}', file=sys.stderr)
        return 2


def main_entry():
    """Console-script entry point."""
    sys.exit(main())


if __name__ == '__main__':
    main_entry()
