"""
The robust solve: attempts in turn, continuations in the motion time, the mass descent.

`solve_balancing` tries the direct attempt from `initial_guess`, then (balanced mode)
`descend_masses`, then continuations in tf along `CONTINUATION_LADDERS`, all within the
time budget. Failures are reported as a status word and a message, never raised.
"""

from dataclasses import replace
import time

import numpy as np
from scipy.optimize import minimize

from .bvp import active_set, budget_message, BVPSolution, solve_fixed_set
from .exact import solve_exact, state_limits_hold
from .guess import best_counterweights, initial_guess, reference_motion, rescale_time
from .limits import ConstrainedSystem
from .pmp import N_CORE
from ..deadline import expired
from ..result import objective

# Mesh limit of each attempt before the last: a solve that needs more nodes than this has
# usually lost its way, and a continuation finds the solution faster.
ATTEMPT_NODES = 600
# Largest number of L-BFGS-B iterations of `descend_masses`, and the solve_bvp tolerance of
# its fixed-mode solves (the final simultaneous solve uses options.tol).
DESCENT_ITERATIONS = 40
DESCENT_TOL = 1e-3
# Motion-time continuations tried in turn when the direct attempt fails: fractions of tf.
CONTINUATION_LADDERS = ((0.5, 0.75, 1.0), (0.7, 0.85, 1.0), (1.3, 1.15, 1.0))
# Barrier weights of the limit continuation, w = eps J_ref / tf: each step starts from the
# solution of the one before; the first ladder from the unconstrained optimum, the second
# from a coarse direct solution. The last weight sets the accuracy: the barrier raises J
# by about eps J_ref per limit active along the whole motion (1e-5 relative for one; the
# next decade costs several times the mesh for a gain below the 1e-4 the plans promise).
BARRIER_LADDER = (1e-3, 1e-5)
COARSE_BARRIER_LADDER = (1e-2, 1e-3, 1e-4, 1e-5)
# Mesh limit of a barrier step: a step that needs more has lost its way.
BARRIER_NODES = 1500
# The continuation stops early once the last two steps show that the barrier raises J by
# less than this, relative (J_eps - J ~ c eps): half the 1e-4 the plans promise.
BARRIER_ACCURACY = 5e-5
# Heavier barrier tried when the first step of the ladder fails.
FIRST_FALLBACK_EPS = 1e-2
# Steps inserted (geometric means) between two barrier weights when a step fails.
BARRIER_BISECTIONS = 3
# delta of the relaxed barrier, relative to eps: active margins of a log-barrier solution
# are about eps (normalised), so a smaller delta keeps them on the logarithmic branch.
DELTA_FRACTION = 0.1


def solve_balancing(system, model, ends, final_time, options, *, mc_fixed=None,
                    mc_max=np.inf, deadline=None):
    """
    Solve the optimal-control problem in fixed or balanced mode, robustly.

    The first attempt starts from `initial_guess` at `final_time` with a mesh of at most
    `ATTEMPT_NODES` nodes. If it fails, in balanced mode `descend_masses` follows, then
    continuations in the motion time: the problem is solved for a shorter (or longer)
    motion, whose solution, stretched by `rescale_time`, starts the next step of the
    `CONTINUATION_LADDERS` towards `final_time`. A last direct attempt may use the full
    ``options.max_nodes``. All of it stops at the time budget.

    Parameters
    ----------
    system : CanonicalSystem
        The canonical equations and their Jacobians.
    model : RobotModel
        The robot's dynamics, for the initial guess.
    ends : Ends
        Boundary conditions of the move (start, start velocity, goal).
    final_time : float
        Motion time tf.
    options : SolverOptions
        Tolerances, mesh limits and the time budget.
    mc_fixed : ndarray, shape (n,), optional
        Counterweights held fixed (fixed mode). None: balanced mode, 0 <= mc <= mc_max.
    mc_max : float
        Upper counterweight bound of the balanced mode, kg.
    deadline : float, optional
        time.perf_counter() value at which to give up; default now + ``time_budget``.

    Returns
    -------
    BVPSolution
        Of the successful or, on failure, the first attempt; ``status`` is 'success' only if
        the BVP converged and, in balanced mode, the active set satisfies the KKT conditions.

    """
    if deadline is None:
        deadline = time.perf_counter() + options.time_budget
    balanced = mc_fixed is None
    attempt_nodes = min(ATTEMPT_NODES, options.max_nodes)

    def from_guess(tf, max_nodes=attempt_nodes):
        t = np.linspace(0.0, tf, options.initial_nodes)
        if balanced:
            mc, at_bound = best_counterweights(model, *reference_motion(ends, tf, t), t,
                                               mc_max)
        else:
            mc, at_bound = np.asarray(mc_fixed, dtype=float), np.ones(system.n_cables, bool)
        y = initial_guess(system, model, ends, tf, mc, t)
        return active_set(system, ends, t, y, mc, ~at_bound, options, deadline,
                          balanced=balanced, mc_max=mc_max, max_nodes=max_nodes)

    def by_time_continuation(ladder):
        result = from_guess(ladder[0] * final_time)
        for fraction in ladder[1:]:
            if result.status != 'success':
                break
            t, y = rescale_time(result.sol, fraction * final_time)
            step = active_set(system, ends, t, y, result.mc, result.free, options,
                              deadline, balanced=balanced, mc_max=mc_max,
                              max_nodes=attempt_nodes)
            step.iterations += result.iterations
            result = step
        return result

    attempts = [from_guess]
    if balanced:
        attempts.append(lambda: descend_masses(system, model, ends, final_time,
                                               options, deadline, mc_max, attempt_nodes))
    attempts += [lambda ladder=ladder: by_time_continuation(ladder)
                 for ladder in CONTINUATION_LADDERS]
    if options.max_nodes > attempt_nodes:
        attempts.append(lambda: from_guess(final_time, options.max_nodes))
    first, iterations = None, 0
    for attempt in attempts:
        result = attempt(final_time) if attempt is from_guess else attempt()
        iterations += result.iterations
        if result.status == 'success':
            result.iterations = iterations
            return result
        first = first or result
        if expired(deadline):
            break
    if expired(deadline) and first.status != 'time_budget':
        first.status = 'time_budget'
        first.message = budget_message(options, f' (first attempt: {first.message})')
    first.iterations = iterations
    return first


class _DescentFailed(Exception):
    """A fixed-mode solve of `descend_masses` failed; carries its BVPSolution."""

    def __init__(self, result):
        super().__init__(result.status)
        self.result = result


def descend_masses(system, model, ends, final_time, options, deadline, mc_max,
                   max_nodes):
    """
    Find the balanced optimum by minimising J(mc) over fixed-mode solves, then polish it.

    The fallback of the balanced mode when the simultaneous BVP does not converge from the
    initial guess (typically long, slow motions, whose best counterweights are far from those
    that suit the minimum-jerk motion): each fixed-mode solve gives J (eq. 32) and its exact
    gradient dJ/dmc = -mu(tf) (eq. 36), so L-BFGS-B with the bounds 0 <= mc <= mc_max finds
    the optimal masses; every solve starts from the previous one. The simultaneous BVP,
    started from the last solution, then settles the optimum and its active set exactly.

    Parameters
    ----------
    system : CanonicalSystem
        The canonical equations and their Jacobians.
    model : RobotModel
        The robot's dynamics, for the initial guess.
    ends : Ends
        Boundary conditions of the move (start, start velocity, goal).
    final_time : float
        Motion time tf.
    options : SolverOptions
        Tolerances and the KKT tolerance.
    deadline : float
        time.perf_counter() value after which the solve is abandoned.
    mc_max : float
        Upper counterweight bound, kg.
    max_nodes : int
        Mesh limit of each solve.

    Returns
    -------
    BVPSolution

    """
    n = system.n_cables
    t = np.linspace(0.0, final_time, options.initial_nodes)
    mc0, _ = best_counterweights(model, *reference_motion(ends, final_time, t), t, mc_max)
    # the descent only has to bring the masses near the optimum: coarser solves suffice
    coarse = replace(options, tol=max(options.tol, DESCENT_TOL))
    # the first fixed-mode solve may need the continuations of solve_balancing itself
    remaining = deadline - time.perf_counter()
    if remaining <= 0.0:
        return BVPSolution('time_budget', budget_message(options), None, mc0,
                           np.zeros(n, bool), 0, 0)
    first = solve_balancing(system, model, ends, final_time,
                            replace(coarse, time_budget=remaining), mc_fixed=mc0)
    if first.status != 'success':
        return first
    last = {'t': first.sol.x, 'y': first.sol.y, 'iterations': first.iterations}

    def J_and_gradient(mc):
        result = solve_fixed_set(system, ends, last['t'], last['y'], mc,
                                 np.zeros(n, bool), coarse, deadline, max_nodes=max_nodes)
        last['iterations'] += result.iterations
        if result.status == 'success':
            J = objective(system, result.sol.sol, mc, result.sol.x)
            last.update(t=result.sol.x, y=result.sol.y, mc=mc.copy(), J=J)
            return J, -result.sol.y[N_CORE:, -1]
        if result.status == 'time_budget' or 'mc' not in last:
            raise _DescentFailed(result)
        # A step too far for the BVP: a smooth penalty rising away from the last solved
        # masses makes the line search step back towards them.
        scale = max(last['J'], 1.0)
        d = mc - last['mc']
        return scale * (1.0 + d @ d), 2.0 * scale * d

    upper = mc_max if np.isfinite(mc_max) else None
    try:
        found = minimize(J_and_gradient, mc0, jac=True, method='L-BFGS-B',
                         bounds=[(0.0, upper)] * n,
                         options={'maxiter': DESCENT_ITERATIONS, 'gtol': options.kkt_tol})
    except _DescentFailed as failure:
        failure.result.iterations = last['iterations']
        return failure.result
    mc = np.clip(found.x, 0.0, mc_max)
    result = active_set(system, ends, last['t'], last['y'], mc,
                        (mc > 0.0) & (mc < mc_max), options, deadline, balanced=True,
                        mc_max=mc_max, max_nodes=max_nodes)
    result.iterations += last['iterations']
    return result


def solve_with_limits(robot, ends, final_time, options, deadline, J_ref, guess, *,
                      mc_fixed=None, mc_max=np.inf, delta_fraction=DELTA_FRACTION,
                      ladder=BARRIER_LADDER):
    """
    Solve the problem with the robot's limits: the exact law, by barrier continuation.

    The answer is the solution with the exact control law of the limits
    (`exact.solve_exact`): tried from the guess first, else from the first step of the
    barrier continuation, whose smooth BVPs (`limits.ConstrainedSystem` with the weight
    w = eps J_ref / tf) have a larger basin. Where the exact law does not converge from
    there either, the barrier continuation goes on along `ladder`, each step started from
    the one before; a failed step is retried from the last success through intermediate
    weights.

    Parameters
    ----------
    robot : RobotParameters
        With at least one finite limit.
    ends : Ends
        Boundary conditions of the move (start, start velocity, goal).
    final_time : float
        Motion time tf.
    options : SolverOptions
        Tolerances and mesh limits.
    deadline : float
        time.perf_counter() value at which to give up.
    J_ref : float
        Objective scale of the barrier weight, (N m)^2 s (the unconstrained J).
    guess : BVPSolution
        Solution to start from (the unconstrained optimum, or the guess from a coarse
        direct solution): ``sol.x``, ``sol.y``, ``mc``, ``free``.
    mc_fixed : ndarray, shape (n,), optional
        Fixed-mode counterweights; None: balanced mode.
    mc_max : float
        Upper counterweight bound of the balanced mode, kg.
    delta_fraction : float
        delta of the relaxed barrier relative to eps.
    ladder : tuple of float
        The eps of the steps, decreasing.

    Returns
    -------
    BVPSolution, ConstrainedSystem
        The last step and its system (the one that evaluates the continuous solution).

    """
    balanced = mc_fixed is None
    attempt_nodes = min(BARRIER_NODES, options.max_nodes)
    tf = final_time

    def system_at(eps):
        return ConstrainedSystem(robot, eps * J_ref / tf, delta_fraction * eps,
                                 final_time=tf)

    state = {'t': guess.sol.x, 'y': guess.sol.y, 'mc': guess.mc, 'free': guess.free,
             'eps': None, 'iterations': 0, 'history': [], 'best': None}

    def step(eps):
        system = system_at(eps)
        result = active_set(system, ends, state['t'], state['y'], state['mc'],
                            state['free'], options, deadline, balanced=balanced,
                            mc_max=mc_max, max_nodes=attempt_nodes)
        state['iterations'] += result.iterations
        if result.status == 'success':
            state.update(t=result.sol.x, y=result.sol.y, mc=result.mc, free=result.free,
                         eps=eps, best=(result, system))
            J = objective(system, result.sol.sol, result.mc, result.sol.x)
            state['history'].append((eps, J))
        return result, system

    def accurate():
        """Whether the last two steps show the barrier's excess in J below the target."""
        if len(state['history']) < 2:
            return state['eps'] == ladder[-1]
        (e0, J0), (e1, J1) = state['history'][-2:]
        excess = abs(J0 - J1) * e1 / (e0 - e1)      # J_eps - J_0 ~ c eps
        return excess <= BARRIER_ACCURACY * abs(J1) or state['eps'] == ladder[-1]

    # the exact law: first from the guess, else from the first barrier step
    polished = _exact_polish(robot, ends, state, options, deadline, balanced, mc_max,
                             attempt_nodes, system_at(ladder[0]))
    if polished is not None:
        return polished
    # a first step that fails is tried again with a heavier, smoother barrier
    for eps in (ladder[0], FIRST_FALLBACK_EPS):
        result, system = step(eps)
        if result.status in ('success', 'time_budget'):
            break
    if result.status == 'success':
        polished = _exact_polish(robot, ends, state, options, deadline, balanced,
                                 mc_max, attempt_nodes, system)
        if polished is not None:
            return polished
    for eps in ladder[1:]:
        if result.status != 'success' or accurate():
            break
        pending = [eps]
        for _ in range(BARRIER_BISECTIONS + 1):
            result, system = step(pending[-1])
            if result.status == 'time_budget':
                break
            if result.status == 'success':
                pending.pop()
                if not pending:
                    break
            else:
                pending.append(np.sqrt(state['eps'] * pending[-1]))
    if state['best'] is not None and accurate():
        result, system = state['best']
    elif result.status == 'success':
        result.status = 'limits'
        result.message = (f"the continuation in the limits' barrier weight stopped at "
                          f"eps = {state['eps']:.2g} before {ladder[-1]:g}")
    result.iterations = state['iterations']
    return result, system


def _exact_polish(robot, ends, state, options, deadline, balanced, mc_max, max_nodes,
                  barrier):
    """
    Solve with the exact control law from the last solution (`state`).

    Returns
    -------
    (BVPSolution, ConstrainedSystem) or None
        None when the exact law did not converge (the barrier continuation goes on).

    """
    result, system = solve_exact(robot, ends, state['t'], state['y'], state['mc'],
                                 state['free'], options, deadline, balanced=balanced,
                                 mc_max=mc_max, max_nodes=max_nodes, weight=barrier.weight,
                                 delta=barrier.delta)
    state['iterations'] += result.iterations
    result.iterations = state['iterations']
    if result.status != 'success' or not state_limits_hold(robot, result, system):
        return None
    return result, system
