"""
Counterweight design for a workload: which masses to mount for a set of tasks.

A workload is a list of tasks (`TaskSpec`: waypoints, motion times, cycle) and/or seeded
random moves in a region of the workspace (`RandomMoves`: a box, or the anchors' hull
shrunk by a margin; a number of moves; a range of motion times). The counterweights are
mounted once and serve every move, so the design minimises the sum of all moves' efforts
over one set of masses, exactly as `task.plan_task` does for one task (`task.solve_task`
on all the moves of the workload), and reports every task against the two references: no
counterweights (mc = 0) and each move with its own optimal masses (the lower bound).

The moves are independent for given masses; their solves run through any
``concurrent.futures.Executor`` (default: a process pool over the machine's cores), so a
Dask ``Client.get_executor()`` can take the place of the pool.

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

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
import math
import multiprocessing
import os
import threading
import time

import numpy as np

from .task import check_task, Move, MoveSolver, solve_move, solve_task, totals
from ..indirect.bvp import SolverOptions
from ..model.robot import _hull_2d, paper_robot

# Default half-width (kg) and number of points of the scan of the total J along each mass
# axis around the recommended masses (the figure of `cable-balance-design --plot`).
SCAN_HALF_WIDTH = 0.5
SCAN_POINTS = 5
# Rejection sampling of random points: largest number of draws per accepted point.
MAX_DRAWS = 1000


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
    out = []
    for task in tasks:
        try:
            moves = check_task(robot, task.waypoints, task.times, task.cycle)
        except ValueError as error:
            raise ValueError(f"task '{task.name}': {error}") from None
        out.append((task, moves))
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
    try:
        t_lo, t_hi = (float(v) for v in spec.final_time)
    except (TypeError, ValueError):
        raise ValueError('workload: final_time must be [min, max] in s, got '
                         f'{spec.final_time!r}') from None
    if not (math.isfinite(t_lo) and math.isfinite(t_hi) and 0.0 < t_lo <= t_hi):
        raise ValueError(f'workload: final_time must be [min, max] with 0 < min <= max s, '
                         f'got [{t_lo:g}, {t_hi:g}]')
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
        if not isinstance(random_moves.seed, int) or isinstance(random_moves.seed, bool):
            raise ValueError(f'workload: seed must be an integer, got {random_moves.seed!r}')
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


@dataclass
class TaskReport:
    """
    One task of a design: its moves with the recommended masses against the references.

    Attributes
    ----------
    spec : TaskSpec
    moves : list of PlanResult
        Each move with the recommended counterweights.
    per_move_optimal : list of PlanResult
        Each move with its own optimal (balanced) masses.
    objective, objective_unbalanced, objective_per_move_optimal : float or None
        Sums over the task's moves, (N m)^2 s.
    min_tension : float or None
        Smallest cable tension over the task with the recommended masses, N.
    feasible : bool
        Every move solved and keeps its tensions >= robot.min_tension (and, through the
        solver, the robot's other limits).

    """

    spec: TaskSpec
    moves: list
    per_move_optimal: list
    objective: float
    objective_unbalanced: object
    objective_per_move_optimal: object
    min_tension: object
    feasible: bool

    @property
    def reduction_percent(self):
        """Reduction of J by the recommended masses against none, percent."""
        return _percent(self.objective, self.objective_unbalanced)

    @property
    def above_optimum_percent(self):
        """How much the recommended masses cost above the per-move optima, percent."""
        J, Jopt = self.objective, self.objective_per_move_optimal
        if Jopt is None or not math.isfinite(J) or Jopt <= 0.0:
            return math.nan
        return 100.0 * (J / Jopt - 1.0)


def _percent(J, J0):
    if J0 is None or not math.isfinite(J) or J0 <= 0.0:
        return math.nan
    return 100.0 * (1.0 - J / J0)


@dataclass
class DesignResult:
    """
    Result of `design_counterweights`.

    Attributes
    ----------
    success, status, message
        As for a task.
    counterweights : ndarray, shape (n,)
        The recommended masses, kg.
    tasks : list of TaskReport
    objective, objective_unbalanced, objective_per_move_optimal : float or None
        Totals over the workload, (N m)^2 s.
    active_bounds : list of int
    kkt_residual : float
    iterations, solves : int
    solve_time_ms : float
    workers : int or None
        Processes of the default pool (None: a given executor).
    scan : dict or None
        ``{'offsets': (m,), 'objective': (n, m)}``: total J at the recommended masses
        plus offsets[j] on axis i (NaN where a bound or a failure), or None.
    robot : RobotParameters
    task : TaskResult
        All moves of the workload as one task.

    """

    success: bool
    status: str
    message: str
    counterweights: np.ndarray
    tasks: list
    objective: float
    objective_unbalanced: object
    objective_per_move_optimal: object
    active_bounds: list
    kkt_residual: float
    iterations: int
    solves: int
    solve_time_ms: float
    workers: object
    robot: object
    task: object
    scan: object = None

    @property
    def reduction_percent(self):
        """Reduction of the total J against no counterweights, percent."""
        return _percent(self.objective, self.objective_unbalanced)

    @property
    def moves(self):
        """Return the number of moves of the workload."""
        return sum(len(t.moves) for t in self.tasks)


def default_executor(workers=None):
    """
    Return a process pool of `workers` processes (default os.cpu_count()), or None for 1.

    Workers are forked where that is safe (Linux, one thread), so they start with this
    process's compiled model; otherwise they are started fresh ('forkserver' or 'spawn').
    """
    workers = os.cpu_count() or 1 if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f'workers must be >= 1, got {workers}')
    if workers == 1:
        return None
    methods = multiprocessing.get_all_start_methods()
    if 'fork' in methods and threading.active_count() == 1:
        method = 'fork'
    else:
        method = 'forkserver' if 'forkserver' in methods else 'spawn'
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method))


def design_counterweights(tasks=(), random_moves=None, *, robot=None, executor=None,
                          workers=None, progress=None, scan=False, **solver_options):
    """
    Recommend one set of counterweights for a workload and compare it per task.

    Minimises the total effort of all moves of all tasks, sum_k J_k(mc) (eq. 32 per move),
    over 0 <= mc <= mc_max, as `plan_task` does for one task.

    Parameters
    ----------
    tasks : sequence of TaskSpec
        The tasks of the workload.
    random_moves : RandomMoves, optional
        Seeded random moves added as one-move tasks ``random 1`` ...
    robot : RobotParameters, optional
        Default: the paper's robot.
    executor : concurrent.futures.Executor, optional
        Runs the single-move solves (for example ``dask.distributed.Client.get_executor()``).
        Default: a process pool of `workers` processes, shut down at the end.
    workers : int, optional
        Processes of the default pool (default os.cpu_count(); 1: no pool).
    progress : callable, optional
        ``progress(stage, solves_in_round, solves_in_total)`` after each round.
    scan : bool or array_like
        Also evaluate the total J along each mass axis around the recommended masses, at
        these offsets (kg; True: `SCAN_POINTS` offsets within +-`SCAN_HALF_WIDTH`).
    **solver_options
        Fields of SolverOptions.

    Returns
    -------
    DesignResult

    Raises
    ------
    ValueError
        For a malformed workload, naming the task and the field.

    """
    t0 = time.perf_counter()
    robot = paper_robot() if robot is None else robot
    unknown = set(solver_options) - set(SolverOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown solver option(s): {", ".join(sorted(unknown))}')
    options = SolverOptions(**solver_options)
    workload = check_workload(robot, tasks, random_moves)
    moves = [m for _, task_moves in workload for m in task_moves]
    own_pool = executor is None
    pool_size = (os.cpu_count() or 1) if workers is None else int(workers)
    if own_pool:
        # load the compiled model here first: forked workers then start with it
        solve_move(robot, moves[0], 'fixed', None, options.__dict__)
        executor = default_executor(workers)
    try:
        solver = MoveSolver(robot, moves, options, executor, progress)
        result = solve_task(solver, 'balanced')
        offsets = None
        if scan is not False and result.success:
            offsets = (np.linspace(-SCAN_HALF_WIDTH, SCAN_HALF_WIDTH, SCAN_POINTS)
                       if scan is True else np.asarray(scan, dtype=float))
            scanned = mass_scan(solver, result.counterweights, offsets, result.objective)
    finally:
        if own_pool and executor is not None:
            executor.shutdown()
    reports, k = [], 0
    for spec, task_moves in workload:
        K = len(task_moves)
        part = result.moves[k:k + K]
        own = result.per_move_optimal[k:k + K]
        k += K
        J = totals(part)[0]
        J0 = float(sum(m.objective_unbalanced for m in part)) \
            if all(m.objective_unbalanced is not None for m in part) else None
        Jopt = float(sum(m.objective for m in own)) if all(m.success for m in own) else None
        T_min = min(float(np.min(m.min_tension)) for m in part) if all(
            m.success for m in part) else None
        reports.append(TaskReport(spec, part, own, J, J0, Jopt, T_min, all(
            m.success and m.tension_feasible and getattr(m, 'limits_feasible', True)
            for m in part)))
    return DesignResult(
        success=result.success, status=result.status, message=result.message,
        counterweights=result.counterweights, tasks=reports, objective=result.objective,
        objective_unbalanced=result.objective_unbalanced,
        objective_per_move_optimal=result.objective_per_move_optimal,
        active_bounds=result.active_bounds, kkt_residual=result.kkt_residual,
        iterations=result.iterations, solves=solver.solves,
        solve_time_ms=(time.perf_counter() - t0) * 1e3,
        workers=pool_size if own_pool else None, robot=robot,
        task=result,
        scan=None if offsets is None else {'offsets': offsets, 'objective': scanned})


def mass_scan(solver, mc, offsets, known=None):
    """
    Total J at mc + offsets[j] e_i for every mass axis i (one round of solves).

    `known` is the total J at mc itself, if known (then offset 0 is not solved again).

    Returns
    -------
    ndarray, shape (n, len(offsets))
        NaN where the point leaves 0 <= mc_i <= mc_max or a move failed.

    """
    n, mc_max = len(mc), solver.robot.counterweight_max
    points, where = [], []
    out = np.full((n, len(offsets)), np.nan)
    for i in range(n):
        for j, d in enumerate(offsets):
            x = np.array(mc, dtype=float)
            x[i] += d
            if d == 0.0 and known is not None:
                out[i, j] = known
            elif 0.0 <= x[i] <= mc_max:
                points.append(x)
                where.append((i, j))
    for (i, j), (J, _, _) in zip(where, solver.at_masses(points, 'scan along the mass axes')):
        out[i, j] = J if math.isfinite(J) else np.nan
    return out


__all__ = ['TaskSpec', 'RandomMoves', 'TaskReport', 'DesignResult', 'design_counterweights',
           'load_workload', 'parse_workload', 'check_workload', 'draw_moves',
           'default_executor', 'mass_scan']
