"""
Physical limits inside the optimal control: the constrained control law.

A plan must keep, along the whole motion (`RobotParameters`)::

    T_min <= T_i(X, X_dot, tau, mc) <= T_max      cable tensions, eq. (15)
    |tau_i| <= tau_max_i                          motor saturation
    z >= z_min                                    the floor (a pure state constraint)

T and X_ddot are affine in tau for a given state (eqs. 15, 20), so the first two are mixed
control-state constraints, linear in the control. They enter the indirect method through a
relaxed logarithmic barrier in the running cost (Hauser and Saccon, 2006)::

    L(x, tau) = tau^T tau + w sum_k phi(g_k(x, tau))

with the normalised margins g_k >= 0 of the limits kept (`margins`) and phi(s) = -log(s)
for s >= delta, continued below delta by the quadratic with the same value, slope and
curvature at delta (so phi is C2 and finite for any s). The augmented Hamiltonian is eq.
(33) with this L::

    H = L(x, tau) + psi_1^T X_dot + psi_2^T M_t^{-1} (-J^T tau - N_t - G_t)

and the control law, in place of eq. (27), is the minimiser of H over tau: a small strictly
convex problem at every instant (its Hessian is 2 I plus a positive semidefinite barrier
term), solved by a damped Newton method vectorised over the mesh nodes (`control_law`). The
co-state and mu equations are those of eqs. (24)-(26) with this H; their Jacobians for
solve_bvp are exact, the derivative of the control following from the implicit function
theorem, d(tau)/dy = -H_tautau^{-1} H_tau,y.

As the barrier weight w goes to zero (`continuation.solve_with_limits`), the solutions
converge to the constrained optimum; a solution whose margins stay above delta is a pure
log-barrier solution, strictly inside every limit at every instant of the continuous
solution, because the torques of any sampled state come from the same control law.
"""

from functools import lru_cache

import casadi as ca
import numpy as np

from . import codegen, dynamics
from .codegen import compile_functions
from .dynamics import (cable_jacobian, cable_lengths, cable_tensions, forward_dynamics,
                       jacobian_rate, pulley_angles, robot_theta,
                       symbolic_robot)
from .model import column
from .pmp import CanonicalSystem, N_CORE, split_state

# Stand-ins for a limit that is off (its barrier weight is then zero as well): bounds so far
# away that the margins are finite and their barrier terms constant.
NO_TORQUE_LIMIT = 1e12
NO_TENSION_LIMIT = 1e9
NO_FLOOR = -1e6
# Newton iterations of the control law, its line-search halvings, and the step (relative to
# the torque scale) below which the last, full Newton step leaves an error of its square.
NEWTON_ITERATIONS = 60
LINE_SEARCH_HALVINGS = 40
NEWTON_TOL = 1e-8
# Relative rounding level of the Newton objective, below which the line search accepts.
ROUNDING = 1e-13
# Layout of the limit vector `lim` of the compiled functions, before the n torque limits:
# the barrier weight of each kind (0 for a limit that is off), the deltas, the bounds and the
# scales of the margins.
(LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z, LIM_DELTA_U, LIM_DELTA_X, LIM_T_MIN, LIM_T_MAX,
 LIM_Z_MIN, LIM_T_REF, LIM_Z_REF) = range(11)
N_LIM = 11
# Compiler flags of the limits library: its Jacobian is ~40000 instructions, which gcc -O2
# takes 85 s to compile; these take ~18 s and run 1.4x slower than -O2 (3x faster than -O0).
LIMITS_CFLAGS = ('-O1', '-fno-tree-dominator-opts', '-fno-tree-fre', '-fno-tree-pre',
                 '-fno-gcse')
# Names of the limit kinds, in the order of `LimitKinds` and of `margins`.
KIND_NAMES = ('min_tension', 'max_tension', 'max_torque', 'min_height')


def limit_kinds(robot):
    """
    Which limits of `robot` are finite: (min_tension, max_tension, max_torque, min_height).

    Returns
    -------
    tuple of bool

    """
    return (bool(np.isfinite(robot.min_tension)), bool(np.isfinite(robot.max_tension)),
            bool(np.any(np.isfinite(robot.tau_max))), bool(np.isfinite(robot.min_height)))


def relaxed_log(s, delta):
    """phi(s) = -log(s) for s >= delta, its C2 quadratic continuation below delta."""
    quadratic = 0.5 * ((s - 2.0 * delta) / delta) ** 2 - 0.5 - ca.log(delta)
    return ca.if_else(s >= delta, -ca.log(ca.fmax(s, delta)), quadratic)


def margins(y, tau, mc, robot, lim):
    """
    Normalised margins g_k of all limits (>= 0 where a limit holds) and their weights.

    Tensions are measured in units of the end effector's weight m g, torques in units of
    their limit, heights in metres: (T - T_min) / (m g), (T_max - T) / (m g),
    1 - tau / tau_max, 1 + tau / tau_max, (z - z_min) / z_ref. A limit that is off has a
    far bound and weight zero.

    Returns
    -------
    g : casadi.SX, shape (4 n + 1,)
    weights : list of casadi.SX
        Barrier weight of each margin.
    control : list of bool
        Per margin: True for a mixed (control-state) limit, False for the floor.

    """
    X, X_dot, _, _, _ = split_state(y)
    n = robot.n_cables
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    T = cable_tensions(X, X_dot, X_ddot, tau, mc, robot)
    tau_max = lim[N_LIM:N_LIM + n]
    g = ca.vertcat((T - lim[LIM_T_MIN]) / lim[LIM_T_REF], (lim[LIM_T_MAX] - T) / lim[LIM_T_REF],
                   1.0 - tau / tau_max, 1.0 + tau / tau_max,
                   (X[2] - lim[LIM_Z_MIN]) / lim[LIM_Z_REF])
    weights = ([lim[LIM_W_T_MIN]] * n + [lim[LIM_W_T_MAX]] * n + [lim[LIM_W_TAU]] * (2 * n)
               + [lim[LIM_W_Z]])
    return g, weights, [True] * (4 * n) + [False]


def augmented_hamiltonian(y, tau, mc, robot, lim):
    """H = tau^T tau + sum w_k phi(g_k) + psi_1^T X_dot + psi_2^T X_ddot (eq. 33 + barrier)."""
    X, X_dot, psi_1, psi_2, _ = split_state(y)
    g, weights, control = margins(y, tau, mc, robot, lim)
    barrier = 0.0
    for k, is_control in enumerate(control):
        delta = lim[LIM_DELTA_U] if is_control else lim[LIM_DELTA_X]
        barrier += weights[k] * relaxed_log(g[k], delta)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    return ca.sumsqr(tau) + barrier + ca.dot(psi_1, X_dot) + ca.dot(psi_2, X_ddot)


# Names of the compiled functions of `_limit_functions`.
FUNCTION_NAMES = ('affine', 'inner_jac', 'f', 'f_jac', 'trajectory', 'margins')


@lru_cache(maxsize=None)
def _limit_functions(n):
    """Compiled functions of the constrained system for n cables (loaded from the cache)."""
    files = [__file__, dynamics.__file__, codegen.__file__]
    return compile_functions(lambda: _build_limit_functions(n), f'cbp_limits_{n}',
                             cflags=LIMITS_CFLAGS, names=FUNCTION_NAMES, key_files=files)


def _build_limit_functions(n):
    robot, theta = symbolic_robot(n)
    n_y = N_CORE + n
    y, mc, tau = ca.SX.sym('y', n_y), ca.SX.sym('mc', n), ca.SX.sym('tau', n)
    lim = ca.SX.sym('lim', N_LIM + n)
    X, X_dot, _, psi_2, _ = split_state(y)
    H = augmented_hamiltonian(y, tau, mc, robot, lim)
    H_tau = ca.gradient(H, tau)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    f = ca.vertcat(X_dot, X_ddot, -ca.gradient(H, X), -ca.gradient(H, X_dot),
                   -ca.gradient(H, mc))
    J = cable_jacobian(X, robot)
    L_ddot = jacobian_rate(X, X_dot, robot) @ X_dot + J @ X_ddot
    g, _, _ = margins(y, tau, mc, robot, lim)
    args = [y, tau, mc, theta, lim]
    # g and psi_2^T X_ddot are affine in tau: g = A tau + b, d(psi_2^T X_ddot)/dtau = q
    zero = ca.DM.zeros(n)
    A = ca.jacobian(g, tau)
    q = ca.gradient(ca.dot(psi_2, X_ddot), tau)
    functions = [
        ca.Function('affine', [y, mc, theta, lim],
                    [ca.substitute(q, tau, zero), ca.substitute(A, tau, zero),
                     ca.substitute(g, tau, zero)]),
        ca.Function('inner_jac', args, [ca.jacobian(H_tau, y), ca.jacobian(H_tau, mc)]),
        ca.Function('f', args, [f]),
        ca.Function('f_jac', args, ca.cse([ca.jacobian(f, y), ca.jacobian(f, tau),
                                           ca.jacobian(f, mc)])),
        ca.Function('trajectory', args,
                    [X_ddot, tau, cable_lengths(X, robot), J @ X_dot, L_ddot,
                     pulley_angles(X, robot), cable_tensions(X, X_dot, X_ddot, tau, mc, robot)]),
        ca.Function('margins', args, [g]),
    ]
    return functions


def _relaxed_log(g, delta):
    """phi, phi' and phi'' of `relaxed_log`, elementwise (NumPy)."""
    log_branch = g >= delta
    safe = np.where(log_branch, g, 1.0)
    u = (g - 2.0 * delta) / delta
    value = np.where(log_branch, -np.log(safe), 0.5 * u ** 2 - 0.5 - np.log(delta))
    d1 = np.where(log_branch, -1.0 / safe, u / delta)
    d2 = np.where(log_branch, 1.0 / safe ** 2, 1.0 / delta ** 2)
    return value, d1, d2


def _newton(tau, q, A, b, w, delta):  # noqa: D417 (q, A, b: the terms of the formula)
    """
    Minimise tau^T tau + q^T tau + sum_k w_k phi(A tau + b)_k at every node.

    Parameters
    ----------
    tau : ndarray, shape (m, n)
        Start (one row per node).
    q : ndarray, shape (m, n)
    A : ndarray, shape (m, k, n)
    b : ndarray, shape (m, k)
    w, delta : ndarray, shape (k,)
        Barrier weight and delta of each margin.

    Returns
    -------
    ndarray, shape (m, n)

    """
    x = np.array(tau, dtype=float)
    n = q.shape[1]
    eye = 2.0 * np.eye(n)

    def value(x, A, b, q):
        g = np.einsum('mkn,mn->mk', A, x) + b
        return np.sum(x * x, axis=1) + np.sum(q * x, axis=1) + (
            _relaxed_log(g, delta)[0] @ w)

    scale = 1.0 + np.max(np.abs(q), axis=1)
    active = np.arange(x.shape[0])
    for _ in range(NEWTON_ITERATIONS):
        xa, Aa, ba, qa = x[active], A[active], b[active], q[active]
        g = np.einsum('mkn,mn->mk', Aa, xa) + ba
        phi, d1, d2 = _relaxed_log(g, delta)
        grad = 2.0 * xa + qa + np.einsum('mkn,mk->mn', Aa, w * d1)
        hess = eye + np.einsum('mkn,mk,mkl->mnl', Aa, w * d2, Aa)
        step = -np.linalg.solve(hess, grad[:, :, None])[:, :, 0]
        # Near the minimiser a full step is exact to second order: take it and stop.
        done = np.max(np.abs(step), axis=1) <= NEWTON_TOL * scale[active]
        f0 = np.sum(xa * xa, axis=1) + np.sum(qa * xa, axis=1) + phi @ w
        slope = np.sum(grad * step, axis=1)
        t = np.ones(active.size)
        todo = np.flatnonzero(~done)
        for _ in range(LINE_SEARCH_HALVINGS):
            if todo.size == 0:
                break
            trial = xa[todo] + t[todo, None] * step[todo]
            # Armijo, with an allowance for rounding once the decrease is at its level
            ok = value(trial, Aa[todo], ba[todo], qa[todo]) <= (
                f0[todo] + 1e-4 * t[todo] * slope[todo] + ROUNDING * (1.0 + np.abs(f0[todo])))
            todo = todo[~ok]
            t[todo] *= 0.5
        x[active] = xa + t[:, None] * step
        active = active[~done]
        if active.size == 0:
            break
    return x


def _batched(array, rows, m, cols):
    """Reshape a mapped CasADi output (rows, m * cols) to (m, rows, cols)."""
    return np.asarray(array).reshape(rows, m, cols).transpose(1, 0, 2)


class ConstrainedSystem:
    """
    The BVP right-hand side with the limits of a robot, for one barrier weight.

    Same interface as `CanonicalSystem` (``fun``, ``fun_jac``, ``torques``, ``trajectory``,
    ``costates_from_torques``), so the solve_bvp machinery of `bvp.py` serves both.

    Parameters
    ----------
    robot : RobotParameters
        With at least one finite limit.
    weight : float
        Barrier weight w, (N m)^2 (the running cost's unit).
    delta : float
        Margin below which the barrier of a mixed limit is quadratic.
    delta_state : float, optional
        The same for the floor (default `delta`).

    """

    def __init__(self, robot, weight, delta, delta_state=None):
        self.robot = robot
        self.n_cables = robot.n_cables
        self.n_y = N_CORE + robot.n_cables
        self.theta = robot_theta(robot)
        self.kinds = limit_kinds(robot)
        self.weight, self.delta = float(weight), float(delta)
        self.delta_state = float(delta if delta_state is None else delta_state)
        kinds = self.kinds
        tau_max = np.where(np.isfinite(robot.tau_max), robot.tau_max, NO_TORQUE_LIMIT)
        lim = np.zeros(N_LIM + self.n_cables)
        lim[[LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z]] = [self.weight * k for k in kinds]
        lim[[LIM_DELTA_U, LIM_DELTA_X]] = self.delta, self.delta_state
        lim[[LIM_T_MIN, LIM_T_MAX, LIM_Z_MIN]] = [
            robot.min_tension if kinds[0] else -NO_TENSION_LIMIT,
            robot.max_tension if kinds[1] else NO_TENSION_LIMIT,
            robot.min_height if kinds[3] else NO_FLOOR]
        lim[LIM_T_REF] = robot.mass * robot.gravity
        lim[LIM_Z_REF] = 1.0
        lim[N_LIM:] = tau_max
        self.lim = lim.reshape(-1, 1)
        n = self.n_cables
        self._w = np.array([lim[LIM_W_T_MIN]] * n + [lim[LIM_W_T_MAX]] * n
                           + [lim[LIM_W_TAU]] * (2 * n) + [lim[LIM_W_Z]])
        self._delta = np.array([self.delta] * (4 * n) + [self.delta_state])
        self._fns = _limit_functions(self.n_cables)
        self._free = CanonicalSystem(robot)
        self._warm = {}     # number of nodes -> torques of the last call (a warm start)

    def with_weight(self, weight, delta=None, delta_state=None):
        """Return the same system with another barrier weight (and deltas)."""
        return ConstrainedSystem(self.robot, weight, self.delta if delta is None else delta,
                                 self.delta_state if delta_state is None else delta_state)

    def _args(self, y, tau, mc):
        return y, tau, column(mc), self.theta, self.lim

    def control_law(self, y, mc):
        """
        Torques minimising the augmented Hamiltonian at each node, shape (n_c, m).

        The margins are affine in tau at a given state, g = A tau + b, and so is
        psi_2^T X_ddot, with gradient q: one compiled call gives q, A, b at every node, and
        a damped Newton method on tau^T tau + q^T tau + sum w_k phi(g_k), vectorised over
        the nodes in NumPy, finds the minimiser, from the torques of the last call with
        as many nodes (solve_bvp evaluates the same nodes again and again at nearby
        states) or else from the unconstrained law tau = -q / 2 (eq. 27). The function is
        strictly convex in tau, so the minimiser is unique, a smooth function of y, and the
        start changes the result only below the tolerance.
        """
        m = y.shape[1]
        q, A, b = self._affine(y, mc)
        tau = self._warm[m].copy() if m in self._warm else -0.5 * q
        tau = _newton(tau, q, A, b, self._w, self._delta)
        self._warm[m] = tau
        return tau.T

    def _affine(self, y, mc):
        """Return q (m, n), A (m, k, n), b (m, k): the margins g = A tau + b at states y."""
        n, m = self.n_cables, y.shape[1]
        q, A, b = self._fns['affine'](y, column(mc), self.theta, self.lim)
        k = self._w.size
        return np.asarray(q).T, _batched(A, k, m, n), np.asarray(b).T

    def _hessian(self, y, tau, mc):
        """H_tautau at the torques tau (n_c, m), shape (m, n_c, n_c)."""
        _, A, b = self._affine(y, mc)
        g = np.einsum('mkn,nm->mk', A, tau) + b
        _, _, d2 = _relaxed_log(g, self._delta)
        return 2.0 * np.eye(self.n_cables) + np.einsum('mkn,mk,mkl->mnl', A, self._w * d2, A)

    def fun(self, y, mc):
        """f(y, mc) with the constrained control law, shape (n_y, m)."""
        tau = self.control_law(y, mc)
        return np.array(self._fns['f'](*self._args(y, tau, mc)))

    def fun_jac(self, y, mc):
        """df_dy, shape (n_y, n_y, m), and df_dmc, shape (n_y, n_c, m), exact."""
        n, n_y, m = self.n_cables, self.n_y, y.shape[1]
        tau = self.control_law(y, mc)
        args = self._args(y, tau, mc)
        H_tt = self._hessian(y, tau, mc)
        H_ty, H_tm = self._fns['inner_jac'](*args)
        f_y, f_tau, f_mc = self._fns['f_jac'](*args)
        # d(tau)/d(y, mc) = -H_tautau^{-1} [H_tau,y, H_tau,mc] (implicit function theorem)
        dtau = -np.linalg.solve(H_tt, np.concatenate([_batched(H_ty, n, m, n_y),
                                                      _batched(H_tm, n, m, n)], axis=2))
        f_tau = _batched(f_tau, n_y, m, n)
        df_dy = _batched(f_y, n_y, m, n_y) + f_tau @ dtau[:, :, :n_y]
        df_dmc = _batched(f_mc, n_y, m, n) + f_tau @ dtau[:, :, n_y:]
        return df_dy.transpose(1, 2, 0), df_dmc.transpose(1, 2, 0)

    def torques(self, y, mc):
        """Torques of the constrained control law, shape (n_c, m)."""
        return self.control_law(y, mc)

    def costates_from_torques(self, X, tau, mc):
        """psi_2 of the unconstrained law that gives `tau` (a guess), shape (3, m)."""
        return self._free.costates_from_torques(X, tau, mc)

    def trajectory(self, y, mc):
        """X_ddot, tau, L, L_dot, L_ddot, beta, T at states y, as `CanonicalSystem`."""
        tau = self.control_law(y, mc)
        return tuple(np.array(v) for v in self._fns['trajectory'](*self._args(y, tau, mc)))

    def margins(self, y, mc):
        """Normalised margins g_k at states y, shape (4 n + 1, m) (see `margins`)."""
        tau = self.control_law(y, mc)
        return np.array(self._fns['margins'](*self._args(y, tau, mc)))
