"""
The two-point boundary value problem of optimal balancing and its solution, eqs. (28)-(37).

Pipeline, in order: `boundary_conditions` and `bc_jacobian` (eqs. 29, 37),
`solve_fixed_set` (one ``scipy.integrate.solve_bvp`` run with some counterweights free and
the others held) and `active_set` (0 <= mc_i <= mc_max with a KKT check from mu(tf)). The
guess is built in `guess.py`, the attempts and continuations are in `continuation.py`.

Failures are reported as a status word and a message, never raised.
"""

from dataclasses import dataclass
import os

import numpy as np
from scipy.integrate import solve_bvp
from scipy.interpolate import PPoly

from .pmp import N_CORE
from ..deadline import expired

# Smallest row scale of the co-states and mu (state_scale).
SCALE_FLOOR = 1e-6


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
    balance_tolerance : float
        Balanced mode: a plan whose certified gap J / J_unb (J >= 0 for every set of
        counterweights, so no balancing is better by more than J, as a fraction of the
        unbalanced effort J_unb) is at most this is a success even where the minimality
        checks did not finish; 0 switches the shortcut off.

    """

    tol: float = 1e-4
    bc_tol: float = 1e-8
    max_nodes: int = 3000
    initial_nodes: int = 31
    time_budget: float = 2.0
    kkt_tol: float = 1e-6
    max_active_set_iterations: int = 8
    exact_jacobians: bool = True
    balance_tolerance: float = 1e-3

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
        if self.initial_nodes > self.max_nodes:
            raise ValueError(f'initial_nodes ({self.initial_nodes}) must not exceed max_nodes '
                             f'({self.max_nodes})')
        value = float(self.balance_tolerance)
        if not np.isfinite(value) or value < 0.0:
            raise ValueError(f'balance_tolerance must be finite and >= 0, got {value}')
        object.__setattr__(self, 'balance_tolerance', value)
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


def boundary_conditions(ya, yb, ends, free):
    """
    Residuals of eqs. (29) and (37): the ends of the move, mu(0) = 0, mu_free(tf) = 0.

    X(0) = start, X_dot(0) = start_velocity (the paper: 0), X(tf) = goal, X_dot(tf) = 0.

    Returns
    -------
    ndarray, shape (12 + n + k,) with k = free.sum()

    """
    return np.concatenate([ya[0:3] - ends.start, ya[3:6] - ends.start_velocity,
                           yb[0:3] - ends.goal, yb[3:6],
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


def solve_fixed_set(system, ends, t, y, mc, free, options, deadline, max_nodes=None):
    """
    Solve the BVP once with mc[free] unknown and mc[~free] held at their values.

    Parameters
    ----------
    system : CanonicalSystem
        The canonical equations and their Jacobians.
    ends : Ends
        Boundary conditions of the move (start, start velocity, goal).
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
        if expired(deadline):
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
        return boundary_conditions(S * ya, S * yb, ends, free) / bc_rows

    def bc_jac(ya, yb, p=None):
        return dbc if k else dbc[:2]

    try:
        with np.errstate(all='ignore'):
            exact = options.exact_jacobians
            sol = solve_bvp(fun, bc, t, y / S_col, p=mc[free] if k else None,
                            fun_jac=fun_jac if exact else None,
                            bc_jac=bc_jac if exact else None, tol=options.tol,
                            bc_tol=options.bc_tol,
                            max_nodes=max_nodes or options.max_nodes,
                            verbose=int(os.environ.get('CABLE_BALANCE_PLANNER_BVP_VERBOSE',
                                                       '0')))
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


def mass_kkt(mc, dJ_dmc, mc_max, tol):
    """
    Whether each counterweight satisfies the KKT conditions of 0 <= mc_i <= mc_max.

    At the lower bound J must not decrease inwards (dJ/dmc_i >= -tol), at the upper bound
    dJ/dmc_i <= tol, between them |dJ/dmc_i| <= tol (eq. 36: dJ/dmc = -mu(tf)).

    Returns
    -------
    ndarray of bool, shape (n,)

    """
    low, high = mc <= 0.0, mc >= mc_max
    return (~(low & (dJ_dmc < -tol)) & ~(high & (dJ_dmc > tol))
            & (low | high | (np.abs(dJ_dmc) <= tol)))


def active_set(system, ends, t, y, mc, free, options, deadline, *, balanced,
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
        result = solve_fixed_set(system, ends, t, y, mc, free, options, deadline,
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
        at_bound = (mc <= 0.0) | (mc >= mc_max)
        wrong = ~free & at_bound & ~mass_kkt(mc, dJ_dmc, mc_max, options.kkt_tol)
        if not wrong.any():
            return result
        free[np.argmax(np.where(wrong, np.abs(dJ_dmc), -1.0))] = True
    result.status = 'active_set'
    result.message = (f'the counterweight active set did not settle within '
                      f'{options.max_active_set_iterations} solves')
    return result
