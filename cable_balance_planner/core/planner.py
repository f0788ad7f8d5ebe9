"""`plan` and `fastest_time`: the one-shot entry points of the ROS-free core."""

import math
import time

import numpy as np

from .bvp import SolverOptions
from .continuation import solve_balancing, solve_with_limits
from .guess import minimum_jerk
from .limit_check import check_limits, dense_times, violation_message
from .model import RobotModel
from .pmp import CanonicalSystem, N_CORE
from .result import minimum_tensions, objective, PlanResult
from .robot import paper_robot

MODES = ('balanced', 'fixed')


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
    deadline = t0 + options.time_budget
    system, model = CanonicalSystem(robot), RobotModel(robot)
    result = solve_plan(system, model, start, goal, final_time, mode, mc, options, deadline)
    if compare and result.success:
        t1 = time.perf_counter()
        compare_unbalanced(result, options, deadline)
        result.compare_time_ms = (time.perf_counter() - t1) * 1e3
    result.solve_time_ms = (time.perf_counter() - t0) * 1e3
    return result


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
                           options, deadline)
    result.unbalanced_status = reference.status
    if reference.success:
        result.objective_unbalanced = reference.objective
    return reference


def solve_plan(system, model, start, goal, final_time, mode, mc, options, deadline):
    """
    Solve one checked request within the limits of ``model.robot``; return a PlanResult.

    The unconstrained optimum comes first (the paper's problem, fast); if it keeps every
    limit on a dense sampling it is the answer. Otherwise the limits enter the control
    (`continuation.solve_with_limits`), started from that optimum.
    """
    robot = model.robot
    mc_max = robot.counterweight_max
    bvp = solve_balancing(system, model, start, goal, final_time, options, mc_fixed=mc,
                          mc_max=mc_max, deadline=deadline)
    result = _result(bvp, system, model, start, goal, final_time, mode)
    if result.success:
        check = check_limits(robot, result.evaluate(dense_times(result.mesh)))
        if check.feasible:
            return _with_check(result, check)
        J_ref, unconstrained = result.objective, check
    else:
        J_ref, unconstrained = _guess_objective(model, start, goal, final_time, mc), None
    bvp, constrained_system = solve_with_limits(
        robot, model, start, goal, final_time, options, deadline, J_ref, mc_fixed=mc,
        mc_max=mc_max, guess=bvp if result.success else None)
    constrained = _result(bvp, constrained_system, model, start, goal, final_time, mode)
    constrained.constrained = True
    if constrained.success:
        check = check_limits(robot, constrained.evaluate(dense_times(constrained.mesh)))
        if check.feasible:
            return _with_check(constrained, check)
        constrained.success, constrained.status = False, 'limits'
        constrained.message = ('the solution with the limits still violates them: '
                               + violation_message(check.worst))
        return _with_check(constrained, check)
    if unconstrained is not None and constrained.status != 'time_budget':
        constrained.status = 'limits'
        constrained.message = (f'no plan within the limits was found '
                               f'({bvp.message}); the unconstrained optimum: '
                               + violation_message(unconstrained.worst))
    return constrained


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
    result.min_tension, result.min_tension_time = minimum_tensions(system, sol.sol, mc, sol.x)
    result.tension_feasible = bool(np.all(result.min_tension >= robot.min_tension))
    return result


def _clip_masses(mc, robot):
    """Masses exactly within 0 <= mc <= mc_max (a BVP parameter may end at -1e-17)."""
    return np.clip(np.asarray(mc, dtype=float), 0.0, robot.counterweight_max)


def _with_check(result, check):
    """Attach the dense limit check to a result."""
    result.limit_check = check
    result.limits_feasible = bool(check.feasible)
    result.active_limits = check.active_limits
    result.max_abs_torque = check.max_abs_torque
    result.max_tension = check.max_tension_per_cable
    return result


def _guess_objective(model, start, goal, final_time, mc):
    """J of the minimum-jerk motion (inverse dynamics): a scale for the barrier weight."""
    t = np.linspace(0.0, final_time, 41)
    n = model.robot.n_cables
    tau = model.inverse_dynamics(*minimum_jerk(start, goal, final_time, t),
                                 np.zeros(n) if mc is None else mc)
    power = np.sum(tau ** 2, axis=0)
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))
