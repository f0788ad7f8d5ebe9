"""
`cable-balance-replay`: play a recording back over ROS 2, or re-solve its requests.

``replay BAG`` republishes every recorded message on its topic, with the recorded relative
timing (scaled by ``--rate``) and the recorded QoS (latched topics stay latched: a late
subscriber still gets the last message while the replay runs, see ``--keep-alive``).

``replay --replan BAG`` needs no ROS graph: it re-solves every recorded request
(``~/goal_pose`` and ``~/plan_request``) with the current solver and compares the
counterweights and the objective with the recorded results (``~/plan_status``,
``~/counterweights``), prints a table, and exits 1 on any difference beyond tolerance
(module `replan`).

``replay --rebuild-metadata BAG`` rewrites ``metadata.yaml`` from the MCAP file (after a
crash); ``--repair`` also rewrites the MCAP file with its summary.

Exit codes: 0 success, 1 differences found (--replan), 2 bad input (no such bag, ...).
"""

import argparse
import importlib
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


def published_line(sent, scheduled, topics, stopped):
    """Return the closing line of a replay: what was published, and if it stopped early."""
    line = f'cable-balance-replay: published {sent} messages on {topics} topics'
    if stopped:
        line += f' (stopped early: {scheduled} were scheduled)'
    return line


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
        sent, stopped = 0, False
        while True:
            start = time.monotonic()
            for offset, message in plan:
                publisher = publishers.get(message.channel_id)
                if publisher is None:
                    continue
                if not _sleep_until(start + offset, rclpy.ok):
                    stopped = True
                    break
                publisher.publish(bytes(message.data))
                sent += 1
            if not args.loop or not plan or not rclpy.ok():
                break
        _wait_for_acks(publishers.values())
        log(published_line(sent, len(plan), len(publishers), stopped or not rclpy.ok()))
        if args.keep_alive > 0:
            _sleep_until(time.monotonic() + args.keep_alive, rclpy.ok)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


# --- entry points --------------------------------------------------------------------------

def main(argv=None):
    """Run cable-balance-replay; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.replan and (args.repair or args.rebuild_metadata):
        parser.error(f'--replan and --{"repair" if args.repair else "rebuild-metadata"} '
                     'cannot be used together (the repair writes the bag and exits)')
    try:
        if args.rebuild_metadata or args.repair:
            metadata = repair_bag(args.bag) if args.repair else rebuild_metadata(args.bag)
            print(f'cable-balance-replay: wrote metadata.yaml: {metadata["message_count"]} '
                  f'messages on {len(metadata["topics_with_message_count"])} topics')
            return 0
        from .replan import require_ros, run_replan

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
