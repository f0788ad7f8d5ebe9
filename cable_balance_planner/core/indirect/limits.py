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

from collections import OrderedDict
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca
import numpy as np

from .law import compiled_law
from .pdas import pdas, resolve_singular, solve_batched, working_set_matrix
from .pmp import CanonicalSystem, N_CORE, split_state
from ..model import codegen, dynamics
from ..model.batch import BatchedFunction
from ..model.codegen import compile_functions
from ..model.dynamics import (cable_jacobian, cable_lengths, cable_tensions, forward_dynamics,
                              jacobian_rate, pulley_angles, robot_theta,
                              symbolic_robot)
from ..model.robot_model import column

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
# Numbers of nodes whose last law `ConstrainedSystem` keeps (nodes, midpoints, samples).
LAW_CACHE = 4
# Layout of the limit vector `lim` of the compiled functions, before the n torque limits:
# the barrier weight of each kind (0 for a limit that is off), the deltas, the bounds and the
# scales of the margins.
(LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z, LIM_DELTA_U, LIM_DELTA_X, LIM_T_MIN, LIM_T_MAX,
 LIM_Z_MIN, LIM_T_REF, LIM_Z_REF, LIM_OMEGA) = range(12)
N_LIM = 12
# omega of the exact law's floor, 1/s: z_ddot + 2 omega z_dot + omega^2 (z - z_min) >= 0
# (`margins`) keeps z >= z_min and differs from it only while the end effector approaches
# the floor faster than omega times its height. omega = FLOOR_OMEGA_TF / tf, at most
# FLOOR_OMEGA_MAX: J within 1e-5 of the direct method with the plain bound z >= z_min on
# the tests' diving task (tf 5.1 s: 8e-7), 3e-6 above omega = 400 / tf on slow dives of
# 10-20 s, whose first solve from a coarse guess then needs 300-1000 nodes or fails.
FLOOR_OMEGA_TF = 200.0
FLOOR_OMEGA_MAX = 40.0
# Names of the limit kinds, in the order of `LimitKinds` and of `margins`.
KIND_NAMES = ('min_tension', 'max_tension', 'max_torque', 'min_height')


def floor_omega(final_time):
    """Return omega of the floor's mixed form for a motion of `final_time` s, 1/s."""
    return float(min(FLOOR_OMEGA_TF / final_time, FLOOR_OMEGA_MAX))


def limit_kinds(robot):
    """
    Which limits of `robot` are finite: (min_tension, max_tension, max_torque, min_height).

    Returns
    -------
    tuple of bool

    """
    return (bool(np.isfinite(robot.min_tension)), bool(np.isfinite(robot.max_tension)),
            bool(np.any(np.isfinite(robot.tau_max))), bool(np.isfinite(robot.min_height)))


def margins(y, tau, mc, robot, lim):
    """
    Normalised margins g_k of all limits, >= 0 where a limit holds.

    Tensions are measured in units of the end effector's weight m g, torques in units of
    their limit, heights in metres: (T - T_min) / (m g), (T_max - T) / (m g),
    1 - tau / tau_max, 1 + tau / tau_max, (z - z_min) / z_ref. A limit that is off has a
    far bound (and weight zero). The first 4 n are mixed (control-state) limits; then the
    floor, a pure state constraint (for the barrier law), and the floor as the mixed
    constraint of second order that the exact law keeps instead::

        h = (z - z_min) / z_ref,   h_ddot + 2 omega h_dot + omega^2 h >= 0   (/ omega^2)

    With e = h_dot + omega h it reads e_dot + omega e >= 0: from a start at rest above the
    floor (e(0) >= 0, h(0) >= 0), e and then h stay >= 0 at every instant. z_ddot is
    affine in tau, so the exact law treats it like the tension limits: no junction
    conditions of a pure state constraint, no barrier.

    Returns
    -------
    casadi.SX, shape (4 n + 2,)

    """
    X, X_dot, _, _, _ = split_state(y)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    T = cable_tensions(X, X_dot, X_ddot, tau, mc, robot)
    tau_max = lim[N_LIM:N_LIM + robot.n_cables]
    omega = lim[LIM_OMEGA]
    h = (X[2] - lim[LIM_Z_MIN]) / lim[LIM_Z_REF]
    return ca.vertcat((T - lim[LIM_T_MIN]) / lim[LIM_T_REF],
                      (lim[LIM_T_MAX] - T) / lim[LIM_T_REF],
                      1.0 - tau / tau_max, 1.0 + tau / tau_max, h,
                      h + (2.0 * X_dot[2] / omega + X_ddot[2] / omega ** 2) / lim[LIM_Z_REF])


def augmented_hamiltonian(y, tau, lam, mc, robot, lim):
    """
    H = tau^T tau + psi_1^T X_dot + psi_2^T X_ddot - lam^T g: eq. (33) with the limits.

    lam >= 0 are the multipliers of the margins g >= 0: those of the constrained
    minimisation of H over tau (the exact law, `pdas.pdas`), or lam_k = -w phi'(g_k) of the
    barrier w sum phi(g_k) in the running cost (the barrier law, `_newton`), whose
    gradients in the state are the same terms.
    """
    X, X_dot, psi_1, psi_2, _ = split_state(y)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    return (ca.sumsqr(tau) + ca.dot(psi_1, X_dot) + ca.dot(psi_2, X_ddot)
            - ca.dot(lam, margins(y, tau, mc, robot, lim)))


# Names of the compiled functions of `_limit_functions`.
FUNCTION_NAMES = ('affine', 'kkt_jac', 'f', 'f_jac', 'f_jac_rest', 'trajectory')


def load_law(n):
    """Load (building it into the compile cache if needed) the compiled exact law of n cables."""
    return compiled_law(n, _build_law_functions, __file__)


@lru_cache(maxsize=None)
def _limit_functions(n):
    """Compiled functions of the constrained system for n cables (loaded from the cache)."""
    files = [__file__, dynamics.__file__, codegen.__file__]
    return compile_functions(lambda: _build_limit_functions(n), f'cbp_limits_{n}',
                             names=FUNCTION_NAMES, key_files=files)


def _limit_expressions(n):
    """Return the inputs and expressions of the constrained system for n cables (SX)."""
    robot, theta = symbolic_robot(n)
    n_y = N_CORE + n
    y, mc, tau = ca.SX.sym('y', n_y), ca.SX.sym('mc', n), ca.SX.sym('tau', n)
    lam, lim = ca.SX.sym('lam', 4 * n + 2), ca.SX.sym('lim', N_LIM + n)
    X, X_dot, _, psi_2, _ = split_state(y)
    H = augmented_hamiltonian(y, tau, lam, mc, robot, lim)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    g = margins(y, tau, mc, robot, lim)
    # g and psi_2^T X_ddot are affine in tau: g = A tau + b, d(psi_2^T X_ddot)/dtau = q
    zero = ca.DM.zeros(n)
    A = ca.jacobian(g, tau)
    q = ca.gradient(ca.dot(psi_2, X_ddot), tau)
    return SimpleNamespace(
        robot=robot, theta=theta, y=y, mc=mc, tau=tau, lam=lam, lim=lim, H=H, g=g,
        X_ddot=X_ddot, args=[y, tau, lam, mc, theta, lim],
        affine=[ca.substitute(q, tau, zero), ca.substitute(A, tau, zero),
                ca.substitute(g, tau, zero)],
        f=ca.vertcat(X_dot, X_ddot, -ca.gradient(H, X), -ca.gradient(H, X_dot),
                     -ca.gradient(H, mc)))


def _build_limit_functions(n):
    e = _limit_expressions(n)
    X, X_dot, _, _, _ = split_state(e.y)
    H_tau = ca.gradient(e.H, e.tau)
    J = cable_jacobian(X, e.robot)
    L_ddot = jacobian_rate(X, X_dot, e.robot) @ X_dot + J @ e.X_ddot
    functions = [
        ca.Function('affine', [e.y, e.mc, e.theta, e.lim], e.affine),
        # H_tau = 2 tau + q - A^T lam and g at fixed (tau, lam): their state derivatives
        ca.Function('kkt_jac', e.args, ca.cse([ca.jacobian(H_tau, e.y),
                                               ca.jacobian(H_tau, e.mc),
                                               ca.jacobian(e.g, e.y), ca.jacobian(e.g, e.mc)])),
        ca.Function('f', e.args, [e.f]),
        # the Jacobian of f in two functions, two translation units that compile at once
        # (24.7k and 18.5k instructions; one would be 43k, 25 s of CPU at -O1)
        ca.Function('f_jac', e.args, [ca.jacobian(e.f, e.y)]),
        ca.Function('f_jac_rest', e.args, [ca.jacobian(e.f, e.tau), ca.jacobian(e.f, e.lam),
                                           ca.jacobian(e.f, e.mc)]),
        ca.Function('trajectory', e.args,
                    [e.X_ddot, e.tau, cable_lengths(X, e.robot), J @ X_dot, L_ddot,
                     pulley_angles(X, e.robot),
                     cable_tensions(X, X_dot, e.X_ddot, e.tau, e.mc, e.robot)]),
    ]
    return functions


def _build_law_functions(n):
    """Return the one-node functions that `law.c` calls: the affine terms and f."""
    e = _limit_expressions(n)
    return [ca.Function('cbp_law_affine', [e.y, e.mc, e.theta, e.lim], e.affine),
            ca.Function('cbp_law_f', e.args, [e.f])]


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


def _exact_law_derivatives(A, active, K, G, k_all, rows):
    """
    d(tau) and d(lam) of the exact law on its active arcs, from the KKT system of W.

    2 d(tau) - A_W^T d(lam_W) = -K and A_W d(tau) = -G_W give d(tau) = (-K + A_W^T
    d(lam_W)) / 2 with (A_W A_W^T / 2) d(lam_W) = A_W K / 2 - G_W: a k x k system at the
    nodes where W is not empty, none elsewhere (d(tau) = -K / 2 there).

    Parameters
    ----------
    A : ndarray, shape (m, k, n)
        The law's rows of dg/dtau.
    active : ndarray of bool, shape (m, k)
        The active set W of each node.
    K : ndarray, shape (m, n, p)
        dH_tau/d(y, mc) at fixed (tau, lam).
    G : ndarray, shape (m, k, p)
        The law's rows of dg/d(y, mc) at fixed tau.
    k_all : int
        Number of margins (the rows of d(lam)).
    rows : ndarray of int, shape (k,)
        The law's rows among them.

    Returns
    -------
    dtau : ndarray, shape (m, n, p)
    dlam : ndarray, shape (m, k_all, p)

    """
    m = A.shape[0]
    dtau = -0.5 * K
    dlam = np.zeros((m, k_all, K.shape[2]))
    some = np.flatnonzero(active.any(axis=1))
    if some.size:
        As, a = A[some], active[some]
        At = As.transpose(0, 2, 1)
        rhs = a[:, :, None] * (0.5 * (As @ K[some]) - G[some])
        dl = solve_batched(working_set_matrix(0.5 * (As @ At), a), rhs)
        dtau[some] += 0.5 * (At @ dl)
        dlam[np.ix_(some, rows)] = dl
    return dtau, dlam


def _kkt_matrix(A, active):
    """
    KKT matrix of min tau^T tau + ... s.t. A_W tau + b_W = 0, W = `active`, (m, n+k, n+k).

    Rows: 2 tau - A^T lam (stationarity), A_k tau for k in W, lam_k for k not in W.
    """
    m, k, n = A.shape
    M = np.zeros((m, n + k, n + k))
    M[:, :n, :n] = 2.0 * np.eye(n)
    M[:, :n, n:] = -A.transpose(0, 2, 1)
    M[:, n:, :n] = active[:, :, None] * A
    M[:, n + np.arange(k), n + np.arange(k)] = ~active
    return M


@lru_cache(maxsize=None)
def _batched_functions(n):
    """Return the functions of `_limit_functions`, evaluated at all nodes per call."""
    functions = _limit_functions(n)
    shared = {'affine': (False, True, True, True)}
    return {name: BatchedFunction(f, shared.get(name, (False,) * 3 + (True,) * 3))
            for name, f in functions.items()}


class ConstrainedSystem:
    """
    The BVP right-hand side with the limits of a robot.

    Same interface as `CanonicalSystem` (``fun``, ``fun_jac``, ``torques``, ``trajectory``,
    ``costates_from_torques``), so the solve_bvp machinery of `bvp.py` serves both. Two
    control laws:

    - barrier (``exact=False``): the torques minimise the augmented Hamiltonian with the
      relaxed log barrier w sum phi(g_k) of every limit (`_newton`): smooth, for the
      first steps of the continuation;
    - exact (``exact=True``): the torques solve the constrained minimisation of H over tau
      subject to the mixed limits (`pdas.pdas`), a continuous, piecewise smooth law that
      switches between arcs. Its Jacobian is that of the active arc (a semismooth Newton
      method in solve_bvp). The floor enters as its mixed form of second order (see
      `margins`), like the tension limits.

    Parameters
    ----------
    robot : RobotParameters
        With at least one finite limit.
    weight : float
        Barrier weight w, (N m)^2 (the running cost's unit); the exact law uses it only at
        states where its limits contradict each other (no KKT point).
    delta : float
        Margin below which the barrier of a mixed limit is quadratic.
    delta_state : float, optional
        The same for the floor (default `delta`).
    exact : bool
        The exact control law.
    final_time : float
        Motion time tf, s: sets the floor's omega (`floor_omega`).

    """

    def __init__(self, robot, weight, delta, delta_state=None, *, exact=False,
                 final_time=1.0):
        self.robot = robot
        self.n_cables = n = robot.n_cables
        self.n_y = N_CORE + n
        self.theta = robot_theta(robot)
        kinds = limit_kinds(robot)
        self.weight, self.delta = float(weight), float(delta)
        self.delta_state = float(delta if delta_state is None else delta_state)
        self.exact = bool(exact)
        finite_tau = np.isfinite(robot.tau_max)
        tau_max = np.where(finite_tau, robot.tau_max, NO_TORQUE_LIMIT)
        lim = np.zeros(N_LIM + n)
        lim[[LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z]] = [self.weight * k for k in kinds]
        lim[[LIM_DELTA_U, LIM_DELTA_X]] = self.delta, self.delta_state
        lim[[LIM_T_MIN, LIM_T_MAX, LIM_Z_MIN]] = [
            robot.min_tension if kinds[0] else -NO_TENSION_LIMIT,
            robot.max_tension if kinds[1] else NO_TENSION_LIMIT,
            robot.min_height if kinds[3] else NO_FLOOR]
        lim[LIM_T_REF] = robot.mass * robot.gravity
        lim[LIM_Z_REF] = 1.0
        lim[LIM_OMEGA] = floor_omega(final_time)
        lim[N_LIM:] = tau_max
        self.lim = lim.reshape(-1, 1)
        # the barrier law's weight of each margin (none on the floor's mixed form)
        self._w = np.array([lim[LIM_W_T_MIN]] * n + [lim[LIM_W_T_MAX]] * n
                           + [lim[LIM_W_TAU]] * (2 * n) + [lim[LIM_W_Z], 0.0])
        self._delta = np.array([self.delta] * (4 * n) + [self.delta_state, self.delta])
        # the mixed limits that are on: the rows of the exact law's problem
        on = np.concatenate([[kinds[0]] * n, [kinds[1]] * n, finite_tau, finite_tau,
                             [False, kinds[3]]])
        self._rows = np.flatnonzero(on)
        self._fns = _batched_functions(n)
        # the exact law and f in one compiled call (None: the NumPy path)
        self._compiled = load_law(n) if self.exact and self._rows.size else None
        self._free = CanonicalSystem(robot)
        self._warm = {}     # number of nodes -> torques, active set of the last call
        # number of nodes -> y, mc, the law and f of the last call (least recent first)
        self._last = OrderedDict()

    def _args(self, y, tau, lam, mc):
        return y, tau, lam, column(mc), self.theta, self.lim

    def _law(self, y, mc):
        """
        Torques, multipliers and derivative data of the control law at states y.

        solve_bvp evaluates the Jacobian at the states where it has just evaluated the
        right-hand side (the nodes, then the midpoints): the law of the last call with as
        many nodes is reused when y and mc are the same. The arrays are shared: read only.

        Returns
        -------
        tau : ndarray, shape (m, n)
        lam : ndarray, shape (m, 4 n + 2)
            Multipliers of the margins (the barrier's -w phi'(g), or the exact law's).
        A : ndarray, shape (m, 4 n + 2, n)
            Margins' dependence on tau (g = A tau + b).
        D : ndarray, shape (m, 4 n + 2)
            -dlam/dg of the barrier terms (w phi''(g)); zero on the exact law's rows.
        active : ndarray of bool, shape (m, len(rows)) or None
            The exact law's active set.

        """
        return self._evaluate(y, mc, False)[0]

    def _evaluate(self, y, mc, with_f):
        """Return the law (`_law`) and f if `with_f` and it came with the law, else None."""
        m = y.shape[1]
        mc = np.asarray(mc, dtype=float).ravel()
        last = self._last.get(m)
        if last is not None and np.array_equal(last[0], y) and np.array_equal(last[1], mc):
            return last[2], last[3]
        law, f = self._solve_law(y, mc, with_f)
        self._last[m] = (np.array(y, dtype=float), mc.copy(), law, f)
        self._last.move_to_end(m)
        if len(self._last) > LAW_CACHE:
            self._last.popitem(last=False)              # the oldest (atomic: threads)
        return law, f

    def _solve_law(self, y, mc, with_f=False):
        """
        Compute the control law at states y (`_law` without its cache) and f or None.

        The exact law in one compiled call when it can (`law.compiled_law`), which also
        gives f if `with_f`; nodes whose working-set system is singular are solved again by
        `pdas.pdas_numpy`, and nodes without a KKT point take the barrier law, below.
        """
        m = y.shape[1]
        warm = self._warm.get(m)
        f = None
        if self.exact and self._rows.size:
            rows = self._rows
            start = warm[1] if warm is not None else np.zeros((m, rows.size), bool)
            if self._compiled is not None:
                q, A, b, tau, lam, active, status, f = self._compiled(
                    y, mc, self.theta, self.lim, rows, start, with_f)
                lam_rows = lam[:, rows]
                if resolve_singular(status, q, A, b, start, tau, lam_rows, active, rows):
                    f = None        # computed in C at status-1 nodes only
                converged = status == 1
            else:
                q, A, b = self._affine(y, mc)
                tau, lam_rows, active, converged = pdas(q, A[:, rows], b[:, rows], start)
            self._warm[m] = (tau, active)
            if np.all(converged):
                # the exact law everywhere: no barrier term
                lam = np.zeros(b.shape)
                lam[:, rows] = lam_rows
                return (tau, lam, A, np.zeros(b.shape), active), f
            f = None        # the barrier law's nodes below change it
        else:
            q, A, b = self._affine(y, mc)
            tau, active = -0.5 * q, None
        W = np.tile(self._w, (m, 1))            # barrier weight of each margin and node
        if self.exact:
            W[:] = 0.0
            if self._rows.size:
                bad = ~converged
                if np.any(bad):
                    # no KKT point at these states (limits that contradict each other):
                    # the barrier law there
                    W[bad] = self._w
                    tau[bad] = _newton(-0.5 * q[bad], q[bad], A[bad], b[bad], self._w,
                                       self._delta)
                    active[bad] = False
        elif np.any(self._w[:-2]):
            tau = _newton(warm[0] if warm is not None else tau, q, A, b, self._w,
                          self._delta)
        g = np.einsum('mkn,mn->mk', A, tau) + b
        _, d1, d2 = _relaxed_log(g, self._delta)
        lam, D = -W * d1, W * d2
        if active is not None:
            lam[:, self._rows] += lam_rows * ~bad[:, None]
        self._warm[m] = (tau, active)
        return (tau, lam, A, D, active), None

    def control_law(self, y, mc):
        """
        Torques minimising the augmented Hamiltonian at each node, shape (n_c, m).

        The margins are affine in tau at a given state, g = A tau + b, and so is
        psi_2^T X_ddot, with gradient q: one compiled call gives q, A, b at every node, and
        the minimiser follows: damped Newton on tau^T tau + q^T tau + sum w_k phi(g_k)
        for the barrier law (NumPy, vectorised), the primal-dual active-set method for the
        exact law (`pdas`; with a C compiler the margins, the method and f in one call,
        `law.compiled_law`); both start from the result of the last call with as many
        nodes (solve_bvp evaluates the same nodes again and again at nearby states).
        Both problems are strictly convex in tau, so the minimiser is unique and the start
        changes the result only below the tolerance.
        """
        return self._law(y, mc)[0].T

    def _affine(self, y, mc):
        """Return q (m, n), A (m, k, n), b (m, k): the margins g = A tau + b at states y."""
        q, A, b = self._fns['affine'](y, column(mc), self.theta, self.lim)
        return q[:, :, 0], A, b[:, :, 0]

    def fun(self, y, mc):
        """f(y, mc) with the control law, shape (n_y, m)."""
        (tau, lam, _, _, _), f = self._evaluate(y, mc, True)
        if f is None:
            f = self._fns['f'].columns(*self._args(y, tau.T, lam.T, mc))[0]
        return f

    def fun_jac(self, y, mc):
        """
        df_dy, shape (n_y, n_y, m), and df_dmc, shape (n_y, n_c, m), exact.

        With K = dH_tau/d(y, mc) and G = dg/d(y, mc) at fixed (tau, lam): the barrier law
        gives d(tau) = -H_tautau^{-1} (K + A^T D G) (implicit function theorem, H_tautau =
        2 I + A^T D A) and d(lam) = -D (G + A d(tau)); the exact law differentiates the KKT
        system of its active set, 2 d(tau) - A_W^T d(lam_W) = -K, A_W d(tau) = -G_W.
        """
        n, n_y = self.n_cables, self.n_y
        tau, lam, A, D, active = self._law(y, mc)
        args = self._args(y, tau.T, lam.T, mc)
        K_y, K_mc, G_y, G_mc = self._fns['kkt_jac'](*args)
        K = np.concatenate([K_y, K_mc], axis=2)
        G = np.concatenate([G_y, G_mc], axis=2)
        rows = self._rows
        if active is not None and not np.any(D):
            # the exact law at every node: the reduced KKT system of the active arcs
            dtau, dlam = _exact_law_derivatives(A[:, rows], active, K, G[:, rows],
                                                lam.shape[1], rows)
        else:
            DG = D[:, :, None] * G
            if active is None:
                H_tt = 2.0 * np.eye(n) + np.einsum('mkn,mk,mkl->mnl', A, D, A)
                dtau = -np.linalg.solve(H_tt, K + A.transpose(0, 2, 1) @ DG)
            else:
                # the barrier law where no KKT point exists (D there), the exact law
                # elsewhere: the tau block is the barrier's H_tautau = 2 I + A^T D A
                rhs = np.concatenate([-K - A.transpose(0, 2, 1) @ DG,
                                      -(active[:, :, None] * G[:, rows])], axis=1)
                M = _kkt_matrix(A[:, rows], active)
                M[:, :n, :n] += np.einsum('mkn,mk,mkl->mnl', A, D, A)
                x = solve_batched(M, rhs)
                dtau = x[:, :n]
            dlam = -DG - D[:, :, None] * (A @ dtau)
            if active is not None:
                # the exact law's multipliers (zero where the barrier law holds, D zero
                # where the exact law does)
                dlam[:, rows] += x[:, n:]
        (f_y,) = self._fns['f_jac'](*args)
        f_tau, f_lam, f_mc = self._fns['f_jac_rest'](*args)
        df = np.concatenate([f_y, f_mc], axis=2) + f_tau @ dtau + f_lam @ dlam
        return df[:, :, :n_y].transpose(1, 2, 0), df[:, :, n_y:].transpose(1, 2, 0)

    def active_limits(self, y, mc):
        """
        Active set of the exact law at states y, shape (m, number of mixed limits on).

        All False for the barrier law (which keeps every margin positive).
        """
        active = self._law(y, mc)[4]
        return active if active is not None else np.zeros((y.shape[1], self._rows.size), bool)

    def contradicting(self, y, mc):
        """
        States where no torques keep every mixed limit, shape (m,) bool.

        The exact law has no KKT point there and takes the barrier law instead, so its
        right-hand side jumps where a solution enters such a region. False everywhere for
        the barrier law.
        """
        D, active = self._law(y, mc)[3:]
        return np.any(D != 0.0, axis=1) if active is not None else np.zeros(y.shape[1], bool)

    def torques(self, y, mc):
        """Torques of the control law, shape (n_c, m)."""
        return self.control_law(y, mc)

    def costates_from_torques(self, X, tau, mc):
        """psi_2 of the unconstrained law that gives `tau` (a guess), shape (3, m)."""
        return self._free.costates_from_torques(X, tau, mc)

    def trajectory(self, y, mc):
        """X_ddot, tau, L, L_dot, L_ddot, beta, T at states y, as `CanonicalSystem`."""
        tau, lam, _, _, _ = self._law(y, mc)
        return tuple(self._fns['trajectory'].columns(*self._args(y, tau.T, lam.T, mc)))
