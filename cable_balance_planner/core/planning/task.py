"""
Tasks: sequences of rest-to-rest moves with one set of counterweights for all of them.

A task is a list of waypoints P_0 .. P_K and motion times tf_1 .. tf_K (optionally a cycle,
back to P_0). The end effector rests at every waypoint, so move k is the paper's
point-to-point problem from P_{k-1} to P_k in tf_k, and for given counterweights mc the
moves are independent. The objective of the task is the sum of the moves' efforts,
eq. (32) per move::

    J(mc) = sum_k J_k(mc),       dJ/dmc = -sum_k mu_k(tf_k)      (eq. 36 per move)

Fixed mode plans every move with the given masses. Balanced mode finds one set of masses
for the whole task, min J(mc) over 0 <= mc <= mc_max (the repetitive-motion balancing of
Nikoobin and Moradi), by a bounded Newton method over fixed-mode solves (`minimise_total`):
every evaluation of J solves the K moves for the same masses, in parallel through a
``concurrent.futures.Executor``, and gives the exact gradient. The single-move solver is
used only through `pipeline.plan`, so every move keeps whatever the single-move solver
keeps (tension, torque and floor limits).

Comparisons (as `plan` gives for one move): the unbalanced total (all mc = 0) and the sum
of the per-move optima (each move with its own balanced masses), the lower bound of any
common set of masses.
"""

from dataclasses import dataclass, field
import math
import time

import numpy as np

from .balancing import minimise_total, model_minimum, path_hessian, repair
from .moves import check_task, MoveSolver, totals
from .problem import check_request
from ..indirect.bvp import SolverOptions
from ..model.robot import paper_robot
from ..report import summary
from ..result import Trajectory


@dataclass
class TaskResult:
    """
    Result of `plan_task`: the common counterweights, the moves and the totals.

    Attributes
    ----------
    success : bool
    status : str
        'success' or the failure word of the first failed move ('not_converged' if the
        mass optimisation did not converge).
    message : str
    mode : str
    cycle : bool
    waypoints : ndarray, shape (K + 1, 3)
        The rest positions, the return to the start of a cycle included.
    times : ndarray, shape (K,)
        Motion time of each move, s.
    robot : RobotParameters
    counterweights : ndarray, shape (n,)
        The one set of masses of all moves, kg.
    moves : list of PlanResult
        Move k planned with `counterweights`; its ``objective_unbalanced`` is set when
        compared.
    objective : float
        Total J = sum of the moves' J, (N m)^2 s.
    objective_unbalanced : float or None
        Total J with all counterweights zero.
    objective_per_move_optimal : float or None
        Sum of the moves' J with each move's own optimal masses: the lower bound.
    per_move_optimal : list of PlanResult
        The per-move balanced plans (empty if not compared).
    dJ_dmc : ndarray, shape (n,)
        Gradient of the total, -sum mu_k(tf_k).
    active_bounds : list of int
        Masses at a bound (balanced mode).
    kkt_residual : float
        Largest projected gradient component at the result, (N m)^2 s / kg.
    iterations : int
        Newton steps of the balanced mode.
    solves : int
        Single-move solves in total.
    solve_time_ms : float

    """

    success: bool
    status: str
    message: str
    mode: str
    cycle: bool
    waypoints: np.ndarray
    times: np.ndarray
    robot: object
    counterweights: np.ndarray
    moves: list
    objective: float = math.nan
    objective_unbalanced: object = None
    objective_per_move_optimal: object = None
    per_move_optimal: list = field(default_factory=list)
    dJ_dmc: np.ndarray = None
    active_bounds: list = field(default_factory=list)
    kkt_residual: float = math.nan
    iterations: int = 0
    solves: int = 0
    solve_time_ms: float = 0.0

    @property
    def start(self):
        """First waypoint, shape (3,)."""
        return self.waypoints[0]

    @property
    def goal(self):
        """Last waypoint (the start again for a cycle), shape (3,)."""
        return self.waypoints[-1]

    @property
    def final_time(self):
        """Duration of the whole task, s."""
        return float(np.sum(self.times))

    @property
    def start_times(self):
        """Time at which each move starts, shape (K,), s."""
        return np.concatenate([[0.0], np.cumsum(self.times)[:-1]])

    @property
    def min_tension(self):
        """Smallest tension of each cable over all moves, shape (n,), N (None: failed)."""
        if not self.success:
            return None
        return np.min([m.min_tension for m in self.moves], axis=0)

    @property
    def tension_feasible(self):
        """Every move keeps every tension >= robot.min_tension."""
        return self.success and all(m.tension_feasible for m in self.moves)

    def sample_rate(self, rate):
        """
        Sample the task at about `rate` Hz: the moves back to back on one time axis.

        Move k is sampled uniformly at about `rate` Hz with both ends kept (as
        `PlanResult.sample_rate`), its times shifted by its start time; the first sample
        of every move after the first is the last of the move before and is dropped. The
        end effector rests at every waypoint, so the velocities there are set to exactly 0.

        Returns
        -------
        Trajectory
            Samples at the waypoints' times included.

        """
        if not self.success:
            raise RuntimeError(f'no trajectory: the task failed ({self.status})')
        return concatenate([m.sample_rate(rate) for m in self.moves], self.start_times)


def concatenate(trajectories, offsets):
    """
    Join sampled moves into one trajectory, with their times shifted by `offsets`.

    Parameters
    ----------
    trajectories : list of Trajectory
        Move k sampled from its t = 0 to its tf, rest to rest.
    offsets : array_like, shape (K,)
        Start time of each move on the common axis; move k ends where move k + 1 starts.

    Returns
    -------
    Trajectory
        The first sample of each move after the first is dropped (it repeats the position
        of the last one of the move before), so the sample at a waypoint is the end of the
        move that arrives there: the accelerations and torques jump at a waypoint (the
        next move starts from rest with accelerations of its own). The velocities (X_dot,
        beta_dot, L_dot) at the ends of every move are exactly 0.

    """
    names = Trajectory.__dataclass_fields__
    parts = {name: [] for name in names}
    rates = ('X_dot', 'beta_dot', 'L_dot')
    for k, (tr, offset) in enumerate(zip(trajectories, offsets)):
        first = 0 if k == 0 else 1
        for name in names:
            value = np.array(getattr(tr, name), dtype=float)
            if name == 't':
                value = value + offset
            elif name in rates:
                value[:, [0, -1]] = 0.0
            parts[name].append(value[..., first:])
    return Trajectory(**{name: np.concatenate(v, axis=-1) for name, v in parts.items()})


def plan_task(waypoints, times, *, mode='balanced', counterweights=None, robot=None,
              cycle=False, compare=True, executor=None, progress=None, task_budget=None,
              **solver_options):
    """
    Plan a task of rest-to-rest moves with one set of counterweights for all of them.

    Minimises J = sum_k integral_0^tf_k tau^T tau dt (eq. 32 per move) over the moves'
    motions and, in balanced mode, over the common masses 0 <= mc_i <= mc_max.

    Parameters
    ----------
    waypoints : array_like, shape (K + 1, 3)
        Rest positions, m; for a cycle (K, 3), the task returning to waypoints[0].
    times : array_like, shape (K,)
        Motion time of each move, s.
    mode : {'balanced', 'fixed'}
        'balanced': one set of masses optimal for the whole task; 'fixed': `counterweights`
        (default zeros).
    counterweights : array_like, shape (n,), optional
        kg, fixed mode only.
    robot : RobotParameters, optional
        Default: the paper's robot.
    cycle : bool
        Add the move from the last waypoint back to the first.
    compare : bool
        Fixed mode: also plan the task unbalanced and each move with its own optimal masses.
        (Balanced mode always does: they are its starting points.)
    executor : concurrent.futures.Executor, optional
        Runs the single-move solves (default: in this process, one after the other).
    progress : callable, optional
        ``progress(stage, solves_in_round, solves_in_total)`` after each round of solves.
    task_budget : float, optional
        Seconds the whole task may take (default: K x ``time_budget``, each move's budget
        once); a task that runs out of it fails with status ``time_budget``.
    **solver_options
        Fields of SolverOptions, for every move.

    Returns
    -------
    TaskResult
        A one-move task gives exactly `plan`'s result.

    Raises
    ------
    ValueError
        For a malformed task (naming ``waypoints[k]`` or ``times[k]``) or bad options.

    """
    robot = paper_robot() if robot is None else robot
    unknown = set(solver_options) - set(SolverOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown solver option(s): {", ".join(sorted(unknown))}')
    options = SolverOptions(**solver_options)
    moves = check_task(robot, waypoints, times, cycle)
    mc = _check_masses(robot, mode, counterweights, moves[0])
    budget = len(moves) * options.time_budget if task_budget is None else task_budget
    if not (isinstance(budget, (int, float)) and 0.0 < budget < math.inf):
        raise ValueError(f'task_budget must be a number of seconds > 0, got {budget!r}')
    solver = MoveSolver(robot, moves, options, executor, progress, budget=budget)
    return solve_task(solver, mode, mc, compare=compare, cycle=cycle)


def _check_masses(robot, mode, counterweights, move):
    """Check the masses of a task once, as `plan` checks them (`problem.check_request`)."""
    return check_request(robot, move.start, move.goal, move.final_time, mode,
                         counterweights)[2]


def solve_task(solver, mode, mc=None, *, compare=True, cycle=False):
    """
    Plan the moves of `solver` with one set of masses; see `plan_task`.

    Balanced mode: round 1 solves every move balanced (its own optimum); `minimise_total`
    starts from the minimum of their quadratic models (`model_minimum`). The unbalanced
    solves, needed only for the comparison, are queued behind the first Newton round so
    that they fill the executor's idle workers.

    Parameters
    ----------
    solver : MoveSolver
        The moves, the robot and the executor.
    mode : {'balanced', 'fixed'}
        As for `plan_task`.
    mc : ndarray, shape (n,), optional
        Fixed-mode masses.
    compare : bool
        Fixed mode: also the unbalanced and the per-move optimal plans.
    cycle : bool
        Only recorded in the result.

    Returns
    -------
    TaskResult

    """
    t0 = time.perf_counter()
    robot, moves = solver.robot, solver.moves
    K, n = len(moves), robot.n_cables
    zeros = np.zeros(n)
    waypoints = np.array([moves[0].start] + [m.goal for m in moves])
    times = np.array([m.final_time for m in moves])
    out = TaskResult(success=False, status='', message='', mode=mode, cycle=cycle,
                     waypoints=waypoints, times=times, robot=robot,
                     counterweights=None if mc is None else np.array(mc, dtype=float),
                     moves=[])
    optimal, unbalanced, converged, message = [], [], True, ''
    if mode == 'fixed':
        jobs = [(k, 'fixed', mc) for k in range(K)]
        if compare:
            jobs += [(k, 'balanced', None) for k in range(K)]
            if np.any(mc):
                jobs += [(k, 'fixed', zeros) for k in range(K)]
        results = solver.run(jobs, 'moves' if len(jobs) == K else 'moves and comparisons')
        final, optimal = results[:K], results[K:2 * K]
        unbalanced = results[2 * K:] or (final if compare else [])
        if optimal:
            optimal = repair(solver, None, optimal, None, 'per-move optima', 'balanced')[0]
        if unbalanced and unbalanced is not final:
            unbalanced = repair(solver, zeros, unbalanced, None, 'unbalanced')[0]
    else:
        optimal = solver.run([(k, 'balanced', None) for k in range(K)], 'per-move optima')
        optimal = repair(solver, None, optimal, None, 'per-move optima', 'balanced')[0]
        if K == 1:
            # one move: its own optimum is the task's (exactly plan()'s result)
            final, message = optimal, optimal[0].message
            out.counterweights = optimal[0].counterweights
            out.active_bounds = list(optimal[0].active_bounds)
            unbalanced = solver.run([(0, 'fixed', zeros)], 'unbalanced')
            unbalanced = repair(solver, zeros, unbalanced, None, 'unbalanced')[0]
        else:
            found, unbalanced = _balance(solver, optimal)
            final, message, converged = found.results, found.message, found.success
            out.counterweights, out.active_bounds = found.counterweights, found.active_bounds
            out.iterations, out.kkt_residual = found.iterations, found.kkt_residual
    out.moves, out.per_move_optimal, out.solves = final, optimal, solver.solves
    if mode == 'balanced' and K == 1:
        out.kkt_residual = 0.0
    if optimal and all(r.success for r in optimal):
        out.objective_per_move_optimal = float(sum(r.objective for r in optimal))
    if unbalanced and all(r.success for r in unbalanced):
        out.objective_unbalanced = float(sum(r.objective for r in unbalanced))
        for move, reference in zip(final, unbalanced):
            move.objective_unbalanced = reference.objective
    out.objective, out.dJ_dmc = totals(final)
    failed = [k for k, r in enumerate(final) if not r.success]
    if failed:
        k = failed[0]
        out.status = final[k].status
        out.message = (f'move {k + 1} of {K} ({_fmt(moves[k].start)} -> {_fmt(moves[k].goal)} '
                       f'm in {moves[k].final_time:g} s) failed ({final[k].status}): '
                       f'{final[k].message}')
    elif not converged and solver.expired:
        out.status = 'time_budget'
        out.message = (f'the time budget of the whole task ({solver.budget:.3g} s) ran out: '
                       f'{message}')
    elif not converged:
        out.status, out.message = 'not_converged', message
    else:
        out.success, out.status = True, 'success'
        out.message = message or f'{K} moves planned'
    out.solve_time_ms = (time.perf_counter() - t0) * 1e3
    return out


def _balance(solver, optimal):
    """Return (`minimise_total` from `model_minimum`, the unbalanced move results)."""
    n, K = solver.robot.n_cables, len(solver.moves)
    lower, upper = np.zeros(n), np.full(n, solver.robot.counterweight_max)
    # an approximate per-move optimum is a plan too: a start, and a frozen-path bound
    solved = [r for r in optimal if r.success or r.status == 'approximate']
    Hs = [path_hessian(r) for r in solved]
    start = model_minimum(solved, lower, upper, Hs) if solved else np.zeros(n)
    reference = list(zip(solved, Hs)) if len(solved) == K else None
    deferred = solver.defer([(k, 'fixed', np.zeros(n)) for k in range(K)])
    found = minimise_total(solver, start, reference=reference,
                           mc_max=solver.robot.counterweight_max)
    unbalanced = solver.gather(deferred, 'unbalanced')
    unbalanced = repair(solver, np.zeros(n), unbalanced, None, 'unbalanced')[0]
    return found, unbalanced


def _fmt(X):
    return '(' + ', '.join(f'{v:g}' for v in X) + ')'


def task_summary(result, samples=None):
    """
    Return the JSON object of a task (doc/tasks.md).

    Parameters
    ----------
    result : TaskResult
        The task.
    samples : int, optional
        Also give each move its trajectory with this many uniform samples.

    Returns
    -------
    dict
        ``objective`` (total), ``moves`` (per-move objects as for one move, each with its
        ``objective_per_move_optimal`` and ``counterweights_per_move_optimal``),
        ``objective_unbalanced``, ``objective_per_move_optimal`` (the lower bound),
        ``counterweights`` and the other totals.

    """
    from ..report import _clean, to_json_dict
    moves = []
    for k, move in enumerate(result.moves):
        item = to_json_dict(move, samples) if samples else summary(move)
        item['mode'] = result.mode
        own = result.per_move_optimal[k] if result.per_move_optimal else None
        item['objective_per_move_optimal'] = own.objective if own is not None and \
            own.success else None
        item['counterweights_per_move_optimal'] = own.counterweights if own is not None and \
            own.success else None
        moves.append(_clean(item))
    J, J0, Jopt = result.objective, result.objective_unbalanced, \
        result.objective_per_move_optimal
    reduction = 100.0 * (1.0 - J / J0) if J0 and math.isfinite(J) else None
    T_min = result.min_tension
    return _clean({
        'status': result.status, 'message': result.message, 'mode': result.mode,
        'cycle': result.cycle, 'waypoints': result.waypoints, 'times': result.times,
        'objective': J, 'objective_unbalanced': J0, 'objective_per_move_optimal': Jopt,
        'reduction_percent': reduction,
        'counterweights': result.counterweights if result.success else None,
        'dJ_dmc': result.dJ_dmc, 'active_bounds': list(result.active_bounds),
        'kkt_residual': result.kkt_residual,
        'min_tension': float(np.min(T_min)) if T_min is not None else None,
        'min_tension_per_cable': T_min, 'tension_feasible': result.tension_feasible,
        'iterations': result.iterations, 'solves': result.solves,
        'solve_time_ms': result.solve_time_ms, 'moves': moves})
