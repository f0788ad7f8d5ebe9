"""
Workloads of the counterweight design: tasks (`TaskSpec`) and seeded random moves.

A workload is a list of tasks (`TaskSpec`: waypoints, motion times, cycle) and/or seeded
random moves in a region of the workspace (`RandomMoves`: a box, or the anchors' hull
shrunk by a margin; a number of moves; a range of motion times). `load_workload` reads a
YAML file, `parse_workload` its document, `check_workload` validates it against a robot
and draws the random moves (`draw_moves`). Sizes are bounded: at most `MAX_MOVES` moves
in all, each motion time at most `ranges.MAX_MOTION_TIME`.

Workload files (YAML; doc/tasks.md)::

    tasks:
      - name: pick and place
        waypoints: [[0.5, -0.3, 1.1], [-0.1, 0.45, 0.3], [0.35, 0.05, 1.2]]
        times: [1.0, 1.0, 1.0]
        cycle: true
    workload:
      region: hull          # or box (with box: {min: [x, y, z], max: [x, y, z]})
      margin: 0.15          # m, hull only
      moves: 20
      final_time: [0.8, 1.5]
      seed: 1
"""

from dataclasses import dataclass
import math

import numpy as np

from .moves import check_task, Move
from .ranges import MAX_MOTION_TIME
from ..model.robot import _hull_2d

# Rejection sampling of random points: largest number of draws per accepted point.
MAX_DRAWS = 1000
# Most moves of a workload (its tasks' moves and its random moves together): a design
# solves every move several times per Newton step.
MAX_MOVES = 10_000


@dataclass(frozen=True)
class TaskSpec:
    """A task of a workload: `name`, waypoints (m), motion times (s), `cycle`."""

    name: str
    waypoints: tuple
    times: tuple
    cycle: bool = False


@dataclass(frozen=True)
class RandomMoves:
    """
    Seeded random rest-to-rest moves in a region of the workspace.

    Attributes
    ----------
    moves : int
        Number of moves; each is a one-move task named ``random k``.
    final_time : (float, float)
        Range of the motion times, s (uniform).
    seed : int
    region : {'hull', 'box'}
        'hull': the anchors' horizontal hull shrunk by `margin`, z from the floor (or 0
        without one) + margin to the lowest anchor - margin (or `z`); 'box': `box`.
    margin : float
        m, hull only.
    box : ((float, float, float), (float, float, float)) or None
        Lower and upper corner, box only.
    z : (float, float) or None
        Height range of the hull region, m (default from the floor and the anchors).

    """

    moves: int
    final_time: tuple
    seed: int = 0
    region: str = 'hull'
    margin: float = 0.1
    box: tuple = None
    z: tuple = None


def _name(task, k):
    return f"task '{task.get('name', f'#{k + 1}')}'" if isinstance(task, dict) else \
        f"task '{task.name}'"


def check_workload(robot, tasks=(), random_moves=None):
    """
    Validate a workload and draw its random moves.

    Parameters
    ----------
    robot : RobotParameters
        The robot whose workspace holds the workload.
    tasks : sequence of TaskSpec
        The listed tasks.
    random_moves : RandomMoves, optional
        Seeded random moves, each a one-move task ``random k``.

    Returns
    -------
    list of (TaskSpec, list of Move)

    Raises
    ------
    ValueError
        Naming the task and the field (``task 'name': waypoints[2] ...``) or the workload
        field.

    """
    out, total = [], 0
    for task in tasks:
        if len(task.waypoints) > MAX_MOVES + 1:
            raise ValueError(f"task '{task.name}': waypoints: at most {MAX_MOVES + 1} points, "
                             f'got {len(task.waypoints)}')
        try:
            moves = check_task(robot, task.waypoints, task.times, task.cycle)
        except ValueError as error:
            raise ValueError(f"task '{task.name}': {error}") from None
        out.append((task, moves))
        total += len(moves)
    count = 0 if random_moves is None else random_moves.moves
    if isinstance(count, int) and total + count > MAX_MOVES:
        raise ValueError(f'workload: at most {MAX_MOVES} moves in all (tasks and random '
                         f'moves), got {total + count}')
    if random_moves is not None:
        for k, move in enumerate(draw_moves(robot, random_moves)):
            spec = TaskSpec(f'random {k + 1}', (move.start, move.goal), (move.final_time,))
            out.append((spec, [move]))
    names = set()
    for spec, _ in out:
        if spec.name in names:
            raise ValueError(f"task '{spec.name}': name: two tasks have this name")
        names.add(spec.name)
    if not out:
        raise ValueError('workload: no tasks and no random moves')
    return out


def region_bounds(robot, spec):
    """
    Return the sampling region of `spec`: (polygon or None, lower corner, upper corner).

    Raises
    ------
    ValueError
        If the region leaves the workspace or is empty.

    """
    try:
        margin = float(spec.margin)
        z_range = None if spec.z is None else tuple(float(v) for v in spec.z)
    except (TypeError, ValueError):
        raise ValueError('workload: margin must be a number of m and z a range [min, max] '
                         f'in m, got margin {spec.margin!r}, z {spec.z!r}') from None
    if z_range is not None and len(z_range) != 2:
        raise ValueError(f'workload: z must be a range [min, max] in m, got {spec.z!r}')
    z_top = float(np.min(robot.P[:, 2]))
    if spec.region == 'box':
        if spec.box is None:
            raise ValueError('workload: box: region box needs box: {min: [x, y, z], '
                             'max: [x, y, z]}')
        lo, hi = (np.array(c, dtype=float) for c in spec.box)
        for k, corner in enumerate(np.array(np.meshgrid(*zip(lo, hi))).reshape(3, -1).T):
            try:
                robot.check_position(corner, f'corner {k + 1} of the box')
            except ValueError as error:
                raise ValueError(f'workload: box: {error}') from None
        return None, lo, hi
    if spec.region != 'hull':
        raise ValueError(f"workload: region must be 'hull' or 'box', got {spec.region!r}")
    if not math.isfinite(margin) or margin < 0.0:
        raise ValueError(f'workload: margin must be >= 0 m, got {margin:g}')
    hull = _hull_2d(robot.P[:, :2])
    if z_range is not None:
        z_lo, z_hi = z_range
    else:
        floor = robot.min_height if math.isfinite(robot.min_height) else 0.0
        z_lo, z_hi = floor + margin, z_top - margin
    for name, z in (('lower', z_lo), ('upper', z_hi)):
        X = np.append(np.mean(hull, axis=0), z)
        try:
            robot.check_position(X, f'the {name} end of the height range')
        except ValueError as error:
            raise ValueError(f'workload: {"z" if spec.z is not None else "margin"}: '
                             f'{error}') from None
    if z_lo > z_hi:
        raise ValueError(f'workload: margin {margin:g} m leaves no height range '
                         f'({z_lo:g} > {z_hi:g} m)')
    if np.min(_edge_distances(hull, np.mean(hull, axis=0)[None])) <= margin:
        raise ValueError(f"workload: margin {margin:g} m leaves nothing of the anchors' hull")
    lo = np.append(np.min(hull, axis=0), z_lo)
    hi = np.append(np.max(hull, axis=0), z_hi)
    return hull, lo, hi


def _edge_distances(hull, xy):
    """Signed distances of points xy (m, 2) inside the counter-clockwise polygon hull."""
    edges = np.roll(hull, -1, axis=0) - hull
    inward = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    return np.einsum('ej,mej->me', inward, xy[:, None, :] - hull[None, :, :])


def draw_moves(robot, spec):
    """
    Draw the seeded random moves of `spec` (np.random.default_rng(seed)).

    Returns
    -------
    list of Move

    Raises
    ------
    ValueError
        Naming the workload field that is wrong.

    """
    count = spec.moves
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f'workload: moves must be an integer >= 1, got {count!r}')
    if count > MAX_MOVES:
        raise ValueError(f'workload: moves must be at most {MAX_MOVES}, got {count}')
    try:
        t_lo, t_hi = (float(v) for v in spec.final_time)
    except (TypeError, ValueError):
        raise ValueError('workload: final_time must be [min, max] in s, got '
                         f'{spec.final_time!r}') from None
    if not (math.isfinite(t_lo) and math.isfinite(t_hi) and 0.0 < t_lo <= t_hi
            <= MAX_MOTION_TIME):
        raise ValueError(f'workload: final_time must be [min, max] with 0 < min <= max <= '
                         f'{MAX_MOTION_TIME:g} s, got [{t_lo:g}, {t_hi:g}]')
    hull, lo, hi = region_bounds(robot, spec)
    margin = float(spec.margin)
    rng = np.random.default_rng(spec.seed)

    def point():
        for _ in range(MAX_DRAWS):
            X = rng.uniform(lo, hi)
            if hull is None or np.min(_edge_distances(hull, X[None, :2])) >= margin:
                return robot.check_position(X, 'a random point')
        raise ValueError('workload: the region is too thin to draw points from')

    moves = []
    for _ in range(int(count)):
        start, goal = point(), point()
        moves.append(Move(tuple(start), tuple(goal), float(rng.uniform(t_lo, t_hi))))
    return moves


def parse_workload(document, source='workload'):
    """
    Turn the YAML document of a workload file into (tasks, random moves).

    Parameters
    ----------
    document : dict
        With ``tasks`` (a list of {name, waypoints, times, cycle}) and/or ``workload``
        ({region, margin, box, z, moves, final_time, seed}).
    source : str
        Name of the file, for the messages.

    Returns
    -------
    tasks : list of TaskSpec
    random_moves : RandomMoves or None

    Raises
    ------
    ValueError
        Naming the task and field that is wrong.

    """
    if not isinstance(document, dict) or not ({'tasks', 'workload'} & set(document)):
        raise ValueError(f'{source} must hold tasks: [...] and/or workload: {{...}}')
    unknown = sorted(set(document) - {'tasks', 'workload'})
    if unknown:
        raise ValueError(f'{source}: unknown key(s) {", ".join(unknown)}')
    tasks = []
    entries = document.get('tasks') or []
    if not isinstance(entries, list):
        raise ValueError(f'{source}: tasks must be a list')
    for k, entry in enumerate(entries):
        name = _name(entry, k)
        if not isinstance(entry, dict):
            raise ValueError(f'{name}: must be a mapping with waypoints and times')
        extra = sorted(set(entry) - {'name', 'waypoints', 'times', 'cycle'})
        if extra:
            raise ValueError(f'{name}: unknown field(s) {", ".join(extra)}')
        for key in ('waypoints', 'times'):
            if key not in entry:
                raise ValueError(f'{name}: {key}: missing')
        if not isinstance(entry['waypoints'], list):
            raise ValueError(f'{name}: waypoints must be a list of [x, y, z] points')
        times = entry['times']
        if not isinstance(times, list):
            times = [times] * (len(entry['waypoints']) - (0 if entry.get('cycle') else 1))
        cycle = entry.get('cycle', False)
        if not isinstance(cycle, bool):
            raise ValueError(f'{name}: cycle must be true or false, got {cycle!r}')
        tasks.append(TaskSpec(str(entry.get('name', f'#{k + 1}')),
                              tuple(map(_point_or_raw, entry['waypoints'])),
                              tuple(times), cycle))
    random_moves = None
    if 'workload' in document:
        spec = document['workload']
        if not isinstance(spec, dict):
            raise ValueError('workload: must be a mapping')
        keys = set(RandomMoves.__dataclass_fields__)
        extra = sorted(set(spec) - keys)
        if extra:
            raise ValueError(f'workload: unknown field(s) {", ".join(extra)}')
        for key in ('moves', 'final_time'):
            if key not in spec:
                raise ValueError(f'workload: {key}: missing')
        box = spec.get('box')
        if box is not None:
            if not isinstance(box, dict) or set(box) != {'min', 'max'}:
                raise ValueError('workload: box must be {min: [x, y, z], max: [x, y, z]}')
            box = (box['min'], box['max'])
        random_moves = RandomMoves(**{**spec, 'box': box})
        _check_region_fields(spec)
        seed = random_moves.seed
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f'workload: seed must be an integer >= 0, got {seed!r}')
        if random_moves.region == 'box' and box is not None:
            try:
                corners = [np.array(c, dtype=float).reshape(3) for c in box]
            except (TypeError, ValueError):
                raise ValueError('workload: box: min and max must be [x, y, z]') from None
            if np.any(corners[0] > corners[1]):
                raise ValueError('workload: box: min must be <= max in every coordinate')
    return tasks, random_moves


def _check_region_fields(spec):
    """Refuse the fields of one region given with the other (``region: hull`` with a box)."""
    region = spec.get('region', RandomMoves.region)
    if region == 'hull' and 'box' in spec:
        raise ValueError('workload: box: given with region hull (the default); a box needs '
                         'region: box, the hull takes margin (and z)')
    if region == 'box':
        extra = [key for key in ('margin', 'z') if key in spec]
        if extra:
            raise ValueError(f'workload: {extra[0]}: only for region hull; region box '
                             'samples its box: {min: [x, y, z], max: [x, y, z]}')


def _point_or_raw(p):
    return tuple(p) if isinstance(p, (list, tuple)) else p


def load_workload(path):
    """
    Read a workload YAML file; return (tasks, random moves) as `parse_workload`.

    Raises
    ------
    ValueError
        If the file cannot be read or parsed, naming the file.

    """
    import yaml

    try:
        with open(path) as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read workload {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'workload {path} is not valid YAML: '
                         f'{" ".join(str(error).split())}') from None
    return parse_workload(document, f'workload {path}')
