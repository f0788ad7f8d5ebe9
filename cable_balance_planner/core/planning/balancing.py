"""
The common counterweights of a task: min J(mc) = sum_k J_k(mc) over 0 <= mc <= mc_max.

A bounded Newton method over fixed-mode solves of all moves (`minimise_total`): exact
gradients dJ/dmc = -sum_k mu_k(tf_k) (eq. 36 per move), the Hessian model sum_k
`path_hessian` (the effort along each planned motion held fixed), and the frozen-path
bound (`frozen_path_bound`) that detects a solve which found a worse extremal (`repair`).
"""

from dataclasses import dataclass, field
import math

import numpy as np
from scipy.optimize import lsq_linear

from .moves import totals
from ..result import QUADRATURE_POINTS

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
    and the best successful solution is kept; a solve that ran out of its time budget, or
    a balanced one that ended `approximate` (its masses not proven the best within the
    budget), is repeated with `BUDGET_FACTOR` times the budget; an infeasible one is
    final.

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
        retries = ([{'time_budget': BUDGET_FACTOR * budget}] if results[k].status in
                   ('time_budget', 'approximate')
                   else [{'initial_nodes': m} for m in ALTERNATIVE_MESHES])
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
                   mass_tol=MASS_TOL, evaluated=None):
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
    evaluated : (float, ndarray, list of PlanResult), optional
        J, gradient and move results at `start`, already solved (not solved again).

    Returns
    -------
    Optimum

    """
    n = solver.robot.n_cables
    lower, upper = np.zeros(n), np.full(n, mc_max)
    start = np.clip(np.asarray(start, dtype=float), lower, upper)
    if evaluated is None:
        J, g, results, repaired = _evaluate(solver, start, reference, 'starting point')
    else:
        (J, g, results), repaired = evaluated, 0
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
