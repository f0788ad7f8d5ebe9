"""
The fastest feasible motion time: `fastest_time`, and the search behind an 'infeasible'.

A coarse minimum-time direct solve (`direct.fastest_coarse_time`) estimates it;
`bisect_fastest` brackets and bisects it with the planner itself (a tf counts as feasible
when the pipeline finds a plan within every limit).
"""

import math

import numpy as np

from .pipeline import plan, solve_extremal
from .problem import Budget, build_problem, check_request, HEURISTICS, make_options
from .stages import prepare_coarse
from ..direct.direct import fastest_coarse_time
from ..model.robot import paper_robot


def bisect_fastest(feasible, estimate, tol, max_final_time=math.inf, *,
                   step=HEURISTICS.fastest_step, min_bracket=HEURISTICS.min_bracket):
    """
    Bracket the smallest feasible motion time around an estimate, then bisect it.

    Steps of `step` s, doubled each time, go down from the estimate while it is feasible
    (to `min_bracket`) or up while it is not (to `max_final_time`); bisection then narrows
    the bracket to `tol`.

    Parameters
    ----------
    feasible : callable
        feasible(tf) -> True, False, or None when it cannot tell any more (out of time:
        the search stops with what it has).
    estimate : float
        First tf tried, s.
    tol : float
        Width of the final bracket, s.
    max_final_time : float
        Largest tf tried, s.
    step, min_bracket : float
        First step and shortest tf tried, s (`Heuristics.fastest_step`, `min_bracket`).

    Returns
    -------
    hi : float or None
        The smallest tf found feasible; None if none was.
    lo : float or None
        The largest tf below `hi` found infeasible (0.0 when the steps reached
        `min_bracket`); None if unknown.

    """
    hi = lo = None
    tf = estimate
    verdict = feasible(tf)
    if verdict is None:
        return None, None
    if verdict:
        hi = tf
        while lo is None:
            tf = hi - step
            if tf <= min_bracket:
                lo = 0.0
                break
            verdict = feasible(tf)
            if verdict is None:
                return hi, None
            if verdict:
                hi = tf
            else:
                lo = tf
            step *= 2.0
    else:
        lo = tf
        while hi is None:
            tf = lo + step
            if tf > max_final_time:
                return None, lo
            verdict = feasible(tf)
            if verdict is None:
                return None, lo
            if verdict:
                hi = tf
            else:
                lo = tf
            step *= 2.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        verdict = feasible(mid)
        if verdict is None:
            break
        if verdict:
            hi = mid
        else:
            lo = mid
    return float(hi), float(lo)


def search_fastest(problem, budget, result, solve=None):
    """
    Give an infeasible `result` its fastest feasible motion time, while `budget` lasts.

    The coarse minimum-time estimate, then `bisect_fastest` with the pipeline (`solve`,
    default `solve_extremal`), each trial with ``heuristics.trial_share`` of what is left,
    to ``heuristics.fastest_tol``. The message says how far that got. A move from a moving
    start gets none: what it cannot follow is its start velocity, whatever its time.
    """
    solve = solve_extremal if solve is None else solve
    robot, h = problem.robot, problem.heuristics
    if not problem.ends.at_rest:
        return result
    budget.extend(prepare_coarse(robot, h.coarse_intervals, minimum_time=True))
    estimate = fastest_coarse_time(robot, problem.start, problem.goal, mc_fixed=problem.mc,
                                   time_limit=budget.left())
    if estimate.status != 'success':
        return result
    estimate = float(estimate.final_time)

    def feasible(tf):
        """True/False (no plan within its share); None once the budget is spent."""
        if budget.spent():
            return None
        trial = solve(problem.at_time(tf), budget.share(h.trial_share), fastest=False)
        return trial.success

    hi, lo = bisect_fastest(feasible, estimate, h.fastest_tol, step=h.fastest_step,
                            min_bracket=h.min_bracket)
    tol_ms = h.fastest_tol * 1e3
    if hi is None:
        result.fastest_feasible_time = estimate
        result.message += ('; the fastest feasible motion time is about '
                           f'{estimate:.3f} s (a coarse estimate: no plan at it '
                           'within the time budget)')
    elif lo is not None and hi - lo <= h.fastest_tol * (1.0 + 1e-9):
        result.fastest_feasible_time = hi
        result.message += (f'; the fastest feasible motion time found is {hi:.3f} s (to '
                           f'{tol_ms:g} ms)')
    else:
        result.fastest_feasible_time = hi
        result.message += (f'; the fastest feasible motion time found is {hi:.3f} s (a plan '
                           f'exists; not refined to {tol_ms:g} ms within the time budget)')
    return result


def fastest_time(start, goal, *, mode='balanced', counterweights=None, robot=None, tol=1e-3,
                 max_final_time=60.0, **solver_options):
    """
    Return the smallest motion time tf for which a plan within all limits exists.

    The cycle-time question of a pick-and-place cell, and what to ask after a request
    came back 'infeasible'. A coarse minimum-time direct solve (`direct.fastest_coarse_time`)
    estimates it; `bisect_fastest` brackets and bisects it with the planner itself
    (feasible: `solve_extremal` finds a plan in the given mode with every limit kept, each
    trial with its own time budget) to `tol`.

    Parameters
    ----------
    start, goal : array_like, shape (3,)
        End-effector positions, m.
    mode : {'balanced', 'fixed'}
        As in `plan`.
    counterweights : array_like, shape (n,), optional
        As in `plan` (fixed mode).
    robot : RobotParameters, optional
        Default: the paper's robot with the default limits.
    tol : float
        Width of the final bracket, s (default 1 ms).
    max_final_time : float
        Largest tf tried, s.
    **solver_options
        Fields of `SolverOptions` for every plan of the bisection.

    Returns
    -------
    float or None
        Seconds (the feasible end of the final bracket); None if no tf up to
        `max_final_time` is feasible. With no finite limit, every tf > 0 is feasible and
        the answer is 0.0.

    Raises
    ------
    ValueError
        For a malformed request, as `plan`.

    """
    robot = paper_robot() if robot is None else robot
    options = make_options(solver_options)
    ends, _, mc = check_request(robot, start, goal, 1.0, mode, counterweights)
    if not float(tol) > 0.0:
        raise ValueError(f'tol must be > 0 s, got {tol}')
    if not robot.has_limits or np.allclose(ends.start, ends.goal, rtol=0.0, atol=0.0):
        return 0.0 if not robot.has_limits else _hold_time(robot, start, goal, mode,
                                                           counterweights, solver_options)
    problem = build_problem(robot, ends, 1.0, mode, mc, options)

    def feasible(tf):
        return solve_extremal(problem.at_time(tf), Budget.of(options.time_budget),
                              fastest=False).success

    coarse = fastest_coarse_time(robot, ends.start, ends.goal, mc_fixed=mc)
    estimate = (float(coarse.final_time) if coarse.status == 'success'
                and np.isfinite(coarse.final_time) else 1.0)
    hi, _ = bisect_fastest(feasible, estimate, float(tol), max_final_time)
    return hi


def _hold_time(robot, start, goal, mode, counterweights, solver_options):
    """Return 0 if the point can be held at rest within the limits (any tf works), else None."""
    result = plan(start, goal, 1.0, mode=mode, counterweights=counterweights, robot=robot,
                  compare=False, **solver_options)
    return 0.0 if result.success else None
