"""
The two-point boundary value problem of optimal balancing and its solution, eqs. (28)-(37).

Pipeline, in order: `minimum_jerk` and `initial_guess` (a motion, torques by inverse
dynamics, co-states through the inverse control law, the best counterweights for that
motion), `boundary_conditions` and `bc_jacobian` (eqs. 29, 37), `solve_fixed_set` (one
``scipy.integrate.solve_bvp`` run with some counterweights free and the others held),
`active_set` (0 <= mc_i <= mc_max with a KKT check from mu(tf)), and `solve_balancing`
(the attempts: from the guess, `descend_masses`, continuations in the motion time).

Failures are reported as a status word and a message, never raised.
"""

from dataclasses import dataclass, replace
import time

import numpy as np
from scipy.integrate import solve_bvp
from scipy.interpolate import PPoly
from scipy.optimize import lsq_linear, minimize

from .pmp import N_CORE
from .result import objective

# Mesh limit of each attempt before the last: a solve that needs more nodes than this has
# usually lost its way, and a continuation finds the solution faster.
ATTEMPT_NODES = 600
# Largest number of L-BFGS-B iterations of `descend_masses`, and the solve_bvp tolerance of
# its fixed-mode solves (the final simultaneous solve uses options.tol).
DESCENT_ITERATIONS = 40
DESCENT_TOL = 1e-3
# Smallest row scale of the co-states and mu (state_scale).
SCALE_FLOOR = 1e-6
# Motion-time continuations tried in turn when the direct attempt fails: fractions of tf.
CONTINUATION_LADDERS = ((0.5, 0.75, 1.0), (0.7, 0.85, 1.0), (1.3, 1.15, 1.0))


@dataclass(frozen=True)
class SolverOptions:
    """
    Tuning of the indirect solver.

    Attributes
    ----------
    tol : float
        solve_bvp tolerance on the relative collocation residual.
    bc_tol : float
        solve_bvp tolerance on the boundary-condition residuals.
    max_nodes : int
        Largest mesh solve_bvp may grow to.
    initial_nodes : int
        Nodes of the uniform initial mesh.
    time_budget : float
        Wall-clock seconds after which a solve gives up with status ``time_budget``.
    kkt_tol : float
        Tolerance on the sensitivity dJ/dmc_i, (N m)^2 s / kg, in the active-set KKT check.
    max_active_set_iterations : int
        Largest number of BVP solves of the active set loop.
    exact_jacobians : bool
        Give solve_bvp the exact Jacobians (default). False lets SciPy estimate them by
        finite differences: slower, for benchmarks and diagnosis only.

    """

    tol: float = 1e-4
    bc_tol: float = 1e-8
    max_nodes: int = 3000
    initial_nodes: int = 31
    time_budget: float = 2.0
    kkt_tol: float = 1e-6
    max_active_set_iterations: int = 8
    exact_jacobians: bool = True

    def __post_init__(self):
        for name in ('tol', 'bc_tol', 'time_budget', 'kkt_tol'):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {value}')
            object.__setattr__(self, name, value)
        for name, low in (('max_nodes', 10), ('initial_nodes', 3),
                          ('max_active_set_iterations', 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f'{name} must be an integer >= {low}, got {value}')
            object.__setattr__(self, name, int(value))
        if not isinstance(self.exact_jacobians, bool):
            raise ValueError('exact_jacobians must be True or False, got '
                             f'{self.exact_jacobians!r}')


@dataclass
class BVPSolution:
    """Outcome of one solve: the solve_bvp result and the counterweights it used."""

    status: str
    message: str
    sol: object            # scipy's BVPResult (None when solve_bvp never returned)
    mc: np.ndarray         # (n,) counterweights, kg
    free: np.ndarray       # (n,) bool, True where mc_i was a BVP parameter
    iterations: int
    nodes: int


def budget_message(options, detail=''):
    """Return the message of a solve that ran out of its time budget."""
    return f'no convergence within the time budget of {options.time_budget:g} s{detail}'


class _BudgetExceeded(Exception):
    """Raised inside the BVP right-hand side when the time budget is spent."""


def minimum_jerk(start, goal, final_time, t):
    """
    Minimum-jerk motion between rest points, the motion of the initial guess.

    Parameters
    ----------
    start, goal : ndarray, shape (3,)
        Rest positions at t = 0 and t = final_time.
    final_time : float
        Motion time tf.
    t : ndarray, shape (m,)
        Times in [0, tf].

    Returns
    -------
    X, X_dot, X_ddot : ndarray, shape (3, m)

    """
    s = t / final_time
    d = (np.asarray(goal) - np.asarray(start))[:, None]
    X = start[:, None] + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    X_dot = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / final_time
    X_ddot = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / final_time ** 2
    return X, X_dot, X_ddot


def best_counterweights(model, X, X_dot, X_ddot, t, mc_max):
    """
    Counterweights minimising J for a given motion, within 0 <= mc <= mc_max.

    The inverse-dynamics torques are affine in mc, so J(mc) is a quadratic and its bounded
    minimum a linear least-squares problem (trapezoidal weights on the nodes t).

    Returns
    -------
    mc : ndarray, shape (n,)
    at_bound : ndarray of bool, shape (n,)

    """
    n = model.robot.n_cables
    tau0 = model.inverse_dynamics(X, X_dot, X_ddot, np.zeros(n))
    dtau_dmc = model.inverse_dynamics_mc(X, X_dot, X_ddot, np.zeros(n))
    w = np.sqrt(np.gradient(t))
    A = (dtau_dmc * w).transpose(2, 0, 1).reshape(-1, n)
    b = -(tau0 * w).T.reshape(-1)
    upper = np.full(n, mc_max)
    res = lsq_linear(A, b, bounds=(np.zeros(n), upper), method='bvls')
    return res.x, res.active_mask != 0


def initial_guess(system, model, start, goal, final_time, mc, t):
    """
    Build the initial guess of y on the mesh t from the minimum-jerk motion.

    Torques come from inverse dynamics, psi_2 from the inverse control law
    psi_2 = 2 M_t (J^T J)^{-1} J^T tau (eq. 27), psi_1 from the psi_2 equation
    psi_2' = -dH/dX_dot (eq. 25) and mu by integrating mu' = -dH/dmc from mu(0) = 0.

    Returns
    -------
    ndarray, shape (12 + n, m)

    """
    X, X_dot, X_ddot = minimum_jerk(start, goal, final_time, t)
    tau = model.inverse_dynamics(X, X_dot, X_ddot, mc)
    psi_2 = system.costates_from_torques(X, tau, mc)
    y = np.zeros((system.n_y, t.size))
    y[0:3], y[3:6], y[9:12] = X, X_dot, psi_2
    f = system.fun(y, mc)          # psi_1 = 0 here: f[9:12] = -d(psi_2^T X_ddot)/dX_dot
    y[6:9] = f[9:12] - np.gradient(psi_2, t, axis=1, edge_order=2)
    f = system.fun(y, mc)
    mu_dot = f[N_CORE:]
    y[N_CORE:, 1:] = np.cumsum(0.5 * (mu_dot[:, 1:] + mu_dot[:, :-1]) * np.diff(t), axis=1)
    return y


def boundary_conditions(ya, yb, start, goal, free):
    """
    Residuals of eqs. (29) and (37): rest at start and goal, mu(0) = 0, mu_free(tf) = 0.

    Returns
    -------
    ndarray, shape (12 + n + k,) with k = free.sum()

    """
    return np.concatenate([ya[0:3] - start, ya[3:6], yb[0:3] - goal, yb[3:6],
                           ya[N_CORE:], yb[N_CORE:][free]])


def bc_jacobian(n_y, free):
    """Constant Jacobians dbc_dya, dbc_dyb (n_y + k, n_y) and dbc_dp (n_y + k, k)."""
    n_c, k = free.size, int(free.sum())
    dbc_dya = np.zeros((n_y + k, n_y))
    dbc_dyb = np.zeros((n_y + k, n_y))
    dbc_dya[0:6, 0:6] = np.eye(6)
    dbc_dyb[6:12, 0:6] = np.eye(6)
    dbc_dya[12:12 + n_c, N_CORE:] = np.eye(n_c)
    dbc_dyb[12 + n_c:, N_CORE:] = np.eye(n_c)[free]
    return dbc_dya, dbc_dyb, np.zeros((n_y + k, k))


def state_scale(y):
    """
    Return the scale of each row of y: 1 for X and X_dot, the guess's magnitude otherwise.

    The BVP is solved for y / scale, so that solve_bvp's tolerance on the residual relative
    to 1 + |f| is relative for the co-states and mu too, whose magnitudes follow the torques
    (small for a well-balanced motion).

    Parameters
    ----------
    y : ndarray, shape (12 + n, m)
        Guess or previous solution.

    Returns
    -------
    ndarray, shape (12 + n,)

    """
    S = np.ones(y.shape[0])
    for rows in (slice(6, 9), slice(9, 12), slice(N_CORE, None)):
        S[rows] = max(np.max(np.abs(y[rows])), SCALE_FLOOR)
    return S


def solve_fixed_set(system, start, goal, t, y, mc, free, options, deadline, max_nodes=None):
    """
    Solve the BVP once with mc[free] unknown and mc[~free] held at their values.

    Parameters
    ----------
    system : CanonicalSystem
        The canonical equations and their Jacobians.
    start, goal : ndarray, shape (3,)
        Rest positions at the ends of the motion.
    t : ndarray, shape (m,)
        Initial mesh on [0, tf].
    y : ndarray, shape (12 + n, m)
        Initial guess.
    mc : ndarray, shape (n,)
        Counterweights: initial values of the free ones, fixed values of the others.
    free : ndarray of bool, shape (n,)
        True where mc_i is an unknown parameter of the BVP.
    options : SolverOptions
        Tolerances and mesh limits.
    deadline : float
        time.perf_counter() value after which the solve is abandoned.
    max_nodes : int, optional
        Mesh limit of this solve; default ``options.max_nodes``.

    Returns
    -------
    BVPSolution

    """
    mc = np.array(mc, dtype=float)
    free = np.asarray(free, dtype=bool)
    k = int(free.sum())
    S = state_scale(y)
    S_col, S_row = S[:, None], S[:, None, None]
    # BC rows of mu in units of their scale: mu(tf) = 0 then means dJ/dmc = 0 relative to J
    bc_rows = np.concatenate([np.ones(12), S[N_CORE:], S[N_CORE:][free]])

    def full_mc(p):
        out = mc.copy()
        if k:
            out[free] = p
        return out

    def check_deadline():
        if time.perf_counter() > deadline:
            raise _BudgetExceeded

    def fun(x, y, p=None):
        check_deadline()
        return system.fun(S_col * y, full_mc(p)) / S_col

    def fun_jac(x, y, p=None):
        check_deadline()
        df_dy, df_dmc = system.fun_jac(S_col * y, full_mc(p))
        df_dy = df_dy * S[None, :, None] / S_row
        return (df_dy, df_dmc[:, free] / S_row) if k else df_dy

    dbc = [d * S / bc_rows[:, None] for d in bc_jacobian(system.n_y, free)[:2]]
    dbc.append(np.zeros((system.n_y + k, k)))

    def bc(ya, yb, p=None):
        return boundary_conditions(S * ya, S * yb, start, goal, free) / bc_rows

    def bc_jac(ya, yb, p=None):
        return dbc if k else dbc[:2]

    try:
        with np.errstate(all='ignore'):
            exact = options.exact_jacobians
            sol = solve_bvp(fun, bc, t, y / S_col, p=mc[free] if k else None,
                            fun_jac=fun_jac if exact else None,
                            bc_jac=bc_jac if exact else None, tol=options.tol,
                            bc_tol=options.bc_tol,
                            max_nodes=max_nodes or options.max_nodes)
    except _BudgetExceeded:
        return BVPSolution('time_budget', budget_message(options), None, mc, free, 0, 0)
    mc_out = full_mc(sol.p if k else None)
    sol.y, sol.yp = S_col * sol.y, S_col * sol.yp
    # the spline of the scaled solution, scaled back (PPoly stores c as (4, m - 1, n) for
    # axis=1 and takes it as (n, 4, m - 1))
    sol.sol = PPoly(sol.sol.c.transpose(2, 0, 1) * S[:, None, None], sol.sol.x,
                    extrapolate=True, axis=1)
    if sol.status == 0 and not (np.all(np.isfinite(sol.y)) and np.all(np.isfinite(mc_out))):
        return BVPSolution('diverged', 'the solution is not finite', sol, mc_out, free,
                           sol.niter, sol.x.size)
    status = {0: 'success', 1: 'max_nodes', 2: 'singular_jacobian',
              3: 'boundary_conditions'}[sol.status]
    return BVPSolution(status, sol.message, sol, mc_out, free, sol.niter, sol.x.size)


def active_set(system, start, goal, t, y, mc, free, options, deadline, *, balanced,
               mc_max=np.inf, max_nodes=None):
    """
    Solve the BVP from a guess and, in balanced mode, settle the counterweight bounds.

    Balanced mode is a primal active set over 0 <= mc_i <= mc_max: a free mass that leaves
    its interval is held at the bound it crossed; a held mass is freed again when the KKT
    condition fails, read from the sensitivity dJ/dmc_i = -mu_i(tf) (eq. 36 with
    mu_i(0) = 0): at the lower bound J must not decrease inwards (dJ/dmc_i >= -kkt_tol), at
    the upper bound dJ/dmc_i <= kkt_tol.

    Returns
    -------
    BVPSolution

    """
    free = np.asarray(free, dtype=bool).copy()
    iterations = 0
    for _ in range(options.max_active_set_iterations if balanced else 1):
        result = solve_fixed_set(system, start, goal, t, y, mc, free, options, deadline,
                                 max_nodes=max_nodes)
        iterations += result.iterations
        result.iterations = iterations
        if result.status != 'success' or not balanced:
            return result
        mc, t, y = result.mc, result.sol.x, result.sol.y
        low, high = free & (mc < 0.0), free & (mc > mc_max)
        if low.any() or high.any():
            mc = np.clip(mc, 0.0, mc_max)
            free = free & ~low & ~high
            continue
        dJ_dmc = -y[N_CORE:, -1]
        wrong = ~free & (((mc <= 0.0) & (dJ_dmc < -options.kkt_tol))
                         | ((mc >= mc_max) & (dJ_dmc > options.kkt_tol)))
        if not wrong.any():
            return result
        free[np.argmax(np.where(wrong, np.abs(dJ_dmc), -1.0))] = True
    result.status = 'active_set'
    result.message = (f'the counterweight active set did not settle within '
                      f'{options.max_active_set_iterations} solves')
    return result


def rescale_time(sol, final_time):
    """
    Stretch a solution of another motion time to `final_time`: a continuation guess.

    Positions and co-states keep their values at equal fractions of the motion; velocities
    scale with the inverse of the time.

    Returns
    -------
    t : ndarray, shape (m,)
    y : ndarray, shape (12 + n, m)

    """
    ratio = sol.x[-1] / final_time
    y = sol.y.copy()
    y[3:6] *= ratio
    return sol.x / ratio, y


def solve_balancing(system, model, start, goal, final_time, options, *, mc_fixed=None,
                    mc_max=np.inf):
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
    start, goal : ndarray, shape (3,)
        Rest positions at the ends of the motion.
    final_time : float
        Motion time tf.
    options : SolverOptions
        Tolerances, mesh limits and the time budget.
    mc_fixed : ndarray, shape (n,), optional
        Counterweights held fixed (fixed mode). None: balanced mode, 0 <= mc <= mc_max.
    mc_max : float
        Upper counterweight bound of the balanced mode, kg.

    Returns
    -------
    BVPSolution
        Of the successful or, on failure, the first attempt; ``status`` is 'success' only if
        the BVP converged and, in balanced mode, the active set satisfies the KKT conditions.

    """
    deadline = time.perf_counter() + options.time_budget
    balanced = mc_fixed is None
    attempt_nodes = min(ATTEMPT_NODES, options.max_nodes)

    def from_guess(tf, max_nodes=attempt_nodes):
        t = np.linspace(0.0, tf, options.initial_nodes)
        if balanced:
            mc, at_bound = best_counterweights(model, *minimum_jerk(start, goal, tf, t), t,
                                               mc_max)
        else:
            mc, at_bound = np.asarray(mc_fixed, dtype=float), np.ones(system.n_cables, bool)
        y = initial_guess(system, model, start, goal, tf, mc, t)
        return active_set(system, start, goal, t, y, mc, ~at_bound, options, deadline,
                          balanced=balanced, mc_max=mc_max, max_nodes=max_nodes)

    def by_time_continuation(ladder):
        result = from_guess(ladder[0] * final_time)
        for fraction in ladder[1:]:
            if result.status != 'success':
                break
            t, y = rescale_time(result.sol, fraction * final_time)
            step = active_set(system, start, goal, t, y, result.mc, result.free, options,
                              deadline, balanced=balanced, mc_max=mc_max,
                              max_nodes=attempt_nodes)
            step.iterations += result.iterations
            result = step
        return result

    attempts = [from_guess]
    if balanced:
        attempts.append(lambda: descend_masses(system, model, start, goal, final_time,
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
        if time.perf_counter() > deadline:
            break
    if time.perf_counter() > deadline and first.status != 'time_budget':
        first.status = 'time_budget'
        first.message = budget_message(options, f' (first attempt: {first.message})')
    first.iterations = iterations
    return first


class _DescentFailed(Exception):
    """A fixed-mode solve of `descend_masses` failed; carries its BVPSolution."""

    def __init__(self, result):
        super().__init__(result.status)
        self.result = result


def descend_masses(system, model, start, goal, final_time, options, deadline, mc_max,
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
    start, goal : ndarray, shape (3,)
        Rest positions at the ends of the motion.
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
    mc0, _ = best_counterweights(model, *minimum_jerk(start, goal, final_time, t), t, mc_max)
    # the descent only has to bring the masses near the optimum: coarser solves suffice
    coarse = replace(options, tol=max(options.tol, DESCENT_TOL))
    # the first fixed-mode solve may need the continuations of solve_balancing itself
    remaining = deadline - time.perf_counter()
    if remaining <= 0.0:
        return BVPSolution('time_budget', budget_message(options), None, mc0,
                           np.zeros(n, bool), 0, 0)
    first = solve_balancing(system, model, start, goal, final_time,
                            replace(coarse, time_budget=remaining), mc_fixed=mc0)
    if first.status != 'success':
        return first
    last = {'t': first.sol.x, 'y': first.sol.y, 'iterations': first.iterations}

    def J_and_gradient(mc):
        result = solve_fixed_set(system, start, goal, last['t'], last['y'], mc,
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
    result = active_set(system, start, goal, last['t'], last['y'], mc,
                        (mc > 0.0) & (mc < mc_max), options, deadline, balanced=True,
                        mc_max=mc_max, max_nodes=max_nodes)
    result.iterations += last['iterations']
    return result
