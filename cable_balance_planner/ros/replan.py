"""
``cable-balance-replay --replan``: re-solve a recording's requests and compare the results.

Needs no ROS graph (only rclpy's deserialisation): every recorded request (``~/goal_pose``
and ``~/plan_request``) is re-solved with the current solver and the parameters the node
ran with (the bag's parameters record), and its counterweights and objective are compared
with the recorded results (``~/plan_status``, ``~/counterweights``). A table is printed;
differences beyond tolerance make the exit code 1. Outcomes that depend on time (a
recorded or a new ``time_budget``) are solved again with a larger budget, and reported
apart as "not comparable" when one side still ran out of time: they are not differences.
"""

from dataclasses import dataclass, field
import math
import re
import sys

from .bag_reader import BagError
from .replay import COUNTERWEIGHTS, DIAGNOSTIC_ERROR, END_EFFECTOR_TRAJECTORY, GOAL_POSE
from .replay import message_class, PLAN_REQUEST, PLAN_STATUS

# Outcomes that depend on the time a solve had (the machine's load), not on the solver:
# re-solved with REPLAN_BUDGET_FACTOR times the time budget, and reported apart as "not
# comparable" when the recorded or the new outcome still is one of them.
TIME_DEPENDENT = ('time_budget', 'approximate')
REPLAN_BUDGET_FACTOR = 10.0
NOT_COMPARABLE = 'not comparable'
# The node's topics that --replan reads, and their types.
NODE_TYPES = {GOAL_POSE: 'geometry_msgs/msg/PoseStamped',
              PLAN_REQUEST: 'trajectory_msgs/msg/MultiDOFJointTrajectory',
              PLAN_STATUS: 'diagnostic_msgs/msg/DiagnosticArray',
              COUNTERWEIGHTS: 'std_msgs/msg/Float64MultiArray',
              END_EFFECTOR_TRAJECTORY: 'trajectory_msgs/msg/MultiDOFJointTrajectory'}


def node_channels(contents):
    """
    Return channel id -> (topic, message class) of the node's topics in a bag.

    Raises
    ------
    BagError
        If the bag holds none of the node's request topics, or one of its topics with
        another type (another program's bag): what it holds, in one line.

    """
    types = {}
    for cid, channel in contents.channels.items():
        if channel.topic not in NODE_TYPES:
            continue
        schema = contents.schemas.get(channel.schema_id)
        name = schema.name if schema is not None else '(no schema)'
        if name != NODE_TYPES[channel.topic]:
            raise BagError(f'not a recording of the planner node: {channel.topic} holds '
                           f'{name}, not {NODE_TYPES[channel.topic]}')
        types[cid] = (channel.topic, message_class(name))
    if not any(topic in (GOAL_POSE, PLAN_REQUEST) for topic, _ in types.values()):
        topics = sorted({c.topic for c in contents.channels.values()})
        shown = ', '.join(topics[:5]) + (f' and {len(topics) - 5} more' if len(topics) > 5
                                         else '')
        raise BagError('not a recording of the planner node: none of its request topics '
                       f'({GOAL_POSE}, {PLAN_REQUEST}) is in the bag (it holds '
                       f'{shown or "no topics"})')
    return types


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

    types = node_channels(contents)
    requests, statuses = [], {}
    weights = trajectory = None
    for index, m in enumerate(contents.messages):
        if m.channel_id not in types:
            continue
        topic, msg_type = types[m.channel_id]
        try:
            msg = deserialize_message(bytes(m.data), msg_type)
        except Exception:  # noqa: B902 - rclpy raises several kinds for bad CDR
            raise BagError(f'message {index + 1} on {topic} is not a valid '
                           f'{NODE_TYPES[topic]}: the bag cannot be read') from None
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
    counted and not differences. An outcome that depends on time (`TIME_DEPENDENT`,
    recorded or new) is solved again with `REPLAN_BUDGET_FACTOR` times the budget; if one
    side still is one, the request is "not comparable", counted apart, not a difference.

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
    rows, bad, ok, skipped, apart = [], 0, 0, {}, 0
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
        elif row['result'].startswith(NOT_COMPARABLE):
            apart += 1
        rows.append(row)
    _print_table(rows, out)
    summary = f'{len(rows)} requests: {ok} ok, {bad} differ'
    if apart:
        summary += f', {apart} not comparable (time-dependent outcomes)'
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
        options = dict(config.options.__dict__)
        for attempt in range(2):
            try:
                result = plan(start, request.goal, tf, mode=rec.mode,
                              counterweights=counterweights, robot=config.robot,
                              compare=rec.objective_unbalanced is not None, **options)
                success, error = result.success, result.message
            except ValueError as exc:
                result, success, error = None, False, str(exc)
            if attempt or result is None or result.status not in TIME_DEPENDENT:
                break
            # an outcome that depends on time: once more with a larger budget
            options['time_budget'] = REPLAN_BUDGET_FACTOR * options['time_budget']
        got = _time_dependent(rec, result, options['time_budget']) or \
            _compare(rec, result if success else None, error, rtol, atol)
        if word is None or got == 'ok':
            word, shown = got, (result if success else None)
        if got == 'ok':
            break
    return word, shown


def _recorded_status(rec):
    return rec.values.get('status', '') if rec is not None else ''


def _time_dependent(rec, result, budget):
    """Return the 'not comparable' word if either outcome depends on time, else None."""
    recorded = _recorded_status(rec)
    if recorded in TIME_DEPENDENT:
        now = 'none' if result is None else result.status
        return (f'{NOT_COMPARABLE}: recorded {recorded} (depends on the load; now {now} '
                f'with {budget:g} s)')
    if result is not None and result.status in TIME_DEPENDENT:
        return f'{NOT_COMPARABLE}: {result.status} now, with {budget:g} s'
    return None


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
