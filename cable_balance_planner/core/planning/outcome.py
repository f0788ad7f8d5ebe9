"""
From a solver's answer to a PlanResult: the objective, the tensions and the dense limit check.

`result_of` builds the PlanResult of one BVPSolution; `dense_check` and `with_check` check
and attach the limits on a dense sampling; `failure` turns a result into a failure that
says which stages were tried; `at_floor` turns a plan within the objective floor into the
balanced answer.
"""

import numpy as np

from ..indirect.guess import unbalanced_effort
from ..indirect.pmp import N_CORE
from ..limit_check import check_limits, dense_times, VIOLATION_TOL
from ..result import evaluate, minimum_tensions, objective, PlanResult


def result_of(bvp, problem, system=None, mode=None):
    """
    Build the PlanResult of one BVPSolution (objective and tensions when successful).

    `system`: the canonical system the BVP was solved with (default the problem's
    unconstrained one); `mode`: the result's mode (default the problem's).
    """
    robot = problem.robot
    system = problem.system if system is None else system
    mode = problem.mode if mode is None else mode
    success = bvp.status == 'success'
    ends = problem.ends
    result = PlanResult(success=success, status=bvp.status, message=bvp.message, mode=mode,
                        start=ends.start, goal=ends.goal, final_time=problem.final_time,
                        robot=robot,
                        counterweights=clip_masses(bvp.mc, robot) if success else None,
                        iterations=bvp.iterations, nodes=bvp.nodes, _system=system,
                        start_velocity=ends.start_velocity)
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
    # one dense evaluation serves the tension search and the limits' check (`dense_check`)
    result._dense = evaluate(system, sol.sol, mc, dense_times(sol.x))
    result.min_tension, result.min_tension_time = minimum_tensions(result._dense)
    # to the limits' tolerance: a cable along its limit holds it to rounding
    result.tension_feasible = bool(np.all(result.min_tension >= robot.min_tension
                                          - VIOLATION_TOL))
    return result


def clip_masses(mc, robot):
    """Masses exactly within 0 <= mc <= mc_max (a BVP parameter may end at -1e-17)."""
    return np.clip(np.asarray(mc, dtype=float), 0.0, robot.counterweight_max)


def dense_check(result):
    """Check the robot's limits on a dense sampling of a successful result (LimitCheck)."""
    samples = result._dense
    if samples is None:
        samples = result.evaluate(dense_times(result.mesh))
    return check_limits(result.robot, samples, ceiling=bool(np.any(result.start_velocity)))


def with_check(result, check):
    """Attach the dense limit check to a result (and drop the dense samples it came from)."""
    result._dense = None
    result.limit_check = check
    result.limits_feasible = bool(check.feasible)
    result.active_limits = check.active_limits
    result.max_abs_torque = check.max_abs_torque
    result.max_tension = check.max_tension_per_cable
    return result


def failure(result, status, message, tried):
    """Turn a result into a failure with `status`, `message` and the stages `tried`."""
    message = f'{message}; tried: {" -> ".join(tried)}'
    result.success, result.status, result.message = False, status, message
    result.counterweights = None
    result._dense = None
    return result


def objective_floor(problem):
    """Return the objective floor of balanced mode, (N m)^2 s (`Heuristics.objective_floor`)."""
    return problem.heuristics.objective_floor * unbalanced_effort(
        problem.model, problem.ends, problem.final_time)


def at_floor(fixed, floor, fraction):
    """
    Turn a plan whose J is within the objective floor into the balanced answer.

    The plan is at given masses: fixed mode, or balanced with some of them held. J >= 0
    for every plan, so no masses give a J lower by more than `floor`: the masses are
    optimal to that tolerance (their gradient dJ/dmc = -mu(tf) stays in the result).
    `fraction`: the floor relative to the unbalanced minimum-jerk effort, for the message.
    """
    robot = fixed.robot
    mc = np.asarray(fixed.counterweights)
    fixed.mode = 'balanced'
    fixed.active_bounds = [int(i) for i in np.flatnonzero(
        (mc <= 0.0) | (mc >= robot.counterweight_max))]
    fixed.message = (f'{fixed.message} Balanced to the objective floor: J = '
                     f'{fixed.objective:.3g} <= {floor:.3g} (N m)^2 s, {fraction:g} '
                     'of the unbalanced minimum-jerk effort.')
    fixed.optimality_check = {
        'level': 'objective_floor', 'replaced': False,
        'checks': [{'check': 'objective within the floor above its lower bound 0',
                    'objective': fixed.objective, 'floor': floor, 'passed': True}]}
    return fixed
