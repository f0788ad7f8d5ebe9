"""`plan` and `fastest_time`: the one-shot entry points of the ROS-free core."""

import math
import threading
import time
from types import SimpleNamespace

import numpy as np

from ..direct.direct import fastest_coarse_time, prepare, solve_coarse
from ..indirect.bvp import active_set, budget_message, mass_kkt, SolverOptions
from ..indirect.continuation import (BARRIER_LADDER, COARSE_BARRIER_LADDER, solve_balancing,
                                     solve_with_limits)
from ..indirect.guess import coarse_guess, unbalanced_effort
from ..indirect.limits import ConstrainedSystem, limit_kinds, load_law
from ..indirect.pmp import CanonicalSystem, N_CORE
from ..limit_check import check_limits, dense_times, violation_message, VIOLATION_TOL
from ..model.robot import paper_robot
from ..model.robot_model import RobotModel
from ..result import evaluate, minimum_tensions, MODES, objective, PlanResult

# Share of the time budget the fast path (the unconstrained indirect solve from the
# minimum-jerk guess) may use before the globalisation takes over.
FAST_PATH_SHARE = 0.5
# ... and for tasks where the minimum-jerk guess is known to be poor: slow motions (s) and
# ends near the anchor plane (within NEAR_ANCHOR_PLANE m), whose optima dive far from it.
HARD_FAST_PATH_SHARE = 0.2
SLOW_MOTION_TIME = 5.0
NEAR_ANCHOR_PLANE = 0.2
# Intervals of the coarse direct solve, and for slow balanced motions (tf >
# SLOW_MOTION_TIME), whose optima with heavy counterweights swing several times (on slow
# paper-robot tasks 21 of 23 balanced plans instead of 19; in fixed mode 60 intervals cost
# more than they help: 13 of 15 slow four- and six-cable plans instead of 15).
COARSE_INTERVALS = 30
SLOW_COARSE_INTERVALS = 60
# The barrier continuation starts from the unconstrained optimum when its worst violation
# is at most this fraction of the limit's scale (m g for tensions, the limit for torques,
# 1 m for the floor), with at most BARRIER_SHARE of the time left; beyond, the coarse
# direct solve gives the guess.
SMALL_VIOLATION = 0.2
BARRIER_SHARE = 0.5
# Share of the time left that the balanced solve from the fixed-mode solution at the
# coarse masses may use before the balanced solve from the coarse solution itself gets
# the rest (`_globalised`).
REBALANCE_SHARE = 0.5
# With more than three cables, the masses freed from that fixed-mode solution: as many as
# the end effector has degrees of freedom (`_release_block`).
BLOCK_SIZE = 3
# Minimality checks (`check_optimality`) run for more than three cables or slower motions
# (s), where the extremals found from the minimum-jerk guess are known not to be minima.
HARD_MOTION_TIME = 2.0
# Relative margin of the checks: a fixed-mode J lower than the balanced one by more than
# MINIMALITY_TOL (two solves of one extremal at the default tol agree in J to ~2e-6: a
# tighter margin restarts the balanced solve for nothing), or a coarse J lower by more
# than COARSE_MARGIN (the coarse direct solution's discretisation error is ~0.2 % in J),
# shows a better minimum.
MINIMALITY_TOL = 1e-5
COARSE_MARGIN = 0.01
# The objective floor of balanced mode, relative to the effort of the unbalanced
# minimum-jerk motion (`guess.unbalanced_effort`): a plan whose J is at most this far
# above the lower bound J >= 0 cannot be improved by more, whatever the masses. Slow moves
# of four- and six-cable robots reach it (counterweights that balance the motion: J ~ 1e-9
# of that effort at the coarse masses), where the balancing masses form a family along
# which J is flat, the balanced BVP is singular in them and its final solve diverges; the
# fixed-mode optimum at the coarse masses (`_at_floor`) is then the answer.
OBJECTIVE_FLOOR = 1e-6
# The search for the fastest feasible time around the coarse estimate (`bisect_fastest`):
# its first step (s, then doubled until the bracket holds the answer), the width of its
# final bracket (s) and the shortest tf it tries (s).
FASTEST_STEP = 2e-3
FASTEST_TOL = 1e-3
MIN_BRACKET = 1e-3
# Share of the remaining budget each trial of an infeasible request's search may use.
TRIAL_SHARE = 0.5


def check_request(robot, start, goal, final_time, mode, counterweights):
    """
    Validate a plan request; return (start, goal, final_time, counterweights or None).

    Raises
    ------
    ValueError
        Naming the argument and what is wrong with it.

    """
    if mode not in MODES:
        raise ValueError(f"mode must be 'balanced' or 'fixed', got {mode!r}")
    start = robot.check_position(start, 'start')
    goal = robot.check_position(goal, 'goal')
    try:
        final_time = float(final_time)
    except (TypeError, ValueError):
        raise ValueError(f'final_time must be a number of seconds, got {final_time!r}') from None
    if not math.isfinite(final_time) or final_time <= 0.0:
        raise ValueError(f'final_time must be finite and > 0 s, got {final_time:g}')
    n = robot.n_cables
    if mode == 'balanced':
        if counterweights is not None:
            raise ValueError("counterweights are given only in mode 'fixed'; mode 'balanced' "
                             'finds them')
        return start, goal, final_time, None
    if counterweights is None:
        return start, goal, final_time, np.zeros(n)
    try:
        mc = np.array(counterweights, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'counterweights must be {n} numbers (kg)') from None
    if mc.shape != (n,):
        raise ValueError(f'counterweights must be {n} numbers (kg), one per cable, '
                         f'got shape {mc.shape}')
    if not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
        raise ValueError(f'counterweights must be finite and >= 0 kg, got {mc.tolist()}')
    return start, goal, final_time, mc


def plan(start, goal, final_time, *, mode='balanced', counterweights=None, robot=None,
         compare=True, **solver_options):
    """
    Plan an optimal point-to-point motion, with optimal counterweights in balanced mode.

    Minimises J = integral_0^tf sum(tau_i^2) dt (eq. 32) between rest at `start` and rest
    at `goal` by the indirect method (eqs. 23-37), keeping the robot's limits (cable
    tensions within [T_min, T_max], torques within +-tau_max, z >= min_height) along the
    whole motion.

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
    start, goal, final_time, mc = check_request(robot, start, goal, final_time, mode,
                                                counterweights)
    system, model = load_models(robot)
    # the budget starts once the compiled model is loaded (its one-time build excluded)
    deadline = time.perf_counter() + options.time_budget
    result = solve_plan(system, model, start, goal, final_time, mode, mc, options, deadline)
    if compare and result.success:
        t1 = time.perf_counter()
        compare_unbalanced(result, options, deadline)
        result.compare_time_ms = (time.perf_counter() - t1) * 1e3
    result.solve_time_ms = (time.perf_counter() - t0) * 1e3
    return result


def load_models(robot):
    """
    Return the CanonicalSystem and RobotModel of `robot`, the limits' functions loaded too.

    The first call for a number of cables compiles the model once (5-60 s; cached on
    disk): `codegen` logs it. With limits, the exact law's library is built here too, so
    that no plan's time budget pays for it, and the limits' library, the largest, is built
    in a second thread meanwhile, so that two compilers run at once (paper robot, empty
    cache: 23 s, and 2 s in the first plan, -> 13 s); its constructor is then called
    again, which loads the built functions from their cache or raises what went wrong.
    """
    builder = None
    if robot.has_limits:
        builder = threading.Thread(target=_build_quietly, args=(robot,),
                                   name='cbp-limits-build', daemon=True)
        builder.start()
    system, model = CanonicalSystem(robot), RobotModel(robot)
    if builder is not None:
        load_law(robot.n_cables)
        builder.join()
        ConstrainedSystem(robot, 1.0, 1.0)
    return system, model


def _build_quietly(robot):
    """Build the limits' functions of `robot`; an error is raised again by the caller."""
    try:
        ConstrainedSystem(robot, 1.0, 1.0)
    except Exception:   # noqa: B902 (load_models calls the constructor again and raises it)
        pass


def coarse_intervals(final_time, balanced):
    """Return the intervals of the coarse direct solve of a motion of `final_time` s."""
    slow = balanced and final_time > SLOW_MOTION_TIME
    return SLOW_COARSE_INTERVALS if slow else COARSE_INTERVALS


def prepare_coarse(robot, minimum_time=False, final_time=1.0, balanced=False):
    """
    Build the coarse direct solver's NLPs for `robot` once per process; return the seconds.

    The time is not charged to a plan's budget (the caller extends its deadline by it).
    """
    t0 = time.perf_counter()
    finite = limit_kinds(robot)
    prepare(robot.n_cables, coarse_intervals(final_time, balanced),
            least_violation=robot.has_limits,
            minimum_time=minimum_time, tension_rows=finite[0] or finite[1])
    return time.perf_counter() - t0


def make_options(solver_options):
    """Return SolverOptions from keyword options; unknown names are a ValueError."""
    unknown = set(solver_options) - set(SolverOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown solver option(s): {", ".join(sorted(unknown))}')
    return SolverOptions(**solver_options)


def compare_unbalanced(result, options, deadline=None):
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

    Returns
    -------
    PlanResult
        The unbalanced plan (`result` itself if it is one).

    """
    if result.mode == 'fixed' and not np.any(result.counterweights):
        result.objective_unbalanced = result.objective
        result.unbalanced_status = result.status
        return result
    robot = result.robot
    if deadline is None:
        deadline = time.perf_counter() + options.time_budget
    reference = solve_plan(CanonicalSystem(robot), RobotModel(robot), result.start,
                           result.goal, result.final_time, 'fixed', np.zeros(robot.n_cables),
                           options, deadline, fastest=False)
    result.unbalanced_status = reference.status
    if reference.success:
        result.objective_unbalanced = reference.objective
    return reference


def solve_plan(system, model, start, goal, final_time, mode, mc, options, deadline, *,
               fastest=True):
    """
    Solve one checked request within the limits of ``model.robot``; return a PlanResult.

    `solve_extremal` finds an extremal within the limits; `check_optimality` then makes
    sure that it is a minimum worth reporting (and replaces it when it is not). `fastest`:
    an infeasible request also gets its fastest feasible motion time.
    """
    result = solve_extremal(system, model, start, goal, final_time, mode, mc, options,
                            deadline, fastest=fastest)
    if not result.success:
        return result
    return check_optimality(result, system, model, mc, options, deadline)


def check_optimality(result, system, model, mc, options, deadline):
    """
    Check that a successful plan is a minimum, not only an extremal; keep the best found.

    The indirect method finds extremals. Where several are known to exist (more than three
    cables, or motions slower than `HARD_MOTION_TIME`, where J(mc) has several minima), two
    independent checks run before ``success``:

    - balanced mode: the fixed-mode optimum at the returned masses must not be lower (else
      the trajectory is not even a minimum for its own masses); a lower one restarts the
      balanced solve from it;
    - the coarse direct solve (multi-started in the masses) must not find a lower J
      beyond its discretisation error (`COARSE_MARGIN`); a lower one restarts the indirect
      method from it.

    The outcome is in ``result.optimality_check``: what was checked, the objectives found,
    and whether the answer was replaced. A balanced plan already within the objective
    floor (`_at_floor`) needs neither check: no plan is lower by more than the floor.
    """
    robot = model.robot
    if result.optimality_check.get('level') == 'objective_floor':
        return result       # within the floor of the bound J >= 0: no better plan exists
    hard = robot.n_cables > 3 or result.final_time > HARD_MOTION_TIME
    if not hard:
        result.optimality_check = {'level': 'extremal', 'checks': [], 'replaced': False,
                                   'note': 'minimality checks run for n > 3 cables or '
                                           f'tf > {HARD_MOTION_TIME:g} s'}
        return result
    best, checks = result, []
    start, goal, tf = result.start, result.goal, result.final_time
    tolerance = MINIMALITY_TOL * max(abs(result.objective), 1e-12)
    if result.mode == 'balanced' and time.perf_counter() < deadline:
        fixed = solve_extremal(system, model, start, goal, tf, 'fixed',
                               np.array(result.counterweights), options, deadline,
                               fastest=False)
        if fixed.success:
            passed = bool(fixed.objective >= result.objective - tolerance)
        else:
            # no fixed-mode plan found (the budget ran out, or no convergence): not checked
            passed = None
        checks.append({'check': 'fixed-mode optimum at the returned masses',
                       'objective': fixed.objective if fixed.success else None,
                       'passed': passed,
                       **({} if fixed.success else {'note': fixed.message[:120]})})
        if passed is False:
            best = _better(best, _rebalance(fixed, system, model, options, deadline))
    if time.perf_counter() < deadline:
        coarse = result.coarse_solution     # the one the plan started from, if any
        if coarse is None:
            coarse, deadline = _coarse_solve(robot, start, goal, tf, mc, deadline)
        passed = (None if not coarse.success
                  else bool(coarse.objective >= best.objective * (1.0 - COARSE_MARGIN)))
        checks.append({'check': 'coarse direct solve (multi-start in the masses)',
                       'objective': coarse.objective if coarse.success else None,
                       'passed': passed,
                       **({} if coarse.success else {'note': coarse.message[:120]})})
        if passed is False:
            best = _better(best, _globalised(system, model, start, goal, tf, result.mode,
                                             mc, options, deadline, coarse=coarse,
                                             fastest=False))
    else:
        checks.append({'check': 'coarse direct solve', 'passed': None,
                       'note': 'no time left in the budget'})
    best.optimality_check = {'level': 'checked', 'checks': checks,
                             'replaced': best is not result}
    return best


def _better(current, candidate):
    """Return the candidate if it is a successful plan with a clearly lower J, else current."""
    if candidate is not None and candidate.success and (
            candidate.objective < current.objective * (1.0 - MINIMALITY_TOL)):
        return candidate
    return current


def _rebalance(fixed, system, model, options, deadline, free=None):
    """
    Restart the balanced solve from a fixed-mode solution (its masses free).

    `free`: the masses to free (default: all that are not at a bound); the others stay at
    their values.
    """
    robot = model.robot
    mc = np.array(fixed.counterweights)
    if free is None:
        free = (mc > 0.0) & (mc < robot.counterweight_max)
    if fixed.constrained:
        guess = SimpleNamespace(sol=SimpleNamespace(x=fixed.mesh, y=fixed.sol(fixed.mesh)),
                                mc=mc, free=free)
        result = _solve_constrained(model, fixed.start, fixed.goal, fixed.final_time,
                                    'balanced', None, options, deadline, fixed.objective,
                                    guess=guess)
        return result if result.success else None
    bvp = active_set(system, fixed.start, fixed.goal, fixed.mesh, fixed.sol(fixed.mesh), mc,
                     free, options, deadline, balanced=True, mc_max=robot.counterweight_max)
    result = _result(bvp, system, model, fixed.start, fixed.goal, fixed.final_time,
                     'balanced')
    if not result.success:
        return None
    check = _dense_check(result)
    return _with_check(result, check) if check.feasible else None


def _release_block(fixed, system, model, options, deadline):
    """
    Free the `BLOCK_SIZE` masses of steepest dJ/dmc from a fixed-mode solution (n > 3).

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
    mc_max = model.robot.counterweight_max
    mc, g = np.array(fixed.counterweights), np.asarray(fixed.dJ_dmc)
    # a mass at a bound whose gradient points outwards stays there
    held = ((mc <= 0.0) | (mc >= mc_max)) & mass_kkt(mc, g, mc_max, 0.0)
    free = np.zeros(mc.size, bool)
    free[np.argsort(-np.where(held, -1.0, np.abs(g)))[:BLOCK_SIZE]] = True
    result = _rebalance(fixed, system, model, options, deadline, free & ~held)
    if result is None:
        return None, 'time_budget' if time.perf_counter() >= deadline else 'failed'
    mc, g = np.asarray(result.counterweights), np.asarray(result.dJ_dmc)
    floor = objective_floor(model, result.start, result.goal, result.final_time)
    if result.objective <= floor:
        return _at_floor(result, floor), 'success'
    if not mass_kkt(mc, g, mc_max, options.kkt_tol).all():
        return None, 'no KKT point'
    result.active_bounds = [int(i) for i in np.flatnonzero((mc <= 0.0) | (mc >= mc_max))]
    return result, 'success'


def solve_extremal(system, model, start, goal, final_time, mode, mc, options, deadline, *,
                   fastest=True):
    """
    Find an extremal of one checked request within the limits; return a PlanResult.

    1. The fast path: the unconstrained optimum (the paper's problem) from the
       minimum-jerk guess and its continuations, with at most `FAST_PATH_SHARE` of the
       budget; if it keeps every limit on a dense sampling it is the answer.
    2. Otherwise the limits enter the control (`continuation.solve_with_limits`), started
       from that optimum.
    3. If either fails, the globalisation: a coarse direct solve with the limits
       (`direct.solve_coarse`) either proves the request infeasible (status
       'infeasible', with the violation it cannot avoid and, if `fastest`, the fastest
       feasible time) or gives the indirect method its guess: states, co-states, mu and
       masses.
    """
    robot = model.robot
    mc_max = robot.counterweight_max
    if mc is None and mc_max <= 0.0:
        # counterweight_max 0: balanced mode with every mass held at its (only) value
        mc = np.zeros(robot.n_cables)
    budget = deadline - time.perf_counter()
    z_top = float(np.min(robot.P[:, 2]))
    hard = (final_time > SLOW_MOTION_TIME
            or max(start[2], goal[2]) > z_top - NEAR_ANCHOR_PLANE)
    share = HARD_FAST_PATH_SHARE if hard else FAST_PATH_SHARE
    fast_deadline = time.perf_counter() + share * budget
    bvp = solve_balancing(system, model, start, goal, final_time, options, mc_fixed=mc,
                          mc_max=mc_max, deadline=min(deadline, fast_deadline))
    result = _result(bvp, system, model, start, goal, final_time, mode)
    constrained, unconstrained_violation, late = None, None, False
    # the stages tried and how each ended, for the message of a failure
    tried = [f'unconstrained indirect solve ({result.status})']
    if result.success:
        check = _dense_check(result)
        if check.feasible:
            return _with_check(result, check)
        unconstrained_violation = violation_message(check.worst)
        tried[0] = 'unconstrained indirect solve (converged, breaks a limit)'
        # slow balanced moves of more than three cables: the limits change the balancing
        # masses entirely (J 1e-11 -> 5e-2 at the unconstrained ones), so the
        # globalisation goes first and the barrier from this optimum only gets what is left
        late = mc is None and robot.n_cables > 3 and final_time > SLOW_MOTION_TIME
        if late:
            globalised = _globalised(system, model, start, goal, final_time, mode, mc,
                                     options, deadline, fastest=fastest, tried=tried)
            if globalised is not None:
                return globalised
        if -check.worst['relative'] <= SMALL_VIOLATION:
            # a small violation: the barrier continuation from this optimum, with a share
            # of what is left so that the globalisation keeps its time
            share = time.perf_counter() + BARRIER_SHARE * (deadline - time.perf_counter())
            constrained = _solve_constrained(model, start, goal, final_time, mode, mc,
                                             options, share, result.objective, guess=bvp)
            if constrained.success:
                return constrained
            tried.append(f'limits from the unconstrained optimum ({constrained.status})')
    if not late:
        globalised = _globalised(system, model, start, goal, final_time, mode, mc, options,
                                 deadline, fastest=fastest, tried=tried)
        if globalised is not None:
            return globalised
    failed = constrained or result
    if time.perf_counter() >= deadline:
        return _failure(failed, 'time_budget', budget_message(options), tried)
    if unconstrained_violation:
        return _failure(failed, 'limits', f'no plan within the limits was found '
                        f'({failed.message}); the unconstrained optimum: '
                        f'{unconstrained_violation}', tried)
    if failed.status == 'time_budget':
        # a share of the budget ran out, then the coarse solve failed too
        return _failure(failed, 'no_convergence', 'neither the indirect method nor the '
                        'coarse direct solve converged', tried)
    return _failure(failed, failed.status, failed.message, tried)


def _failure(result, status, message, tried):
    """Turn a result into a failure with `status`, `message` and the stages `tried`."""
    message = f'{message}; tried: {" -> ".join(tried)}'
    result.success, result.status, result.message = False, status, message
    result.counterweights = None
    result._dense = None
    return result


def _solve_constrained(model, start, goal, final_time, mode, mc, options, deadline, J_ref,
                       guess, ladder=BARRIER_LADDER):
    """Solve with the limits in the control law from `guess`; check them densely."""
    robot = model.robot
    bvp, system = solve_with_limits(robot, start, goal, final_time, options, deadline, J_ref,
                                    guess, mc_fixed=mc, mc_max=robot.counterweight_max,
                                    ladder=ladder)
    result = _result(bvp, system, model, start, goal, final_time, mode)
    result.constrained = True
    if not result.success:
        return result
    check = _dense_check(result)
    if not check.feasible:
        result.success, result.status = False, 'limits'
        result.message = ('the solution with the limits still violates them: '
                          + violation_message(check.worst))
    return _with_check(result, check)


def _globalised(system, model, start, goal, final_time, mode, mc, options, deadline,
                coarse=None, fastest=True, tried=None):
    """
    Solve from a coarse direct solution (`coarse`, or solved here), or prove infeasibility.

    An infeasible request gets its fastest feasible time if `fastest` (`_infeasible`).
    Each stage and how it ended is appended to the list `tried`, if given.

    Returns
    -------
    PlanResult or None
        None when the coarse solve failed too (or no time is left).

    """
    robot = model.robot
    note = tried.append if tried is not None else (lambda stage: None)

    def outcome():
        return 'time_budget' if time.perf_counter() >= deadline else 'failed'

    remaining = deadline - time.perf_counter()
    if remaining <= 0.0:
        note('coarse direct solve (no time left)')
        return None
    if coarse is None:
        coarse, deadline = _coarse_solve(robot, start, goal, final_time, mc, deadline)
        note(f'coarse direct solve ({coarse.status})')
    if coarse.status == 'infeasible':
        return _infeasible(system, model, start, goal, final_time, mode, mc, coarse,
                           options, deadline, fastest)
    if not coarse.success:
        return None
    guess = coarse_guess(coarse, robot, balanced=mc is None)
    if mc is None:
        # balanced: first the fixed-mode problem at the coarse masses; if its J is within
        # the objective floor, it is the answer. Otherwise, with three cables, the masses
        # are released from its solution (on slow motions the balanced BVP started from
        # the coarse solution itself wanders off in the masses and exhausts the mesh).
        # With more cables the masses that balance the weight form a family along which
        # J(mc) is flat and the released masses drift: there the balanced BVP from the
        # coarse solution does better.
        fixed_guess = SimpleNamespace(sol=guess.sol, mc=guess.mc,
                                      free=np.zeros(guess.mc.size, bool))
        fixed = _from_coarse(system, model, start, goal, final_time, 'fixed', guess.mc,
                             fixed_guess, options, deadline, coarse)
        note('fixed mode at the coarse masses '
             + (f'(J = {fixed.objective:.4g})' if fixed is not None else f'({outcome()})'))
        if fixed is not None:
            floor = objective_floor(model, start, goal, final_time)
            if fixed.objective <= floor:
                return _at_floor(fixed, floor)
        if fixed is not None and robot.n_cables == 3:
            share = time.perf_counter() + REBALANCE_SHARE * (deadline - time.perf_counter())
            balanced = _rebalance(fixed, system, model, options, share)
            if balanced is not None:
                balanced.coarse_solution = coarse
                return balanced
            note(f'masses released from it ({outcome()})')
        elif fixed is not None:
            share = time.perf_counter() + REBALANCE_SHARE * (deadline - time.perf_counter())
            balanced, how = _release_block(fixed, system, model, options, share)
            if balanced is not None:
                balanced.coarse_solution = coarse
                return balanced
            note(f'{BLOCK_SIZE} masses released from it ({how})')
    result = _from_coarse(system, model, start, goal, final_time, mode, mc, guess, options,
                          deadline, coarse)
    if result is None:
        note(f'{mode} mode from the coarse solution ({outcome()})')
    return result


def objective_floor(model, start, goal, final_time):
    """Return the objective floor of balanced mode, (N m)^2 s (`OBJECTIVE_FLOOR`)."""
    return OBJECTIVE_FLOOR * unbalanced_effort(model, start, goal, final_time)


def _at_floor(fixed, floor):
    """
    Turn a plan whose J is within the objective floor into the balanced answer.

    The plan is at given masses: fixed mode, or balanced with some of them held. J >= 0
    for every plan, so no masses give a J lower by more than `floor`: the masses are
    optimal to that tolerance (their gradient dJ/dmc = -mu(tf) stays in the result).
    """
    robot = fixed.robot
    mc = np.asarray(fixed.counterweights)
    fixed.mode = 'balanced'
    fixed.active_bounds = [int(i) for i in np.flatnonzero(
        (mc <= 0.0) | (mc >= robot.counterweight_max))]
    fixed.message = (f'{fixed.message} Balanced to the objective floor: J = '
                     f'{fixed.objective:.3g} <= {floor:.3g} (N m)^2 s, {OBJECTIVE_FLOOR:g} '
                     'of the unbalanced minimum-jerk effort.')
    fixed.optimality_check = {
        'level': 'objective_floor', 'replaced': False,
        'checks': [{'check': 'objective within the floor above its lower bound 0',
                    'objective': fixed.objective, 'floor': floor, 'passed': True}]}
    return fixed


def _from_coarse(system, model, start, goal, final_time, mode, mc, guess, options, deadline,
                 coarse):
    """Solve the indirect problem from the guess of a coarse solution; None if it fails."""
    robot = model.robot
    if time.perf_counter() >= deadline:
        return None
    if robot.has_limits:
        # the exact law from the coarse solution (where no limit is active it is the
        # unconstrained law), else the barrier continuation
        constrained = _solve_constrained(model, start, goal, final_time, mode, mc, options,
                                         deadline, max(coarse.objective, 1e-12),
                                         guess=guess, ladder=COARSE_BARRIER_LADDER)
        constrained.coarse_solution = coarse
        return constrained if constrained.success else None
    bvp = active_set(system, start, goal, guess.sol.x, guess.sol.y, guess.mc, guess.free,
                     options, deadline, balanced=mc is None,
                     mc_max=robot.counterweight_max)
    result = _result(bvp, system, model, start, goal, final_time, mode)
    result.coarse_solution = coarse
    return _with_check(result, _dense_check(result)) if result.success else None


def _coarse_solve(robot, start, goal, final_time, mc, deadline):
    """
    Solve the coarse direct problem with the robot's limits; return it and the deadline.

    The deadline is extended by the time of building the NLP (`prepare_coarse`).
    """
    deadline += prepare_coarse(robot, final_time=final_time, balanced=mc is None)
    coarse = solve_coarse(robot, start, goal, final_time, mc_fixed=mc,
                          intervals=coarse_intervals(final_time, mc is None),
                          limits=robot.has_limits, time_limit=deadline - time.perf_counter())
    return coarse, deadline


def _infeasible(system, model, start, goal, final_time, mode, mc, coarse, options,
                deadline, fastest):
    """
    Build the result of a request that no motion within the limits can satisfy.

    With `fastest`, and while the budget lasts, it carries the fastest feasible motion
    time: the coarse minimum-time estimate, then `bisect_fastest` with the indirect method
    itself (a tf counts as feasible when `solve_extremal` finds a plan within the limits),
    to `FASTEST_TOL`. The message says how far that got.
    """
    robot = model.robot
    result = PlanResult(success=False, status='infeasible', message=coarse.message,
                        mode=mode, start=start, goal=goal, final_time=final_time,
                        robot=robot, counterweights=None)
    if not fastest or time.perf_counter() >= deadline:
        return result
    deadline += prepare_coarse(robot, minimum_time=True)
    estimate = fastest_coarse_time(robot, start, goal, mc_fixed=mc,
                                   time_limit=deadline - time.perf_counter())
    if estimate.status != 'success':
        return result

    def feasible(tf):
        """True/False (no plan within its share); None once the budget is spent."""
        now = time.perf_counter()
        if now >= deadline:
            return None
        trial = solve_extremal(system, model, start, goal, tf, mode, mc, options,
                               now + TRIAL_SHARE * (deadline - now), fastest=False)
        return trial.success

    hi, lo = bisect_fastest(feasible, float(estimate.final_time), FASTEST_TOL)
    if hi is None:
        result.fastest_feasible_time = float(estimate.final_time)
        result.message += ('; the fastest feasible motion time is about '
                           f'{estimate.final_time:.3f} s (a coarse estimate: no plan at it '
                           'within the time budget)')
    elif lo is not None and hi - lo <= FASTEST_TOL * (1.0 + 1e-9):
        result.fastest_feasible_time = hi
        result.message += (f'; the fastest feasible motion time found is {hi:.3f} s (to '
                           f'{FASTEST_TOL * 1e3:g} ms)')
    else:
        result.fastest_feasible_time = hi
        result.message += (f'; the fastest feasible motion time found is {hi:.3f} s (a plan '
                           f'exists; not refined to {FASTEST_TOL * 1e3:g} ms within the time '
                           'budget)')
    return result


def bisect_fastest(feasible, estimate, tol, max_final_time=math.inf):
    """
    Bracket the smallest feasible motion time around an estimate, then bisect it.

    Steps of `FASTEST_STEP` s, doubled each time, go down from the estimate while it is
    feasible (to `MIN_BRACKET`) or up while it is not (to `max_final_time`); bisection then
    narrows the bracket to `tol`.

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

    Returns
    -------
    hi : float or None
        The smallest tf found feasible; None if none was.
    lo : float or None
        The largest tf below `hi` found infeasible (0.0 when the steps reached
        `MIN_BRACKET`); None if unknown.

    """
    hi = lo = None
    tf, step = estimate, FASTEST_STEP
    verdict = feasible(tf)
    if verdict is None:
        return None, None
    if verdict:
        hi = tf
        while lo is None:
            tf = hi - step
            if tf <= MIN_BRACKET:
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


def _result(bvp, system, model, start, goal, final_time, mode):
    """Build the PlanResult of one BVPSolution (objective and tensions when successful)."""
    robot = model.robot
    success = bvp.status == 'success'
    result = PlanResult(success=success, status=bvp.status, message=bvp.message, mode=mode,
                        start=start, goal=goal, final_time=final_time, robot=robot,
                        counterweights=_clip_masses(bvp.mc, robot) if success else None,
                        iterations=bvp.iterations, nodes=bvp.nodes, _system=system)
    if bvp.sol is None or not success:
        return result
    sol = bvp.sol
    result.sol, result.mesh = sol.sol, sol.x
    result.max_residual = float(np.max(sol.rms_residuals))
    result.dJ_dmc = -sol.y[N_CORE:, -1]
    if mode == 'balanced':
        result.active_bounds = [int(i) for i in np.flatnonzero(~bvp.free)]
    mc = result.counterweights
    result.objective = objective(system, sol.sol, mc, sol.x)
    # one dense evaluation serves the tension search and the limits' check (`_dense_check`)
    result._dense = evaluate(system, sol.sol, mc, dense_times(sol.x))
    result.min_tension, result.min_tension_time = minimum_tensions(result._dense)
    # to the limits' tolerance: a cable along its limit holds it to rounding
    result.tension_feasible = bool(np.all(result.min_tension >= robot.min_tension
                                          - VIOLATION_TOL))
    return result


def _clip_masses(mc, robot):
    """Masses exactly within 0 <= mc <= mc_max (a BVP parameter may end at -1e-17)."""
    return np.clip(np.asarray(mc, dtype=float), 0.0, robot.counterweight_max)


def _dense_check(result):
    """Check the robot's limits on a dense sampling of a successful result (LimitCheck)."""
    samples = result._dense
    if samples is None:
        samples = result.evaluate(dense_times(result.mesh))
    return check_limits(result.robot, samples)


def _with_check(result, check):
    """Attach the dense limit check to a result (and drop the dense samples it came from)."""
    result._dense = None
    result.limit_check = check
    result.limits_feasible = bool(check.feasible)
    result.active_limits = check.active_limits
    result.max_abs_torque = check.max_abs_torque
    result.max_tension = check.max_tension_per_cable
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
    start, goal, _, mc = check_request(robot, start, goal, 1.0, mode, counterweights)
    if not float(tol) > 0.0:
        raise ValueError(f'tol must be > 0 s, got {tol}')
    if not robot.has_limits or np.allclose(start, goal, rtol=0.0, atol=0.0):
        return 0.0 if not robot.has_limits else _hold_time(robot, start, goal, mode,
                                                           counterweights, solver_options)

    system, model = load_models(robot)

    def feasible(tf):
        deadline = time.perf_counter() + options.time_budget
        return solve_extremal(system, model, start, goal, tf, mode, mc, options, deadline,
                              fastest=False).success

    coarse = fastest_coarse_time(robot, start, goal, mc_fixed=mc)
    estimate = (float(coarse.final_time) if coarse.status == 'success'
                and np.isfinite(coarse.final_time) else 1.0)
    hi, _ = bisect_fastest(feasible, estimate, float(tol), max_final_time)
    return hi


def _hold_time(robot, start, goal, mode, counterweights, solver_options):
    """Return 0 if the point can be held at rest within the limits (any tf works), else None."""
    result = plan(start, goal, 1.0, mode=mode, counterweights=counterweights, robot=robot,
                  compare=False, **solver_options)
    return 0.0 if result.success else None
