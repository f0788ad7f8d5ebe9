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

The workloads themselves (tasks, random moves, their files) are in `workload`.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
import math
import multiprocessing
import os
import signal
import threading
import time

import numpy as np

from .moves import MoveSolver, solve_move, totals
from .task import solve_task
from .workload import check_workload, TaskSpec
from ..indirect.bvp import SolverOptions
from ..model.robot import paper_robot

# Default half-width (kg) and number of points of the scan of the total J along each mass
# axis around the recommended masses (the figure of `cable-balance-design --plot`).
SCAN_HALF_WIDTH = 0.5
SCAN_POINTS = 5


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


def max_workers():
    """Return the largest pool of the design: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def check_workers(workers):
    """
    Return `workers` (None: `max_workers`) if it is a number of processes from 1 to it.

    Raises
    ------
    ValueError
        ``workers must be from 1 to 2 (the CPUs of this machine), got 100000``.

    """
    if workers is None:
        return max_workers()
    if isinstance(workers, bool) or int(workers) != workers or not \
            1 <= workers <= max_workers():
        raise ValueError(f'workers must be from 1 to {max_workers()} (the CPUs of this '
                         f'machine), got {workers}')
    return int(workers)


def _ignore_interrupt():
    """Pool worker initializer: Ctrl-C is the parent's to handle (it ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_executor(workers=None, jobs=None):
    """
    Return a process pool of `workers` processes (default `max_workers`), or None for 1.

    No more processes than `jobs` (the moves) are started. Workers are forked where that
    is safe (Linux, one thread), so they start with this process's compiled model;
    otherwise they are started fresh ('forkserver' or 'spawn'). They ignore SIGINT: a
    Ctrl-C reaches the parent, which shuts the pool down (`console.run`).
    """
    workers = check_workers(workers)
    if jobs is not None:
        workers = max(1, min(workers, int(jobs)))
    if workers == 1:
        return None
    methods = multiprocessing.get_all_start_methods()
    if 'fork' in methods and threading.active_count() == 1:
        method = 'fork'
    else:
        method = 'forkserver' if 'forkserver' in methods else 'spawn'
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method),
                               initializer=_ignore_interrupt)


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
        Processes of the default pool, from 1 (no pool) to `max_workers` (the default),
        and no more than the moves.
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
    pool_size = max(1, min(check_workers(workers), len(moves)))
    if own_pool:
        # load the compiled model here first: forked workers then start with it
        solve_move(robot, moves[0], 'fixed', None, options.__dict__)
        executor = default_executor(pool_size)
    try:
        solver = MoveSolver(robot, moves, options, executor, progress)
        result = solve_task(solver, 'balanced')
        offsets = None
        if scan is not False and result.success:
            offsets = (np.linspace(-SCAN_HALF_WIDTH, SCAN_HALF_WIDTH, SCAN_POINTS)
                       if scan is True else np.asarray(scan, dtype=float))
            scanned = mass_scan(solver, result.counterweights, offsets, result.objective)
    except BaseException:       # Ctrl-C: end the workers now, not after their solves
        if own_pool and executor is not None:
            shutdown_now(executor)
            executor = None
        raise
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


def shutdown_now(executor):
    """Shut a process pool down without waiting for its solves: its workers are ended."""
    processes = list((getattr(executor, '_processes', None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(1.0)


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


__all__ = ['TaskReport', 'DesignResult', 'design_counterweights', 'default_executor',
           'mass_scan']
