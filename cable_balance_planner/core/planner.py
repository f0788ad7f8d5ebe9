"""`plan`: the one-shot entry point of the ROS-free core."""

import math
import time

import numpy as np

from .bvp import solve_balancing, SolverOptions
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
    at `goal` by the indirect method (eqs. 23-37).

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
        Default: the paper's robot (Table 1).
    compare : bool
        Also solve the same task unbalanced (all mc = 0) for `objective_unbalanced`.
    **solver_options
        Fields of `SolverOptions` (tol, bc_tol, max_nodes, initial_nodes, time_budget, ...).

    Returns
    -------
    PlanResult
        ``success`` False with a ``status`` word and ``message`` if the solver failed.

    Raises
    ------
    ValueError
        For a malformed request: a point outside the workspace, tf <= 0, NaN, a vector of
        the wrong length, an unknown option.

    """
    robot = paper_robot() if robot is None else robot
    unknown = set(solver_options) - set(SolverOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown solver option(s): {", ".join(sorted(unknown))}')
    options = SolverOptions(**solver_options)
    start, goal, final_time, mc = check_request(robot, start, goal, final_time, mode,
                                                counterweights)
    system, model = CanonicalSystem(robot), RobotModel(robot)
    result = _solve(system, model, start, goal, final_time, mode, mc, options)
    if compare and result.success:
        compare_unbalanced(result, options)
    return result


def compare_unbalanced(result, options):
    """
    Set ``result.objective_unbalanced``: J of the same task with all counterweights zero.

    Parameters
    ----------
    result : PlanResult
        A successful plan.
    options : SolverOptions
        Options of the reference solve.

    Returns
    -------
    PlanResult
        The unbalanced plan (`result` itself if it is one); ``objective_unbalanced`` is left
        as it was if that plan failed.

    """
    if result.mode == 'fixed' and not np.any(result.counterweights):
        result.objective_unbalanced = result.objective
        return result
    robot = result.robot
    reference = _solve(result._system, RobotModel(robot), result.start, result.goal,
                       result.final_time, 'fixed', np.zeros(robot.n_cables), options)
    if reference.success:
        result.objective_unbalanced = reference.objective
    return reference


def _solve(system, model, start, goal, final_time, mode, mc, options):
    robot = model.robot
    t0 = time.perf_counter()
    bvp = solve_balancing(system, model, start, goal, final_time, options, mc_fixed=mc,
                          mc_max=robot.counterweight_max)
    solve_time_ms = (time.perf_counter() - t0) * 1e3
    result = PlanResult(success=bvp.status == 'success', status=bvp.status,
                        message=bvp.message, mode=mode, start=start, goal=goal,
                        final_time=final_time, robot=robot, counterweights=bvp.mc,
                        solve_time_ms=solve_time_ms, iterations=bvp.iterations,
                        nodes=bvp.nodes, _system=system)
    if bvp.sol is None:
        return result
    sol = bvp.sol
    result.sol, result.mesh = sol.sol, sol.x
    result.max_residual = float(np.max(sol.rms_residuals))
    result.dJ_dmc = -sol.y[N_CORE:, -1]
    if mode == 'balanced':
        result.active_bounds = [int(i) for i in np.flatnonzero(~bvp.free)]
    if not result.success:
        return result
    result.objective = objective(system, sol.sol, bvp.mc, sol.x)
    result.min_tension, result.min_tension_time = minimum_tensions(system, sol.sol, bvp.mc,
                                                                   sol.x)
    result.tension_feasible = bool(np.all(result.min_tension >= robot.min_tension))
    return result
