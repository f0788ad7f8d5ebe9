"""
Physical limits inside the optimal control: the constrained control law.

A plan must keep tension, torque, floor and speed limits along the whole motion
(`margins`: the first two are mixed control-state constraints, linear in the control, the
floor and the speed enter as mixed forms). They enter the indirect method through a
relaxed logarithmic barrier in the running cost (Hauser and Saccon, 2006; `barrier`)::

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

import numpy as np

from .barrier import newton, relaxed_log
from .limit_library import batched_functions, load_law
from .margins import floor_row, limit_kinds, limit_vector
from .pdas import pdas, resolve_singular, solve_batched, working_set_matrix
from .pmp import CanonicalSystem, N_CORE
from ..model.dynamics import robot_theta
from ..model.robot_model import column

# Numbers of nodes whose last law `ConstrainedSystem` keeps (nodes, midpoints, samples).
LAW_CACHE = 4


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


class ConstrainedSystem:
    """
    The BVP right-hand side with the limits of a robot.

    Same interface as `CanonicalSystem` (``fun``, ``fun_jac``, ``torques``, ``trajectory``,
    ``costates_from_torques``), so the solve_bvp machinery of `bvp.py` serves both. Two
    control laws:

    - barrier (``exact=False``): the torques minimise the augmented Hamiltonian with the
      relaxed log barrier w sum phi(g_k) of every limit (`barrier.newton`): smooth, for the
      first steps of the continuation;
    - exact (``exact=True``): the torques solve the constrained minimisation of H over tau
      subject to the mixed limits (`pdas.pdas`), a continuous, piecewise smooth law that
      switches between arcs. Its Jacobian is that of the active arc (a semismooth Newton
      method in solve_bvp). The floor enters as its mixed form of second order, the
      speed limits as theirs of first order (see `margins.margins`), like the tension
      limits.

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
        Motion time tf, s: sets the omegas of the mixed forms (`margins.floor_omega`,
        `margins.speed_omega`).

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
        self.final_time = float(final_time)
        finite_tau = np.isfinite(robot.tau_max)
        finite_v = np.isfinite(robot.v_max)
        lim = limit_vector(robot, self.weight, self.delta, self.delta_state, final_time)
        self.lim = lim.reshape(-1, 1)
        # the barrier law's weight of each margin (none on the floor's mixed form), and
        # whether any of them depends on tau (else the law is the unconstrained one)
        w_t_min, w_t_max, w_tau, w_z, w_v = (self.weight * k for k in kinds)
        # (the speed rows only in the functions built with them: robots with a max_speed)
        self.speed = speed = kinds[4]
        self._w = np.array([w_t_min] * n + [w_t_max] * n + [w_tau] * (2 * n)
                           + [w_z, 0.0] + [w_v] * (2 * n * speed))
        self._w_mixed = bool(np.any(np.delete(self._w, floor_row(n))))
        self._delta = np.array([self.delta] * (4 * n) + [self.delta_state, self.delta]
                               + [self.delta] * (2 * n * speed))
        # the mixed limits that are on: the rows of the exact law's problem
        on = np.concatenate([[kinds[0]] * n, [kinds[1]] * n, finite_tau, finite_tau,
                             [False, kinds[3]]] + [finite_v, finite_v] * speed)
        self._rows = np.flatnonzero(on)
        self._fns = batched_functions(n, speed)
        # the exact law and f in one compiled call (None: the NumPy path)
        self._compiled = load_law(n, speed) if self.exact and self._rows.size else None
        self._free = CanonicalSystem(robot)
        self._warm = {}     # number of nodes -> torques, active set of the last call
        # number of nodes -> y, mc, the law and f of the last call (least recent first)
        self._last = OrderedDict()

    def __reduce__(self):
        """
        Pickle as the constructor's arguments: the compiled functions load where it arrives.

        A plan solved in another process (the worker, a pool) keeps its control law.
        """
        return _constrained_system, (self.robot, self.weight, self.delta, self.delta_state,
                                     self.exact, self.final_time)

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
        lam : ndarray, shape (m, k)
            Multipliers of the k = `margins.n_margins` margins (the barrier's -w phi'(g), or
            the exact law's).
        A : ndarray, shape (m, k, n)
            Margins' dependence on tau (g = A tau + b).
        D : ndarray, shape (m, k)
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
                    tau[bad] = newton(-0.5 * q[bad], q[bad], A[bad], b[bad], self._w,
                                      self._delta)
                    active[bad] = False
        elif self._w_mixed:
            tau = newton(warm[0] if warm is not None else tau, q, A, b, self._w,
                         self._delta)
        g = np.einsum('mkn,mn->mk', A, tau) + b
        _, d1, d2 = relaxed_log(g, self._delta)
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


def _constrained_system(robot, weight, delta, delta_state, exact, final_time):
    """Rebuild a pickled `ConstrainedSystem` (its keyword arguments by position)."""
    return ConstrainedSystem(robot, weight, delta, delta_state, exact=exact,
                             final_time=final_time)
