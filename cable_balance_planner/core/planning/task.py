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
used only through `planner.plan`, so every move keeps whatever the single-move solver
keeps (tension, torque and floor limits).

Comparisons (as `plan` gives for one move): the unbalanced total (all mc = 0) and the sum
of the per-move optima (each move with its own balanced masses), the lower bound of any
common set of masses.
"""

from concurrent.futures import Executor, Future
from dataclasses import dataclass, field, replace
import math
import time

import numpy as np
from scipy.optimize import lsq_linear

from .pipeline import plan
from .problem import check_request
from ..indirect.bvp import SolverOptions
from ..indirect.pmp import CanonicalSystem
from ..model.robot import paper_robot
from ..report import summary
from ..result import QUADRATURE_POINTS, Trajectory

# Bounded Newton method of `minimise_total`:
# the method has converged when the next bounded Newton step is shorter than this, kg
# (the steps shrink superlinearly: the error of the masses is about that step, well below
# the 1e-3 kg that matters for a design),
MASS_TOL = 3e-4
# largest number of Newton steps and of step halvings per step,
NEWTON_ITERATIONS = 30
BACKTRACKS = 6
# sufficient decrease of the Armijo test, and the relative objective change that is taken
# as solver noise (the single-move objectives are accurate to ~1e-7 relative),
ARMIJO = 1e-4
NOISE = 1e-8
# smallest eigenvalue of the Hessian model, relative to its largest.
EIGEN_FLOOR = 1e-8
# A single-move solve whose J exceeds the frozen-path bound (`frozen_path_bound`) by more
# than this (relative) has found a worse extremal; it is solved again from these initial
# meshes (SolverOptions.initial_nodes) and the best solution is kept.
BOUND_RTOL = 1e-3
ALTERNATIVE_MESHES = (61, 101, 15)
# A solve that ran out of its time budget is repeated once with this many times the budget
# (a loaded machine); an infeasible request (the limits cannot be kept) is not repeated.
BUDGET_FACTOR = 4.0
FINAL_STATUSES = ('infeasible',)


class SerialExecutor(Executor):
    """A `concurrent.futures.Executor` that runs every call at once, in this process."""

    def submit(self, fn, /, *args, **kwargs):
        """Run ``fn(*args, **kwargs)`` now; return a completed Future."""
        future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:  # delivered by future.result(), as a pool does
            future.set_exception(error)
        return future


@dataclass(frozen=True)
class Move:
    """One rest-to-rest move of a task: start, goal (shape (3,)) and motion time tf."""

    start: tuple
    goal: tuple
    final_time: float


def solve_move(robot, move, mode, counterweights, options):
    """
    Plan one move through `planner.plan`; the work item of the executors.

    Its arguments and its result are plain picklable data (robot parameters, tuples, a
    dict of solver options; a PlanResult without its compiled system, see `attach`), so
    any executor can run it in another process or on another machine.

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
        Detached: ``attach`` it before evaluating its trajectory.

    """
    result = plan(move.start, move.goal, move.final_time, mode=mode,
                  counterweights=counterweights, robot=robot, compare=False, **options)
    return replace(result, _system=None)


def attach(result):
    """Give a PlanResult that crossed a process boundary its compiled system back."""
    if result._system is None:
        result._system = CanonicalSystem(result.robot)
    return result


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

    """

    def __init__(self, robot, moves, options, executor=None, progress=None):
        """Keep the problem; see the class docstring."""
        self.robot, self.moves = robot, list(moves)
        self.options = dict(options.__dict__)
        self.executor = SerialExecutor() if executor is None else executor
        self.progress = progress
        self.solves = 0
        self.rounds = 0
        self._deferred = []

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
            futures.append(self.executor.submit(
                solve_move, self.robot, self.moves[k], mode,
                None if mc is None else tuple(float(m) for m in mc),
                {**self.options, **(changes[0] if changes else {})}))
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
        results = [attach(f.result()) for f in futures]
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


def totals(results):
    """Return the total J and its gradient -sum mu_k(tf_k) of move results (inf, NaN: failed)."""
    if not all(r.success for r in results):
        return math.inf, np.full(results[0].robot.n_cables, np.nan)
    return (float(sum(r.objective for r in results)),
            np.sum([r.dJ_dmc for r in results], axis=0))


def _bounded_newton_step(g, H, mc, lower, upper):
    """Return argmin_d g.d + d.H.d / 2 with lower <= mc + d <= upper (H positive definite)."""
    R = np.linalg.cholesky(H).T           # H = R^T R
    b = -np.linalg.solve(R.T, g)          # g.d + d.H.d / 2 = |R d - b|^2 / 2 + const
    lo, hi = lower - mc, upper - mc
    if np.all(lo < 0.0) and np.all(hi > 0.0):
        d = np.linalg.solve(R, b)
        if np.all(d >= lo) and np.all(d <= hi):
            return d
    return lsq_linear(R, b, bounds=(np.minimum(lo, 0.0), np.maximum(hi, 0.0)),
                      method='bvls', tol=1e-14).x


def _positive_definite(H):
    """Symmetrise H and lift its eigenvalues to at least EIGEN_FLOOR times the largest."""
    H = 0.5 * (H + H.T)
    w, V = np.linalg.eigh(H)
    top = max(float(np.max(np.abs(w))), 1e-12)
    w = np.maximum(w, EIGEN_FLOOR * top)
    return (V * w) @ V.T


@dataclass
class Optimum:
    """Outcome of `minimise_total`."""

    success: bool
    message: str
    counterweights: np.ndarray
    objective: float
    gradient: np.ndarray
    results: list
    iterations: int
    kkt_residual: float
    active_bounds: list = field(default_factory=list)


def projected_gradient(g, mc, lower, upper):
    """Return the gradient with the components that push against an active bound zeroed."""
    pg = np.array(g, dtype=float)
    pg[(mc <= lower) & (pg > 0.0)] = 0.0
    pg[(mc >= upper) & (pg < 0.0)] = 0.0
    return pg


def path_hessian(result):
    """
    Return the Hessian of J in mc along the planned motion held fixed, shape (n, n).

    The torques of a given motion are affine in mc (inverse dynamics, eq. 18), so along it
    the effort is quadratic in mc with Hessian 2 integral (dtau/dmc)^T (dtau/dmc) dt
    (Gauss-Legendre points of the solution's mesh). Re-optimising the motion for other
    masses can only lower J, so this bounds the Hessian of J(mc) from above (typically
    within 5-30 %): the model of the bounded Newton method of `minimise_total`.
    """
    from ..model.robot_model import RobotModel
    xg, wg = np.polynomial.legendre.leggauss(QUADRATURE_POINTS)
    h = np.diff(result.mesh)
    t = (result.mesh[:-1, None] + 0.5 * h[:, None] * (xg + 1.0)).ravel()
    w = (0.5 * h[:, None] * wg).ravel()
    tr = result.evaluate(t)
    A = RobotModel(result.robot).inverse_dynamics_mc(tr.X, tr.X_dot, tr.X_ddot,
                                                     result.counterweights)
    return 2.0 * np.einsum('m,ijm,ikm->jk', w, A, A)


def frozen_path_bound(result, H_path, mc):
    """
    Upper bound of a move's J at masses mc from a solution at other masses.

    The motion of `result` is admissible for any masses, and along it the effort is the
    quadratic J + dJ/dmc . s + s^T H_path s / 2 (s = mc - result.counterweights, exact:
    the inverse-dynamics torques are affine in mc, and dJ/dmc = -mu(tf) is also the
    derivative along the frozen motion). The optimum at mc can only be lower.
    """
    s = np.asarray(mc, dtype=float) - result.counterweights
    return result.objective + float(result.dJ_dmc @ s) + 0.5 * float(s @ H_path @ s)


def repair(solver, mc, results, reference, stage='', mode='fixed'):
    """
    Solve again the moves whose solve at mc failed or ended above the frozen-path bound.

    A fixed-mode solve can converge to another extremal of the BVP, with a higher J than
    the motion of nearby masses gives (seen for long moves at masses far from their own
    optimum). Such moves are solved again from the `ALTERNATIVE_MESHES`, all in one round,
    and the best successful solution is kept; a solve that ran out of its time budget is
    repeated with `BUDGET_FACTOR` times the budget; an infeasible one is final.

    Parameters
    ----------
    solver : MoveSolver
        The moves and the executor.
    mc : ndarray, shape (n,)
        The masses of `results`.
    results : list of PlanResult
        One per move, at mc.
    reference : list of (PlanResult, ndarray) or None
        Per move, a solution at other masses and its `path_hessian`: the bound.
    stage : str
        Name of the round for the progress report.
    mode : {'fixed', 'balanced'}
        The mode of `results` (balanced: mc is ignored, only failures are solved again).

    Returns
    -------
    results : list of PlanResult
    repaired : int
        How many moves were solved again.

    """
    bounds = [math.inf] * len(results) if reference is None else [
        frozen_path_bound(r, H, mc) for r, H in reference]
    bad = [k for k, (r, bound) in enumerate(zip(results, bounds))
           if (not r.success and r.status not in FINAL_STATUSES)
           or (r.success and r.objective > bound + BOUND_RTOL * abs(bound))]
    if not bad:
        return results, 0
    budget = solver.options['time_budget']
    jobs, owners = [], []
    for k in bad:
        retries = ([{'time_budget': BUDGET_FACTOR * budget}] if results[k].status ==
                   'time_budget' else [{'initial_nodes': m} for m in ALTERNATIVE_MESHES])
        jobs += [(k, mode, mc if mode == 'fixed' else None, changes) for changes in retries]
        owners += [k] * len(retries)
    again = solver.run(jobs, f'{stage}: {len(bad)} moves again')
    results = list(results)
    for k in bad:
        solved = [r for r in [results[k]] + [r for r, o in zip(again, owners) if o == k]
                  if r.success]
        if solved:
            results[k] = min(solved, key=lambda r: r.objective)
    return results, len(bad)


def _evaluate(solver, mc, reference, stage):
    """Return (J, g, results, repaired) at mc: one round, plus repairs if needed."""
    results = solver.at_masses([mc], stage)[0][2]
    results, repaired = repair(solver, mc, results, reference, stage)
    return (*totals(results), results, repaired)


def model_minimum(results, lower, upper, Hs=None):
    """
    Minimise the sum of the moves' quadratic models around their own optima.

    J_k(mc) ~ J_k* + g_k* . (mc - mc_k*) + (mc - mc_k*)^T H_k (mc - mc_k*) / 2 with H_k
    from `path_hessian` and g_k* the sensitivity at the optimum (zero for free masses):
    the masses that would be optimal if each move's J were quadratic.

    Parameters
    ----------
    results : list of PlanResult
        Successful per-move balanced plans.
    lower, upper : ndarray, shape (n,)
        Bounds of the masses, kg.
    Hs : list of ndarray, optional
        The `path_hessian` of each result (computed if not given).

    Returns
    -------
    ndarray, shape (n,)

    """
    Hs = [path_hessian(r) for r in results] if Hs is None else Hs
    H = _positive_definite(np.sum(Hs, axis=0))
    g0 = np.sum([r.dJ_dmc - Hk @ r.counterweights for r, Hk in zip(results, Hs)], axis=0)
    x = np.clip(np.zeros_like(g0), lower, upper)
    return np.clip(x + _bounded_newton_step(g0 + H @ x, H, x, lower, upper), lower, upper)


def minimise_total(solver, start, known=(), *, reference=None, mc_max=math.inf,
                   mass_tol=MASS_TOL):
    """
    Minimise the total objective J(mc) = sum_k J_k(mc) over 0 <= mc <= mc_max.

    A bounded Newton method with exact gradients (-sum mu_k(tf_k)) and the Hessian model
    sum_k `path_hessian`, refreshed at every accepted point (it bounds the true Hessian
    from above, so the steps rarely overshoot). Each step solves the bound-constrained
    quadratic model exactly (bounded least squares on the Cholesky factor) and is halved
    until J decreases (Armijo). The method stops when the next bounded step is shorter
    than `mass_tol`: the projected gradient then vanishes to the model's precision, which
    is the KKT condition (a mass at a bound has a gradient pointing out of the box).

    Parameters
    ----------
    solver : MoveSolver
        Evaluates all moves for given masses.
    start : ndarray, shape (n,)
        Starting point (clipped to the bounds).
    known : sequence of (mc, J, g, results)
        Points evaluated already; the best of them and `start` starts the iteration.
    reference : list of (PlanResult, ndarray), optional
        Per move, a solution and its `path_hessian` (for example its own optimum): the
        frozen-path bound that the solves at the starting point must keep (`repair`).
        The iterates are checked against the bound from the last accepted point.
    mc_max : float
        Upper bound of every mass, kg.
    mass_tol : float
        Step length that ends the iteration, kg.

    Returns
    -------
    Optimum

    """
    n = solver.robot.n_cables
    lower, upper = np.zeros(n), np.full(n, mc_max)
    start = np.clip(np.asarray(start, dtype=float), lower, upper)
    J, g, results, repaired = _evaluate(solver, start, reference, 'starting point')
    candidates = [(start, J, g, results)] + [(np.asarray(c[0], dtype=float), *c[1:])
                                             for c in known]
    mc, J, g, results = min(candidates, key=lambda c: c[1])
    if not math.isfinite(J):
        return Optimum(False, f'the starting point could not be solved: '
                       f'{_first_failure(results)}', mc, J, g, results, 0, math.nan)
    message = ''
    Hs = [path_hessian(r) for r in results]
    H = _positive_definite(np.sum(Hs, axis=0))
    for iteration in range(1, NEWTON_ITERATIONS + 1):
        d = _bounded_newton_step(g, H, mc, lower, upper)
        if np.max(np.abs(d)) < mass_tol:
            message = (f'converged after {iteration - 1} Newton steps: the next step is '
                       f'{np.max(np.abs(d)):.1e} kg')
            if repaired:
                message += (f'; {repaired} single-move solves were repeated from other '
                            'initial meshes (another extremal above the frozen-path bound)')
            break
        accepted = False
        for _ in range(BACKTRACKS + 1):
            trial = np.clip(mc + d, lower, upper)
            J_new, g_new, res_new, count = _evaluate(solver, trial, list(zip(results, Hs)),
                                                     f'Newton step {iteration}')
            repaired += count
            pg, pg_new = (np.linalg.norm(projected_gradient(v, x, lower, upper))
                          for v, x in ((g, mc), (g_new, trial)))
            if math.isfinite(J_new) and (J_new <= J + ARMIJO * float(g @ (trial - mc)) or (
                    J_new <= J + NOISE * abs(J) and pg_new < pg)):
                accepted = True
                break
            d = 0.5 * d
            if np.max(np.abs(d)) < mass_tol:
                break
        if not accepted:
            pg = projected_gradient(g, mc, lower, upper)
            return Optimum(False, f'no convergence: after {iteration - 1} Newton steps no '
                           f'step decreases J (next step {np.max(np.abs(2.0 * d)):.2g} kg); '
                           f'{_jump(results, res_new, trial - mc)}', mc, J, g, results,
                           iteration - 1, float(np.max(np.abs(pg))))
        s_, y_ = trial - mc, g_new - g
        if s_ @ y_ > 1e-12 * np.linalg.norm(s_) * np.linalg.norm(y_):
            Hs = H @ s_      # BFGS: the secant corrects the upper-bound model
            H = _positive_definite(H + np.outer(y_, y_) / (y_ @ s_)
                                   - np.outer(Hs, Hs) / (s_ @ Hs))
        mc, J, g, results = trial, J_new, g_new, res_new
        Hs = [path_hessian(r) for r in results]
    else:
        pg = projected_gradient(g, mc, lower, upper)
        return Optimum(False, f'no convergence in {NEWTON_ITERATIONS} Newton steps',
                       mc, J, g, results, NEWTON_ITERATIONS, float(np.max(np.abs(pg))))
    pg = projected_gradient(g, mc, lower, upper)
    active = [int(i) for i in np.flatnonzero((mc <= lower) | (mc >= upper))]
    return Optimum(True, message, mc, J, g, results, iteration - 1,
                   float(np.max(np.abs(pg))), active)


def _jump(results, trial_results, step):
    """Name the move whose J rose most above its linear prediction along `step`."""
    excess = [(r_new.objective - r.objective - float(r.dJ_dmc @ step)) / max(r.objective, 1e-12)
              if r_new.success else math.inf for r, r_new in zip(results, trial_results)]
    k = int(np.argmax(excess))
    r = trial_results[k]
    if not r.success:
        return f'move {k + 1} failed there ({r.status}): {r.message}'
    return (f'move {k + 1} jumps to another solution there (J {results[k].objective:.6g} -> '
            f'{r.objective:.6g}, {results[k].nodes} -> {r.nodes} nodes)')


def _first_failure(results):
    for k, r in enumerate(results):
        if not r.success:
            return f'move {k + 1} ({r.status}): {r.message}'
    return 'unknown failure'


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
    return [Move(tuple(points[k]), tuple(points[k + 1]), float(times[k])) for k in range(K)]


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
              cycle=False, compare=True, executor=None, progress=None, **solver_options):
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
    solver = MoveSolver(robot, moves, options, executor, progress)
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
    solved = [r for r in optimal if r.success]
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
