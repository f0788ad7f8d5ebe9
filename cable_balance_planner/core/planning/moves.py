"""
The moves of a task and their solves: `Move`, `check_task`, `solve_move` and `MoveSolver`.

For given counterweights the moves of a task are independent rest-to-rest problems
(`pipeline.plan` each); `MoveSolver` runs them in rounds through any
``concurrent.futures.Executor`` (`SerialExecutor`: in this process) and keeps a task
deadline: once it has passed, a job is answered ``time_budget`` without a solve, and a
job's budget never reaches past it.
"""

from concurrent.futures import Executor, Future
from dataclasses import dataclass
import math
import time

import numpy as np

from .pipeline import plan
from .ranges import MAX_MOTION_TIME
from ..result import PlanResult

# A job with less time than this left before the task's deadline is not started, s.
MIN_JOB_BUDGET = 0.01


class SerialExecutor(Executor):
    """A `concurrent.futures.Executor` that runs every call at once, in this process."""

    def submit(self, fn, /, *args, **kwargs):
        """Run ``fn(*args, **kwargs)`` now; return a completed Future."""
        future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as error:  # delivered by future.result(), as a pool does
            future.set_exception(error)     # (Ctrl-C is not: it stops the round at once)
        return future


@dataclass(frozen=True)
class Move:
    """One rest-to-rest move of a task: start, goal (shape (3,)) and motion time tf."""

    start: tuple
    goal: tuple
    final_time: float


def solve_move(robot, move, mode, counterweights, options):
    """
    Plan one move through `pipeline.plan`; the work item of the executors.

    Its arguments and its result are plain picklable data (robot parameters, tuples, a
    dict of solver options; a PlanResult, whose compiled system pickles as its arguments
    and is rebuilt where it arrives, with the control law of the limits it was solved
    with), so any executor can run it in another process or on another machine.

    Parameters
    ----------
    robot : RobotParameters
        The robot.
    move : Move
        Start, goal and motion time.
    mode : {'balanced', 'fixed'}
        As for `plan`.
    counterweights : tuple of float or None
        Fixed mode: the masses, kg.
    options : dict
        Fields of SolverOptions.

    Returns
    -------
    PlanResult

    """
    return plan(move.start, move.goal, move.final_time, mode=mode,
                counterweights=counterweights, robot=robot, compare=False, **options)


class MoveSolver:
    """
    Solve the moves of a problem for given masses, through an executor.

    Parameters
    ----------
    robot : RobotParameters
    moves : list of Move
    options : SolverOptions
    executor : concurrent.futures.Executor, optional
        Default: a `SerialExecutor` (in this process).
    progress : callable, optional
        ``progress(stage, solves_in_round, solves_in_total)`` after each round.
    budget : float, optional
        Seconds the whole problem may take from now (default: no deadline). A job never
        gets more of its own budget than is left, and once it has run out a job is
        answered with a failed ``time_budget`` result without a solve.

    """

    def __init__(self, robot, moves, options, executor=None, progress=None, budget=None):
        """Keep the problem; see the class docstring."""
        self.robot, self.moves = robot, list(moves)
        self.options = dict(options.__dict__)
        self.executor = SerialExecutor() if executor is None else executor
        self.progress = progress
        self.solves = 0
        self.rounds = 0
        self._deferred = []
        self.budget = budget
        self.deadline = None if budget is None else time.perf_counter() + budget

    @property
    def expired(self):
        """Whether the deadline has passed."""
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def submit(self, jobs):
        """
        Submit a batch of jobs to the executor; return their futures.

        Parameters
        ----------
        jobs : list of (int, str, array_like or None[, dict])
            (move index, mode, fixed-mode masses[, solver options that differ]).

        """
        futures = []
        for k, mode, mc, *changes in jobs:
            options = {**self.options, **(changes[0] if changes else {})}
            masses = None if mc is None else tuple(float(m) for m in mc)
            left = math.inf if self.deadline is None else self.deadline - time.perf_counter()
            if left < MIN_JOB_BUDGET:
                futures.append(_done(out_of_time(self.robot, self.moves[k], mode, masses,
                                                 self.budget)))
                continue
            options['time_budget'] = min(options['time_budget'], left)
            futures.append(self.executor.submit(solve_move, self.robot, self.moves[k], mode,
                                                masses, options))
        deferred, self._deferred = self._deferred, []
        for jobs_, futures_ in deferred:
            futures_.extend(self.submit(jobs_))
        return futures

    def defer(self, jobs):
        """
        Queue jobs behind the next batch that is submitted; return their future list.

        The list fills when that batch is submitted; `gather` it after the batch.
        """
        futures = []
        self._deferred.append((jobs, futures))
        return futures

    def gather(self, futures, stage=''):
        """Wait for submitted jobs; return their results, attached, in order."""
        results = [f.result() for f in futures]
        self.solves += len(futures)
        self.rounds += 1
        if self.progress is not None:
            self.progress(stage, len(futures), self.solves)
        return results

    def run(self, jobs, stage=''):
        """
        Solve a batch of jobs, all submitted at once (one round).

        Parameters
        ----------
        jobs : list of (int, str, array_like or None)
            (move index, mode, fixed-mode masses).
        stage : str
            Name of the round for `progress`.

        Returns
        -------
        list of PlanResult
            In the order of `jobs`, attached.

        """
        return self.gather(self.submit(jobs), stage)

    def at_masses(self, mc_list, stage=''):
        """
        Solve every move for each set of masses in `mc_list` (one round).

        Returns
        -------
        list of (float, ndarray, list of PlanResult)
            Per set of masses: total J (inf if a move failed), total gradient dJ/dmc
            (NaN if a move failed) and the move results.

        """
        K = len(self.moves)
        jobs = [(k, 'fixed', mc) for mc in mc_list for k in range(K)]
        results = self.run(jobs, stage)
        out = []
        for i in range(len(mc_list)):
            part = results[i * K:(i + 1) * K]
            out.append((*totals(part), part))
        return out


def out_of_time(robot, move, mode, counterweights, budget):
    """Return the failed result of a job that the task's deadline left no time for."""
    return PlanResult(success=False, status='time_budget',
                      message=f'not solved: the time budget of the whole task ({budget:.3g} '
                      's) ran out', mode=mode, start=np.array(move.start),
                      goal=np.array(move.goal), final_time=move.final_time, robot=robot,
                      counterweights=None if counterweights is None else
                      np.array(counterweights))


def _done(result):
    future = Future()
    future.set_result(result)
    return future


def totals(results):
    """Return the total J and its gradient -sum mu_k(tf_k) of move results (inf, NaN: failed)."""
    if not all(r.success for r in results):
        return math.inf, np.full(results[0].robot.n_cables, np.nan)
    return (float(sum(r.objective for r in results)),
            np.sum([r.dJ_dmc for r in results], axis=0))


def check_task(robot, waypoints, times, cycle=False):
    """
    Validate a task; return its moves.

    Parameters
    ----------
    robot : RobotParameters
        The robot whose workspace must hold the waypoints.
    waypoints : array_like, shape (K + 1, 3), or (K, 3) for a cycle
        Rest positions, m. A cycle returns to waypoints[0] after the last one.
    times : array_like, shape (K,)
        Motion time of each move, s.
    cycle : bool
        Whether the task returns to waypoints[0].

    Returns
    -------
    list of Move

    Raises
    ------
    ValueError
        Naming the field (``waypoints[k]``, ``times[k]``) and what is wrong.

    """
    try:
        points = [np.array(p, dtype=float) for p in waypoints]
    except (TypeError, ValueError):
        raise ValueError('waypoints must be a list of [x, y, z] points') from None
    points = [robot.check_position(p, f'waypoints[{k}]') for k, p in enumerate(points)]
    if cycle and len(points) >= 2:
        points.append(points[0])
    K = len(points) - 1
    if K < 1:
        raise ValueError(f'waypoints must hold at least 2 points, got {len(points)}')
    try:
        times = np.array(times, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'times must be {K} numbers of seconds, one per move') from None
    if times.size != K:
        raise ValueError(f'times must hold one motion time per move: {K} for '
                         f'{len(waypoints)} waypoints{" (a cycle)" if cycle else ""}, '
                         f'got {times.size}')
    for k, tf in enumerate(times):
        if not math.isfinite(tf) or tf <= 0.0:
            raise ValueError(f'times[{k}] must be finite and > 0 s, got {tf:g}')
        if tf > MAX_MOTION_TIME:
            raise ValueError(f'times[{k}] must be at most {MAX_MOTION_TIME:g} s, got {tf:g}')
    return [Move(tuple(points[k]), tuple(points[k + 1]), float(times[k])) for k in range(K)]
