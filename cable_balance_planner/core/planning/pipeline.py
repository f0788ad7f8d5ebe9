"""
`plan`: the one-shot entry point of the ROS-free core, and the order of its stages.

A request becomes a `Problem` (`problem.check_request`, `problem.build_problem`) with a
`Budget`; `solve_plan` finds an extremal within the limits (`solve_extremal`, running the
stages that `extremal_stages` lists) and checks that it is a minimum worth reporting
(`check_optimality`); `compare_unbalanced` solves the same task without counterweights.
"""

from dataclasses import replace
import time

import numpy as np

from . import stages, worker
from .failures import numerical_failure
from .outcome import failure
from .problem import Budget, build_problem, check_request, make_options
from ..indirect.bvp import budget_message
from ..indirect.guess import coarse_guess
from ..limit_check import violation_message
from ..model.robot import paper_robot
from ..result import PlanResult


def plan(start, goal, final_time, *, mode='balanced', counterweights=None, robot=None,
         compare=True, start_velocity=None, **solver_options):
    """
    Plan an optimal point-to-point motion, with optimal counterweights in balanced mode.

    Minimises J = integral_0^tf sum(tau_i^2) dt (eq. 32) from `start` (at rest, or moving
    at `start_velocity`) to rest at `goal` by the indirect method (eqs. 23-37), keeping the
    robot's limits (cable tensions within [T_min, T_max], torques within +-tau_max,
    z >= min_height, cable speeds within +-v_max) along the whole motion.

    Parameters
    ----------
    start, goal : array_like, shape (3,)
        End-effector positions, m.
    final_time : float
        Motion time tf, s.
    mode : {'balanced', 'fixed'}
        'balanced': the counterweights are optimised within 0 <= mc_i <= mc_max.
        'fixed': they are `counterweights` (default zeros: the unbalanced robot).
    counterweights : array_like, shape (n,), optional
        kg, fixed mode only.
    robot : RobotParameters, optional
        Default: the paper's robot (Table 1) with the default limits.
    compare : bool
        Also solve the same task unbalanced (all mc = 0, same limits) for
        `objective_unbalanced`, within what is left of the time budget.
    start_velocity : array_like, shape (3,), optional
        X_dot(0), m/s (default: rest). A plan from a moving start (a new goal received
        during a motion) ends at rest at `goal`.
    **solver_options
        Fields of `SolverOptions` (tol, bc_tol, max_nodes, initial_nodes, time_budget, ...).

    Returns
    -------
    PlanResult
        ``success`` False with a ``status`` word ('infeasible' when no motion keeps the
        limits) and ``message`` if the solver failed.

    Raises
    ------
    ValueError
        For a malformed request: a point outside the workspace, tf <= 0, NaN, a vector of
        the wrong length, an unknown option.

    """
    t0 = time.perf_counter()
    robot = paper_robot() if robot is None else robot
    options = make_options(solver_options)
    ends, final_time, mc = check_request(robot, start, goal, final_time, mode,
                                         counterweights, start_velocity)
    problem = build_problem(robot, ends, final_time, mode, mc, options)
    # the budget starts once the compiled model is loaded (its one-time build excluded)
    budget = Budget.of(options.time_budget)
    unbalanced = start_unbalanced(problem, budget, compare)
    alternative = start_alternative(problem, budget)
    try:
        result = solve_plan(problem, budget, unbalanced=unbalanced, alternative=alternative)
    except (ArithmeticError, np.linalg.LinAlgError) as error:
        result = numerical_failure(robot, ends.start, ends.goal, final_time, mode, mc, error)
    finally:
        worker.end_second_path(alternative)     # the second core is free for J_unb again
    if unbalanced is not None and not result.has_plan and result.status != 'infeasible':
        result = unbalanced_fallback(result, problem, budget, unbalanced)
    if result.status == 'approximate':
        certify(result, problem, budget, unbalanced)
    elif compare and result.success:
        t1 = time.perf_counter()
        compare_unbalanced(result, options, budget.deadline, problem, unbalanced)
        result.compare_time_ms = (time.perf_counter() - t1) * 1e3
    result.solve_time_ms = (time.perf_counter() - t0) * 1e3
    return result


def start_unbalanced(problem, budget, compare):
    """
    Start J_unb on the second core for a balanced request that will want it (or None).

    Wanted: with `compare`, and where the plan may end `approximate` (its certified gap
    needs J_unb): more than three cables or tf > ``heuristics.hard_motion_time``. The
    worker's solve (`worker.submit_unbalanced`) may run until the deadline of `certify`.
    """
    h, robot = problem.heuristics, problem.robot
    if problem.mode != 'balanced' or robot.counterweight_max <= 0.0:
        return None
    if not (compare or robot.n_cables > 3 or problem.final_time > h.hard_motion_time):
        return None
    return worker.submit_unbalanced(
        problem, budget.deadline + h.gap_share * problem.options.time_budget)


def start_alternative(problem, budget):
    """
    Start a second path for a slow balanced move on the second core (or None).

    On moves slower than ``heuristics.slow_motion_time`` whether the fixed-mode solve at
    the coarse masses converges (and with it whether a balanced plan is found in the
    budget) depends on the coarse solve's resolution. The worker runs the globalisation
    at ``heuristics.alternative_coarse_intervals`` after the unbalanced solve
    (`worker.solve_alternative`), until ``heuristics.gap_share`` less
    ``heuristics.alternative_margin`` of the budget past the deadline: the window in which
    a request without a plan waits for the worker anyway (`unbalanced_fallback`).
    `with_alternative` takes its plan where it is better.
    """
    if problem.mode != 'balanced' or not problem.slow or problem.mc is not None \
            or problem.robot.counterweight_max <= 0.0:
        return None
    h = problem.heuristics
    return worker.submit_alternative(
        problem, budget.deadline + (h.gap_share - h.alternative_margin)
        * problem.options.time_budget)


def with_alternative(result, problem, budget, alternative):
    """
    Return the better of the pipeline's `result` and the second path's plan.

    A `result` that is not a success (no plan, or an 'approximate' one) waits for the
    second path until ``heuristics.gap_share`` of the budget past the deadline (as the
    unbalanced fallback and the certified gap do); a success, whose minimality checks
    follow, takes it only if it is already there. The second path's plan replaces `result` where
    `result` has none or a higher J (by ``heuristics.minimality_tol``): a balanced plan
    as it is (its minimality checks follow), its best verified plan as 'approximate'.
    """
    if result.status == 'infeasible':
        return result
    late = budget.deadline + problem.heuristics.gap_share * problem.options.time_budget
    wait = late if not result.success else time.perf_counter()
    try:
        answer = alternative.result(timeout=max(0.0, wait - time.perf_counter()))
    except (TimeoutError, RuntimeError):
        return result
    if answer is None:
        return result
    kind, other = answer
    if result.has_plan and not (
            other.objective < result.objective * (1.0 - problem.heuristics.minimality_tol)):
        return result
    if kind == 'success':
        return other
    return approximate(other, 'the time budget ended before the masses were released from '
                       'the coarse ones (on the second core, '
                       f'{problem.heuristics.alternative_coarse_intervals} intervals)')


def unbalanced_answer(future, deadline):
    """
    Wait until `deadline` for the worker's ``(status, objective, plan)`` of the unbalanced task.

    Returns ``('time_budget', None, None)`` if it is not there by then, None if the worker
    failed (the caller then solves the task itself).
    """
    try:
        return future.result(timeout=max(0.0, deadline - time.perf_counter()))
    except TimeoutError:
        return 'time_budget', None, None
    except RuntimeError:
        return None


def unbalanced_fallback(failed, problem, budget, unbalanced):
    """
    Answer a balanced request that found no verified plan with the unbalanced optimum.

    The anytime answer must be a plan: where no stage verified one within the budget
    (on slow moves the fixed-mode solve at the coarse masses may not finish), the
    worker's optimum of the same task with every counterweight zero (`unbalanced`, started
    with the plan) is one, 'approximate' with the certified gap 1 (it is J_unb itself).
    It may come ``heuristics.gap_share`` of the budget past the deadline, as the gap of
    `certify` does; without it, `failed` stays the answer.
    """
    h = problem.heuristics
    deadline = max(budget.deadline,
                   time.perf_counter() + h.gap_share * problem.options.time_budget)
    answer = unbalanced_answer(unbalanced, deadline)
    if answer is None or answer[2] is None:
        return failed
    return approximate(answer[2], f'no balanced plan was verified ({failed.message}); '
                                  'this is the optimum with every counterweight zero')


def approximate(result, why):
    """
    Turn a verified balanced plan whose masses are not proven best into an 'approximate'.

    The plan keeps every limit and is optimal for its counterweights; `why` says why they
    are not proven the best (the certified gap, once known, is added by `certify`).
    """
    mc = np.asarray(result.counterweights)
    result.mode = 'balanced'
    result.active_bounds = [int(i) for i in np.flatnonzero(
        (mc <= 0.0) | (mc >= result.robot.counterweight_max))]
    result.success, result.status = False, 'approximate'
    result.message = (f'approximate: a plan within the limits, optimal for its '
                      f'counterweights (J = {result.objective:.4g} (N m)^2 s); the '
                      f'counterweights are not proven the best: {why}')
    return result


def certify(result, problem, budget, unbalanced=None):
    """
    Give an approximate balanced plan its certified gap J / J_unb; success if it is small.

    J_unb comes from the unbalanced solve of the same task (`unbalanced`: its Future in
    the worker process, started with the plan), which may run ``heuristics.gap_share`` of
    the time budget past the deadline. With the gap at most ``options.balance_tolerance``
    the plan is a success: no balancing is better by more.
    """
    options = problem.options
    t1 = time.perf_counter()
    deadline = max(budget.deadline, t1 + problem.heuristics.gap_share * options.time_budget)
    compare_unbalanced(result, options, deadline, problem, unbalanced)
    result.compare_time_ms = (time.perf_counter() - t1) * 1e3
    gap = result.balance_gap
    if gap is None:
        result.message += '; no certified gap (the unbalanced solve failed)'
    elif gap <= options.balance_tolerance:
        result.success, result.status = True, 'success'
        result.message = (f'balanced to within the certified gap J / J_unb = {gap:.2e} <= '
                          f'balance_tolerance {options.balance_tolerance:g} (the '
                          f'counterweights were not proven the best, and need not be)')
    else:
        result.message += f'; certified gap J / J_unb = {gap:.2e}'
    return result


def compare_unbalanced(result, options, deadline=None, problem=None, unbalanced=None):
    """
    Set ``result.objective_unbalanced``: J of the same task with all counterweights zero.

    The comparison keeps the same limits; if no unbalanced motion keeps them,
    ``objective_unbalanced`` stays None and ``unbalanced_status`` says why.

    Parameters
    ----------
    result : PlanResult
        A successful plan.
    options : SolverOptions
        Options of the reference solve.
    deadline : float, optional
        time.perf_counter() value at which the comparison gives up; default now +
        ``options.time_budget``.
    problem : Problem, optional
        The plan's problem (its models are reused); default built from the result.
    unbalanced : Future, optional
        The same solve started in the worker process (`start_unbalanced`); its answer is
        used when it comes by `deadline`, the solve runs here when the worker failed.

    Returns
    -------
    PlanResult
        The unbalanced plan (`result` itself if it is one; from the worker, its plan, or
        where that solve failed a result with its status only).

    """
    if result.mode == 'fixed' and not np.any(result.counterweights):
        result.objective_unbalanced = result.objective
        result.unbalanced_status = result.status
        return result
    robot = result.robot
    if deadline is None:
        deadline = time.perf_counter() + options.time_budget
    answer = None if unbalanced is None else unbalanced_answer(unbalanced, deadline)
    if answer is not None:
        return _set_unbalanced(result, *answer)
    if problem is None:
        ends, _, _ = check_request(robot, result.start, result.goal, result.final_time,
                                   'fixed', None, getattr(result, 'start_velocity', None))
        problem = build_problem(robot, ends, result.final_time, 'fixed', None, options)
    reference = solve_plan(replace(problem, options=options).fixed(np.zeros(robot.n_cables)),
                           Budget(deadline), fastest=False)
    _set_unbalanced(result, reference.status, reference.objective)
    return reference


def _set_unbalanced(result, status, objective, plan=None):
    """Record the unbalanced solve's outcome in `result`; return it as a PlanResult."""
    result.unbalanced_status = status
    success = status == 'success' and objective is not None
    if success:
        result.objective_unbalanced = float(objective)
        if result.mode == 'balanced' and objective > 0.0:
            result.balance_gap = float(result.objective / objective)
    if plan is not None:
        return plan
    return PlanResult(success=success, status=status, message=f'the unbalanced solve: '
                      f'{status}', mode='fixed', start=result.start, goal=result.goal,
                      final_time=result.final_time, robot=result.robot,
                      counterweights=np.zeros(result.robot.n_cables),
                      start_velocity=result.start_velocity,
                      objective=float(objective) if success else float('nan'))


def solve_plan(problem, budget, *, fastest=True, unbalanced=None, alternative=None):
    """
    Solve one checked problem within the limits of its robot; return a PlanResult.

    `solve_extremal` finds an extremal within the limits; `check_optimality` then makes
    sure that it is a minimum worth reporting (and replaces it when it is not). `fastest`:
    an infeasible request also gets its fastest feasible motion time. `unbalanced`: the
    worker's Future of the same task unbalanced (`start_unbalanced`), if any;
    `alternative`: its Future of the second path (`start_alternative`), if any.
    """
    result = solve_extremal(problem, budget, fastest=fastest)
    if alternative is not None:
        result = with_alternative(result, problem, budget, alternative)
    if not result.success:
        return result
    return check_optimality(result, problem, budget, unbalanced)


def extremal_stages(problem):
    """
    Return the stages of `solve_extremal` in the order they run for `problem`.

    The fast path first; then the limits from its optimum (when it broke them a little)
    and the globalisation from a coarse direct solve. Slow balanced moves of more than
    three cables run the globalisation before the limits from the optimum: the limits
    change their balancing masses entirely (J 1e-11 -> 5e-2 at the unconstrained ones).
    """
    late = problem.balanced and problem.robot.n_cables > 3 and problem.slow
    if late:
        return (stages.unconstrained, *stages.GLOBALISATION, stages.limits_from_optimum)
    return (stages.unconstrained, stages.limits_from_optimum, *stages.GLOBALISATION)


def solve_extremal(problem, budget, *, fastest=True):
    """
    Find an extremal of one checked problem within the limits; return a PlanResult.

    Runs the stages of `extremal_stages` (module `stages`) until one gives the answer; a
    failure's message lists every stage tried and how it ended.
    """
    if problem.mc is None and problem.robot.counterweight_max <= 0.0:
        # counterweight_max 0: balanced mode with every mass held at its (only) value
        problem = replace(problem, mc=np.zeros(problem.robot.n_cables))
    progress = stages.Progress(fastest=fastest, solve=solve_extremal)
    answer = stages.run_stages(extremal_stages(problem), problem, budget, progress)
    if answer is not None:
        return answer
    tried = progress.tried
    if progress.verified is not None and problem.mode == 'balanced':
        # the anytime answer: the best verified plan, never nothing
        how = 'the time budget ended' if budget.spent() else 'no stage converged'
        return approximate(progress.verified, f'{how} before the masses were released from '
                           f'the coarse ones; tried: {" -> ".join(tried)}')
    failed = progress.constrained or progress.unconstrained or PlanResult(
        success=False, status='failed', message='no stage gave a plan', mode=problem.mode,
        start=problem.start, goal=problem.goal, final_time=problem.final_time,
        robot=problem.robot, counterweights=None, start_velocity=problem.ends.start_velocity)
    if budget.spent():
        return failure(failed, 'time_budget', budget_message(problem.options), tried)
    if progress.violation is not None:
        return failure(failed, 'limits', f'no plan within the limits was found '
                       f'({failed.message}); the unconstrained optimum: '
                       f'{violation_message(progress.violation)}', tried)
    if failed.status == 'time_budget':
        # a share of the budget ran out, then the coarse solve failed too
        return failure(failed, 'no_convergence', 'neither the indirect method nor the '
                       'coarse direct solve converged', tried)
    return failure(failed, failed.status, failed.message, tried)


def check_optimality(result, problem, budget, unbalanced=None):
    """
    Check that a successful plan is a minimum, not only an extremal; keep the best found.

    The indirect method finds extremals. Where several are known to exist (more than three
    cables, motions slower than ``heuristics.hard_motion_time``, and balanced plans with an
    end near the anchor plane or found from the coarse direct solve, `needs_check`: J(mc)
    has several basins there), two independent checks run before ``success``:

    - the coarse direct solve (in balanced mode multi-started in the masses, from light to
      heavy, and from the plan's own masses: `stages.coarse_multistart`) must not find a
      lower J beyond ``heuristics.coarse_margin``. Balanced mode ranks the basins at one
      resolution: the best coarse J against the coarse J of the plan's own basin
      (`own_basin`), not against the plan's J, which is finer by up to 30 % on slow moves.
      A lower one restarts the indirect method from it, and if that does not finish, the
      plan is 'approximate';
    - balanced mode: the fixed-mode optimum at the returned masses must not be lower (else
      the trajectory is not even a minimum for its own masses). It is solved from the
      coarse solution of the plan's basin (`fixed_check`), a start independent of the
      plan's trajectory; a lower one restarts the balanced solve from it. With every mass
      zero it is the unbalanced task, whose optimum the worker (`unbalanced`) may have.

    The outcome is in ``result.optimality_check``: what was checked, the objectives found,
    and whether the answer was replaced. A balanced plan already within the objective
    floor (`outcome.at_floor`) needs neither check: no plan is lower by more than the floor.
    """
    h = problem.heuristics
    if result.optimality_check.get('level') == 'objective_floor':
        return result       # within the floor of the bound J >= 0: no better plan exists
    if not needs_check(result, problem):
        result.optimality_check = {'level': 'extremal', 'checks': [], 'replaced': False,
                                   'note': 'minimality checks run for n > 3 cables, '
                                           f'tf > {h.hard_motion_time:g} s, and balanced '
                                           'plans with an end near the anchor plane or '
                                           'found from the coarse direct solve'}
        return result
    best, checks, unproven, coarse = result, [], [], None
    balanced = result.mode == 'balanced'
    # the coarse direct solve first: in balanced mode it ranks the basins of J(mc)
    if not budget.spent():
        if balanced:
            coarse = stages.coarse_multistart(problem, budget, [result.counterweights],
                                              known=result.coarse_solution,
                                              share=1.0 - h.fixed_check_share)
        else:
            coarse = result.coarse_solution     # the one the plan started from, if any
            if coarse is None:
                coarse = stages.coarse_solve(problem, budget)
        own = own_basin(coarse, result, h) if balanced else None
        reference = best.objective if own is None else own.objective
        passed = (None if not coarse.success
                  else bool(coarse.objective >= reference * (1.0 - h.coarse_margin)))
        checks.append({'check': 'coarse direct solve'
                                + (' (multi-start in the masses)' if balanced else ''),
                       'objective': coarse.objective if coarse.success else None,
                       **({'own_basin_objective': own.objective} if own is not None else {}),
                       'passed': passed,
                       **({} if coarse.success else {'note': coarse.message[:120]})})
        if passed is False:
            progress = stages.Progress(fastest=False, solve=solve_extremal, coarse=coarse)
            best = _better(best, stages.globalise(problem, budget, progress=progress), h)
            if best is result:
                unproven.append(f'the coarse direct solve found a lower J '
                                f'({coarse.objective:.4g} at counterweights '
                                f'{np.round(coarse.mc, 3).tolist()} kg), whose plan was not '
                                'solved within the budget')
                # the best plan verified in that basin (the fixed-mode plan at its coarse
                # masses, or the descent's best point) is the better anytime answer
                partial = _better(best, progress.verified, h) if balanced else best
                if partial is not best:
                    best = partial
                    unproven[-1] += (f'; the answer is the fixed-mode optimum at masses '
                                     f'{np.round(best.counterweights, 3).tolist()} kg of '
                                     'that basin')
    else:
        checks.append({'check': 'coarse direct solve', 'passed': None,
                       'note': 'no time left in the budget'})
    if balanced and not budget.spent():
        tolerance = h.minimality_tol * max(abs(best.objective), 1e-12)
        fixed = fixed_check(best, problem, budget, coarse, unbalanced)
        # no fixed-mode plan found (the budget ran out, or no convergence): not checked
        passed = bool(fixed.objective >= best.objective - tolerance) if fixed.success \
            else None
        checks.append({'check': 'fixed-mode optimum at the returned masses',
                       'objective': fixed.objective if fixed.success else None,
                       'passed': passed,
                       **({} if fixed.success else {'note': fixed.message[:120]})})
        if passed is False:
            best = _better(best, stages.rebalance(fixed, problem, budget), h)
    elif balanced:
        checks.append({'check': 'fixed-mode optimum at the returned masses', 'passed': None,
                       'note': 'no time left in the budget'})
    best.optimality_check = {'level': 'checked', 'checks': checks,
                             'replaced': best is not result}
    unfinished = [c['check'] for c in checks if c['passed'] is None]
    if unfinished:
        unproven.append(f'the minimality check ({"; ".join(unfinished)}) did not finish')
    if balanced and unproven:
        return approximate(best, '; '.join(unproven))
    return best


def needs_check(result, problem):
    """
    Whether `result` needs the minimality checks of `check_optimality`.

    Yes for more than three cables and for motions slower than
    ``heuristics.hard_motion_time``; and in balanced mode for a faster three-cable move
    with an end near the anchor plane (`Problem.near_anchor_plane`, where the minimum-jerk
    guess is known to be poor) or a plan found from the coarse direct solve
    (``result.coarse_solution`` set): the extremal found is the one nearest the
    least-squares masses of the guess. Seeded paper task 15 (tf 1.57 s, both ends within
    0.2 m of the anchor plane) had J 0.0486 at masses (6.86, 4.90, 4.96) kg, whether from
    the fast path or the coarse solve, where (4.02, 2.23, 2.80) kg give 0.0205.
    """
    h = problem.heuristics
    if problem.robot.n_cables > 3 or result.final_time > h.hard_motion_time:
        return True
    return result.mode == 'balanced' and (problem.near_anchor_plane
                                          or result.coarse_solution is not None)


def own_basin(coarse, result, heuristics):
    """
    Return the multi-start's coarse solution in the basin of `result`'s masses, or None.

    The lowest J among the successful starts whose masses are all within
    ``heuristics.basin_radius`` of the plan's: the plan's basin at the coarse resolution.
    """
    mc = np.asarray(result.counterweights, dtype=float)
    near = [s for s in getattr(coarse, 'solutions', None) or []
            if np.max(np.abs(np.asarray(s.mc) - mc)) <= heuristics.basin_radius]
    return min(near, key=lambda s: s.objective) if near else None


def fixed_check(best, problem, budget, coarse=None, unbalanced=None):
    """
    Solve the fixed-mode problem at the masses of `best`, independently of its trajectory.

    With every mass zero that is the unbalanced task: the worker's answer (`unbalanced`,
    the whole pipeline in fixed mode) if it comes within the budget. Otherwise, from the
    multi-start's coarse solution nearest those masses (its trajectory is the direct
    method's, from the minimum-jerk guess), the fixed-mode indirect solve at the plan's
    masses; when there is none or it fails, the whole pipeline in fixed mode.

    Returns
    -------
    PlanResult
        The fixed-mode plan (``success`` False if none was found).

    """
    fixed_problem = problem.fixed(best.counterweights)
    if unbalanced is not None and not np.any(best.counterweights):
        answer = unbalanced_answer(unbalanced, budget.deadline)
        if answer is not None and answer[0] == 'success':
            return _set_unbalanced(best, *answer)
    solutions = getattr(coarse, 'solutions', None) or []
    if solutions:
        mc = np.asarray(best.counterweights, dtype=float)
        nearest = min(solutions, key=lambda s: np.max(np.abs(np.asarray(s.mc) - mc)))
        guess = coarse_guess(nearest, problem.robot, balanced=False)
        guess.mc = mc
        fixed = stages.from_coarse_guess(fixed_problem, budget, nearest, guess)
        if fixed is not None:
            return fixed
    return solve_extremal(fixed_problem, budget, fastest=False)


def _better(current, candidate, heuristics):
    """Return the candidate if it is a successful plan with a clearly lower J, else current."""
    if candidate is not None and candidate.success and (
            candidate.objective < current.objective * (1.0 - heuristics.minimality_tol)):
        return candidate
    return current
