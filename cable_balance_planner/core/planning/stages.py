"""
The stages of the planning pipeline, each ``stage(problem, budget, progress) -> Attempt``.

A stage tries one way to an extremal within the limits and says how it ended; what it
found that later stages build on (the unconstrained optimum, the coarse direct solution,
the fixed-mode solution at its masses) goes into the `Progress` of the run. The order in
which they run is listed in one place, `pipeline.extremal_stages`:

1. `unconstrained`: the paper's problem from the minimum-jerk guess and its continuations
   (`continuation.solve_balancing`); the answer if it keeps every limit.
2. `limits_from_optimum`: the limits in the control law (barrier continuation, then the
   exact law), from that optimum, when its violation is small.
3. `coarse_direct`: the coarse direct solve with the limits (`direct.solve_coarse`):
   proves the request infeasible, or gives the indirect method its guess.
4. `fixed_at_coarse_masses` (balanced): the fixed-mode optimum at the coarse masses; the
   answer if its J is within the objective floor.
5. `release_masses` (balanced): the masses released from that solution.
6. `from_coarse`: the request's own mode from the coarse solution.
7. `descend_masses` (balanced, from rest): the masses descended by fixed-mode solves
   from the fixed-mode plan at the coarse masses.
"""

from dataclasses import dataclass, field, replace
import time
from types import SimpleNamespace

import numpy as np

from .outcome import at_floor, dense_check, objective_floor, result_of, with_check
from ..direct.direct import mass_starts, solve_coarse, solve_coarse_multistart
from ..direct.transcription import prepare
from ..indirect.bvp import active_set, mass_kkt
from ..indirect.continuation import (BARRIER_LADDER, COARSE_BARRIER_LADDER, solve_balancing,
                                     solve_with_limits)
from ..indirect.guess import coarse_guess
from ..indirect.margins import limit_kinds
from ..limit_check import violation_message
from ..result import PlanResult


@dataclass
class Attempt:
    """
    How one stage ended.

    Attributes
    ----------
    result : PlanResult or None
        The answer, when ``final``; else what the stage found, if anything.
    trail : str or None
        The stage's entry in a failure's 'tried:' list (None: nothing to add).
    final : bool
        The pipeline stops here with ``result`` as its answer.

    """

    result: object = None
    trail: object = None
    final: bool = False


@dataclass
class Progress:
    """
    What the stages of one run found, for the stages after them.

    Attributes
    ----------
    fastest : bool
        An infeasible request also gets its fastest feasible time.
    solve : callable
        solve(problem, budget, fastest) -> PlanResult, the pipeline itself (for the
        fastest-time search of an infeasible request).
    tried : list of str
        The stages tried and how each ended.
    unconstrained, bvp : PlanResult, BVPSolution
        The fast path's result and its solution (the barrier's guess).
    violation : dict or None
        The worst violation of the unconstrained optimum (None: it kept the limits, or it
        did not converge).
    constrained : PlanResult or None
        The barrier's result from that optimum.
    coarse, guess : CoarseSolution, SimpleNamespace
        The coarse direct solution and the BVP guess made from it.
    fixed : PlanResult or None
        The fixed-mode optimum at the coarse masses.
    verified : PlanResult or None
        The best plan found that keeps every limit and is optimal for its masses: the
        anytime answer of balanced mode when no stage gives a proven one.
    stop : bool
        The globalisation cannot go on (no coarse solution).

    """

    fastest: bool = True
    solve: object = None
    tried: list = field(default_factory=list)
    unconstrained: object = None
    bvp: object = None
    violation: object = None
    constrained: object = None
    coarse: object = None
    guess: object = None
    fixed: object = None
    verified: object = None
    stop: bool = False


def unconstrained(problem, budget, progress):
    """Stage 1: the unconstrained optimum from the minimum-jerk guess, with a budget share."""
    robot, h = problem.robot, problem.heuristics
    share = budget.share(h.hard_fast_path_share if problem.poor_guess else h.fast_path_share)
    bvp = solve_balancing(problem.system, problem.model, problem.ends, problem.final_time,
                          problem.options, mc_fixed=problem.mc, mc_max=robot.counterweight_max,
                          deadline=share.deadline)
    result = result_of(bvp, problem)
    progress.unconstrained, progress.bvp = result, bvp
    if not result.success:
        return Attempt(result, f'unconstrained indirect solve ({result.status})')
    check = dense_check(result)
    if check.feasible:
        return Attempt(with_check(result, check), final=True)
    progress.violation = check.worst
    return Attempt(result, 'unconstrained indirect solve (converged, breaks a limit)')


def limits_from_optimum(problem, budget, progress):
    """Stage 2: the limits in the control, from the unconstrained optimum (small violation)."""
    h = problem.heuristics
    if progress.violation is None or -progress.violation['relative'] > h.small_violation:
        return Attempt()
    # a share of what is left, so that the globalisation keeps its time
    constrained = solve_constrained(problem, budget.share(h.barrier_share),
                                    progress.unconstrained.objective, guess=progress.bvp)
    progress.constrained = constrained
    if constrained.success:
        return Attempt(constrained, final=True)
    return Attempt(constrained, f'limits from the unconstrained optimum ({constrained.status})')


def coarse_direct(problem, budget, progress):
    """Stage 3: the coarse direct solve with the limits (unless one is given)."""
    if progress.coarse is None:
        if budget.left() <= 0.0:
            progress.stop = True
            return Attempt(trail='coarse direct solve (no time left)')
        progress.coarse = coarse_solve(problem, budget)
        trail = f'coarse direct solve ({progress.coarse.status})'
    else:
        trail = None
    coarse = progress.coarse
    if coarse.status == 'infeasible':
        return Attempt(infeasible(problem, budget, progress), trail, final=True)
    if not coarse.success:
        progress.stop = True
        return Attempt(trail=trail)
    progress.guess = coarse_guess(coarse, problem.robot, balanced=problem.balanced)
    return Attempt(trail=trail)


def fixed_at_coarse_masses(problem, budget, progress):
    """
    Stage 4 (balanced): the fixed-mode problem at the coarse masses.

    If its J is within the objective floor, it is the answer. Otherwise, with three
    cables, the masses are released from its solution (on slow motions the balanced BVP
    started from the coarse solution itself wanders off in the masses and exhausts the
    mesh); with more cables the masses that balance the weight form a family along which
    J(mc) is flat and the released masses drift: there only a block of them is released.
    """
    if progress.stop or not problem.balanced:
        return Attempt()
    guess = progress.guess
    fixed_guess = SimpleNamespace(sol=guess.sol, mc=guess.mc,
                                  free=np.zeros(guess.mc.size, bool))
    fixed = from_coarse_guess(problem.fixed(guess.mc), budget, progress.coarse, fixed_guess)
    progress.fixed = fixed
    if fixed is not None and fixed.limits_feasible:
        progress.verified = fixed
    trail = ('fixed mode at the coarse masses '
             + (f'(J = {fixed.objective:.4g})' if fixed is not None else f'({budget.outcome()})'))
    if fixed is not None:
        floor = objective_floor(problem)
        if fixed.objective <= floor:
            return Attempt(at_floor(fixed, floor, problem.heuristics.objective_floor), trail,
                           final=True)
    return Attempt(fixed, trail)


def release_masses(problem, budget, progress):
    """Stage 5 (balanced): release the masses from the fixed-mode solution at the coarse ones."""
    if progress.stop or not problem.balanced or progress.fixed is None:
        return Attempt()
    h = problem.heuristics
    share = budget.share(h.rebalance_share)
    if problem.robot.n_cables == 3:
        balanced = rebalance(progress.fixed, problem, share)
        trail = f'masses released from it ({budget.outcome()})'
    else:
        balanced, how = release_block(progress.fixed, problem, share)
        trail = f'{h.block_size} masses released from it ({how})'
    if balanced is not None:
        balanced.coarse_solution = progress.coarse
        return Attempt(balanced, final=True)
    return Attempt(trail=trail)


def from_coarse(problem, budget, progress):
    """Stage 6: the request's own mode from the coarse solution."""
    if progress.stop:
        return Attempt()
    result = from_coarse_guess(problem, budget, progress.coarse, progress.guess)
    if result is None:
        return Attempt(trail=f'{problem.mode} mode from the coarse solution '
                             f'({budget.outcome()})')
    return Attempt(result, final=True)


def descend_masses(problem, budget, progress):
    """
    Stage 7 (balanced, from rest): descend J(mc) by fixed-mode solves from the coarse masses.

    Where the balanced BVP cannot be solved from the coarse solution (slow moves: the
    released masses diverge, in 3 of 40 slow paper tasks even with a 30 s budget), the
    bounded Newton method of the task planner (`balancing.minimise_total`, exact gradients
    dJ/dmc = -mu(tf) of fixed-mode solves) finds the KKT point in the masses from the
    fixed-mode plan at the coarse masses. Its answer is that fixed-mode plan at the
    optimal masses; an unfinished descent leaves its best point as the anytime answer.
    """
    from .descent import descend
    fixed = progress.fixed
    if (progress.stop or not problem.balanced or fixed is None or not fixed.success
            or np.any(problem.ends.start_velocity) or budget.left() <= 0.0):
        return Attempt()
    found = descend(problem, budget, fixed)
    best = found.results[0] if found.results else None
    trail = f'descent in the masses ({"success" if found.success else budget.outcome()})'
    if best is None or not best.success or not best.limits_feasible:
        return Attempt(trail=trail)
    if found.success:
        best.mode, best.active_bounds = 'balanced', list(found.active_bounds)
        best.coarse_solution = progress.coarse
        return Attempt(best, final=True)
    if progress.verified is None or best.objective < progress.verified.objective:
        progress.verified = best
    return Attempt(trail=trail)


GLOBALISATION = (coarse_direct, fixed_at_coarse_masses, release_masses, from_coarse,
                 descend_masses)


def run_stages(stages, problem, budget, progress):
    """Run `stages` in order; return the first final Attempt's result, else None."""
    for stage in stages:
        attempt = stage(problem, budget, progress)
        if attempt.trail:
            progress.tried.append(attempt.trail)
        if attempt.final:
            return attempt.result
    return None


def globalise(problem, budget, coarse=None, fastest=True, tried=None, solve=None,
              progress=None):
    """
    Solve from a coarse direct solution (`coarse`, or solved here), or prove infeasibility.

    `progress`: a `Progress` to run in, instead of a new one from the other arguments;
    where no stage gives the answer its ``verified`` is the best plan the stages verified
    (balanced mode: optimal for its masses, which are not proven the best).

    Returns
    -------
    PlanResult or None
        None when the coarse solve failed too (or no time is left).

    """
    if progress is None:
        progress = Progress(fastest=fastest, solve=solve, coarse=coarse,
                            tried=tried if tried is not None else [])
    return run_stages(GLOBALISATION, problem, budget, progress)


# --- the solves the stages share ------------------------------------------------------

def prepare_coarse(robot, intervals, minimum_time=False):
    """
    Build the coarse direct solver's NLPs for `robot` once per process; return the seconds.

    The time is not charged to a plan's budget (the caller extends its deadline by it).
    """
    t0 = time.perf_counter()
    finite = limit_kinds(robot)
    prepare(robot.n_cables, intervals, least_violation=robot.has_limits,
            minimum_time=minimum_time, tension_rows=finite[0] or finite[1],
            speed_rows=finite[4])
    return time.perf_counter() - t0


def coarse_solve(problem, budget):
    """
    Solve the coarse direct problem with the robot's limits; return the CoarseSolution.

    The budget is extended by the time of building the NLP (`prepare_coarse`).
    """
    robot = problem.robot
    intervals = problem.coarse_intervals()
    budget.extend(prepare_coarse(robot, intervals))
    return solve_coarse(robot, problem.start, problem.goal, problem.final_time,
                        mc_fixed=problem.mc, intervals=intervals, limits=robot.has_limits,
                        time_limit=budget.left(),
                        start_velocity=problem.ends.start_velocity)


def coarse_multistart(problem, budget, masses=(), known=None, share=1.0):
    """
    Solve the balanced coarse direct problem from several start masses; return the best.

    J(mc) has several basins (the audit found plans 1.8-107 times above the best one, all
    at lighter masses than the best), so the starts span them: `masses` first (e.g. the
    plan's own, so that its basin is ranked however little time there is), the masses that
    suit the minimum-jerk motion best (least squares), none, the heaviest (`mass_starts`),
    and the end-effector mass on every cable. `known`: a balanced coarse solution of the
    same problem already solved from the least-squares start (the pipeline's own), which
    takes that start's place. The starts get `share` of the budget left; the budget is
    extended by the time of building the NLP.

    Returns
    -------
    CoarseSolution
        The lowest J found, with ``solutions`` (every successful start, `known` included)
        and ``attempts``.

    """
    robot = problem.robot
    intervals = problem.coarse_intervals()
    budget.extend(prepare_coarse(robot, intervals))
    defaults = mass_starts(robot, problem.start, problem.goal, problem.final_time, 3)
    usable = (known is not None and known.success and known.t.size == intervals + 1
              and abs(known.final_time - problem.final_time) <= 1e-12 * problem.final_time)
    starts = [*[np.asarray(m, dtype=float) for m in masses], *defaults[1 if usable else 0:],
              np.full(robot.n_cables, min(robot.mass, robot.counterweight_max))]
    out = solve_coarse_multistart(robot, problem.start, problem.goal, problem.final_time,
                                  starts=np.array(starts), intervals=intervals,
                                  limits=robot.has_limits, time_limit=share * budget.left(),
                                  start_velocity=problem.ends.start_velocity)
    if not usable:
        return out
    solutions = [known, *out.solutions]
    best = min(solutions, key=lambda s: s.objective)
    best.solutions = solutions
    best.attempts = [f"start {np.round(known.mc, 3).tolist()} (the pipeline's coarse "
                     f'solution): {known.status}, J = {known.objective:.6g}', *out.attempts]
    return best


def solve_constrained(problem, budget, J_ref, guess, ladder=BARRIER_LADDER):
    """Solve with the limits in the control law from `guess`; check them densely."""
    robot = problem.robot
    bvp, system = solve_with_limits(robot, problem.ends, problem.final_time, problem.options,
                                    budget.deadline, J_ref, guess, mc_fixed=problem.mc,
                                    mc_max=robot.counterweight_max, ladder=ladder)
    result = result_of(bvp, problem, system)
    result.constrained = True
    if not result.success:
        return result
    check = dense_check(result)
    if not check.feasible:
        result.success, result.status = False, 'limits'
        result.message = ('the solution with the limits still violates them: '
                          + violation_message(check.worst))
    return with_check(result, check)


def from_coarse_guess(problem, budget, coarse, guess):
    """Solve the indirect problem from the guess of a coarse solution; None if it fails."""
    robot = problem.robot
    if budget.spent():
        return None
    if robot.has_limits:
        # the exact law from the coarse solution (where no limit is active it is the
        # unconstrained law), else the barrier continuation
        constrained = solve_constrained(problem, budget, max(coarse.objective, 1e-12),
                                        guess=guess, ladder=COARSE_BARRIER_LADDER)
        constrained.coarse_solution = coarse
        return constrained if constrained.success else None
    bvp = active_set(problem.system, problem.ends, guess.sol.x, guess.sol.y, guess.mc,
                     guess.free, problem.options, budget.deadline, balanced=problem.balanced,
                     mc_max=robot.counterweight_max)
    result = result_of(bvp, problem)
    result.coarse_solution = coarse
    return with_check(result, dense_check(result)) if result.success else None


def rebalance(fixed, problem, budget, free=None):
    """
    Restart the balanced solve from a fixed-mode solution (its masses free).

    `problem`: the balanced problem; `free`: the masses to free (default: all that are not
    at a bound); the others stay at their values.
    """
    mc = np.array(fixed.counterweights)
    if free is None:
        free = (mc > 0.0) & (mc < problem.robot.counterweight_max)
    return solve_from_plan(fixed, replace(problem, mode='balanced', mc=None), budget, mc,
                           free)


def resolve_fixed(previous, problem, budget, mc):
    """
    Solve the fixed-mode problem at masses `mc` from the plan `previous`; None if it fails.

    The warm solve of a descent in the masses (`descent.WarmMoveSolver`): it follows the
    extremal of `previous` as the masses change. The answer keeps every limit.
    """
    return solve_from_plan(previous, problem.fixed(mc), budget, mc, np.zeros(np.size(mc), bool))


def solve_from_plan(plan, problem, budget, mc, free):
    """
    Solve `problem` (its mode) from the trajectory of `plan`; None if it fails or breaks a limit.

    `mc`: the start masses, `free`: those the solve may change (balanced mode). A plan solved
    with the limits in the control law starts the constrained solve; otherwise the
    active-set BVP runs, and its answer is checked densely.
    """
    mc = np.asarray(mc, dtype=float)
    if plan.constrained:
        guess = SimpleNamespace(sol=SimpleNamespace(x=plan.mesh, y=plan.sol(plan.mesh)),
                                mc=mc, free=free)
        result = solve_constrained(problem, budget, plan.objective, guess=guess)
        return result if result.success else None
    bvp = active_set(problem.system, problem.ends, plan.mesh, plan.sol(plan.mesh), mc, free,
                     problem.options, budget.deadline, balanced=problem.balanced,
                     mc_max=problem.robot.counterweight_max)
    result = result_of(bvp, problem)
    if not result.success:
        return None
    check = dense_check(result)
    return with_check(result, check) if check.feasible else None


def release_block(fixed, problem, budget):
    """
    Free the ``heuristics.block_size`` masses of steepest dJ/dmc from a fixed-mode solution.

    With more than three cables the masses that balance the motion form a family (of
    dimension about n - 3) along which J is nearly flat: with all of them free the balanced
    BVP is nearly singular and diverges in its final solve. With the others held it stays
    regular, and where J is flat along the family the held masses' sensitivities vanish
    too: the answer is then a KKT point of the whole balanced problem, and returned only
    if it is (`bvp.mass_kkt` for every mass), or if its J is within the objective floor.

    Returns
    -------
    PlanResult or None
        The answer, or None.
    str
        How the stage ended: 'success', 'failed', 'time_budget' or 'no KKT point'.

    """
    mc_max = problem.robot.counterweight_max
    mc, g = np.array(fixed.counterweights), np.asarray(fixed.dJ_dmc)
    # a mass at a bound whose gradient points outwards stays there
    held = ((mc <= 0.0) | (mc >= mc_max)) & mass_kkt(mc, g, mc_max, 0.0)
    free = np.zeros(mc.size, bool)
    free[np.argsort(-np.where(held, -1.0, np.abs(g)))[:problem.heuristics.block_size]] = True
    result = rebalance(fixed, problem, budget, free & ~held)
    if result is None:
        return None, budget.outcome()
    mc, g = np.asarray(result.counterweights), np.asarray(result.dJ_dmc)
    floor = objective_floor(problem)
    if result.objective <= floor:
        return at_floor(result, floor, problem.heuristics.objective_floor), 'success'
    if not mass_kkt(mc, g, mc_max, problem.options.kkt_tol).all():
        return None, 'no KKT point'
    result.active_bounds = [int(i) for i in np.flatnonzero((mc <= 0.0) | (mc >= mc_max))]
    return result, 'success'


def infeasible(problem, budget, progress):
    """
    Build the result of a request that no motion within the limits can satisfy.

    With ``progress.fastest``, and while the budget lasts, it carries the fastest feasible
    motion time (`fastest.search_fastest`).
    """
    from .fastest import search_fastest
    coarse = progress.coarse
    result = PlanResult(success=False, status='infeasible', message=coarse.message,
                        mode=problem.mode, start=problem.start, goal=problem.goal,
                        final_time=problem.final_time, robot=problem.robot,
                        counterweights=None, start_velocity=problem.ends.start_velocity)
    if progress.fastest and not budget.spent():
        search_fastest(problem, budget, result, progress.solve)
    return result
