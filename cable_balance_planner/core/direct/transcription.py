"""
The NLPs of the coarse direct method: trapezoidal collocation of eq. (18), built once.

`build_nlp` states the problem for a number of cables and intervals (fixed or free time, with
or without tension, speed and least-violation rows); `solver` builds and caches its IPOPT
solver (`prepare` builds them ahead of a plan). Everything task-specific enters as NLP
parameters or bounds (`request.Request.bounds`).
"""


from functools import lru_cache
import threading

import casadi as ca
import numpy as np

from ..deadline import expired
from ..model.dynamics import cable_jacobian, cable_tensions, generalized_force, symbolic_robot


# Weight of J / J_scale against tf / tf_ref in the minimum-time NLP (regularises the
# torques, which are otherwise not unique on a minimum-time arc).
MIN_TIME_REGULARISATION = 1e-4


class Layout:
    """Index bookkeeping of the decision vector and the constraint rows of one NLP."""

    def __init__(self, n, intervals, free_time, tension_rows, elastic, speed_rows=False):
        self.n, self.N, self.m = n, intervals, intervals + 1
        self.free_time, self.tension_rows, self.elastic = free_time, tension_rows, elastic
        self.speed_rows = speed_rows
        self.per_node = 9 + n                      # X, W = tf X_dot, B = tf^2 X_ddot, tau
        self.n_traj = self.m * self.per_node
        self.i_mc = self.n_traj
        self.i_tf = self.i_mc + n                  # the time scale, only if free_time
        self.i_slack = self.i_tf + (1 if free_time else 0)
        # slacks of the elastic variant, one per limit for the whole motion: tension lo,
        # tension hi, torque, floor, speed (in units of m g, m g, r m g, m and m/s)
        self.n_slack = (5 if speed_rows else 4) if elastic else 0
        self.n_x = self.i_slack + self.n_slack
        self.i_motion = 6 * intervals              # first row of the equation of motion
        self.i_limits = self.i_motion + 3 * self.m
        speed = 2 * n if elastic else n
        self.per_node_limits = ((4 * n + 1 if elastic else (n if tension_rows else 0))
                                + (speed if speed_rows else 0))
        self.n_g = self.i_limits + self.m * self.per_node_limits

    def node(self, k):
        """Slices of X, W, B, tau of node k in the decision vector."""
        o = k * self.per_node
        return (slice(o, o + 3), slice(o + 3, o + 6), slice(o + 6, o + 9),
                slice(o + 9, o + 9 + self.n))

    def row_nodes(self):
        """Node index of every constraint row (-1 for the defects, which hold no mc)."""
        rows = np.full(self.n_g, -1)
        rows[self.i_motion:self.i_limits] = np.repeat(np.arange(self.m), 3)
        rows[self.i_limits:] = np.repeat(np.arange(self.m), self.per_node_limits)
        return rows


def trapezoid_weights(m):
    """Trapezoidal weights of m uniform nodes on [0, 1]."""
    w = np.full(m, 1.0 / (m - 1))
    w[0] = w[-1] = 0.5 / (m - 1)
    return w


@lru_cache(maxsize=None)
def build_nlp(n, intervals, free_time, tension_rows, elastic, speed_rows=False):
    """
    Return the symbolic NLP of one structure: (layout, nlp dict, dg/dmc function).

    NLP parameters p = [theta (3 n + 5), tf] (tf_ref when `free_time`: tf = x_tf tf_ref;
    elastic: [theta, tf, the weight of J / J_scale]).
    Constraint rows, in order: the X and W defects of every interval (6 each), the
    equation of motion at every node (3), then per node the tension rows (n) if
    `tension_rows`, or, in the elastic variant, tension lo, tension hi, torque lo, torque
    hi (n each) and the floor (1), relaxed by one slack per limit (the torque rows share
    theirs) for the whole motion; then, with `speed_rows`, the cable speeds L_dot = J X_dot
    (n, m/s; elastic: speed lo and hi, n each, sharing a fifth slack). The objective is
    J / J_scale with J_scale = tf (r m g)^2 (plus the penalty of the slacks, or tf / tf_ref for the
    minimum time).
    """
    lay = Layout(n, intervals, free_time, tension_rows, elastic, speed_rows)
    robot, theta = symbolic_robot(n)
    Xs, Vs, As = ca.SX.sym('X', 3), ca.SX.sym('V', 3), ca.SX.sym('A', 3)
    taus, mcs = ca.SX.sym('tau', n), ca.SX.sym('mc', n)
    J = cable_jacobian(Xs, robot)
    f_motion = ca.Function('motion', [Xs, Vs, As, taus, mcs, theta],
                           [generalized_force(Xs, Vs, As, mcs, robot) + J.T @ taus])
    f_tension = ca.Function('tension', [Xs, Vs, As, taus, mcs, theta],
                            [cable_tensions(Xs, Vs, As, taus, mcs, robot)])
    tau_s = robot.pulley_radius * robot.mass * robot.gravity
    force_s = robot.mass * robot.gravity
    p_time = ca.SX.sym('tf')
    p_weight = ca.SX.sym('cost_weight')        # elastic only: weight of J / J_scale
    p = ca.vertcat(theta, p_time, p_weight) if elastic else ca.vertcat(theta, p_time)
    x = ca.SX.sym('x', lay.n_x)
    mc = x[lay.i_mc:lay.i_mc + n]
    tf = x[lay.i_tf] * p_time if free_time else p_time
    h = 1.0 / intervals
    w = trapezoid_weights(lay.m)
    defects, motion, limits = [], [], []
    cost = 0
    for k in range(lay.m):
        sX, sW, sB, sT = lay.node(k)
        X, W, B, tau_n = x[sX], x[sW], x[sB], x[sT]
        V, A, tau = W / tf, B / tf ** 2, tau_n * tau_s
        motion.append(f_motion(X, V, A, tau, mc, theta) / tau_s)
        cost += w[k] * ca.sumsqr(tau_n)
        if elastic:
            T = f_tension(X, V, A, tau, mc, theta) / force_s
            s = x[lay.i_slack:lay.i_slack + lay.n_slack]
            limits += [T + s[0], T - s[1], tau_n + s[2], tau_n - s[2], X[2] + s[3]]
        elif tension_rows:
            limits.append(f_tension(X, V, A, tau, mc, theta) / force_s)
        if speed_rows:
            L_dot = cable_jacobian(X, robot) @ V
            limits += [L_dot + s[4], L_dot - s[4]] if elastic else [L_dot]
        if k < intervals:
            nX, nW, nB, _ = lay.node(k + 1)
            defects += [x[nX] - X - h / 2.0 * (W + x[nW]), x[nW] - W - h / 2.0 * (B + x[nB])]
    # common subexpressions (J, J_dot of each node) shared by the motion and tension rows
    g = ca.cse(ca.vertcat(*defects, *motion, *limits))
    if free_time:
        f = x[lay.i_tf] * (1.0 + MIN_TIME_REGULARISATION * cost)
    elif elastic:
        f = ca.sum1(x[lay.i_slack:]) + p_weight * cost
    else:
        f = cost
    dg_dmc = ca.Function('dg_dmc', [x, p], [ca.jacobian(g, mc)])
    return lay, {'x': x, 'p': p, 'f': f, 'g': g}, dg_dmc


class _StopCallback(ca.Callback):
    """
    IPOPT iteration callback: stops at ``self.deadline`` or after ``self.max_iter``.

    Both are set per call, so that one cached solver serves every time limit and
    iteration cap; ``self.reason`` says which one stopped the solve.
    """

    def __init__(self, name, n_x, n_g, n_p):
        ca.Callback.__init__(self)
        self.arm(None, None)
        self._sizes = {'x': n_x, 'f': 1, 'g': n_g, 'lam_x': n_x, 'lam_g': n_g, 'lam_p': n_p}
        self.construct(name, {})

    def arm(self, deadline, max_iter):
        """Set the deadline (perf_counter value or None) and iteration cap of a call."""
        self.deadline, self.max_iter, self.count, self.reason = deadline, max_iter, 0, None

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return 'ret'

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):  # noqa: A003 (the name CasADi calls)
        # called once per iteration, the first time at the starting point
        self.count += 1
        if self.deadline is not None and expired(self.deadline):
            self.reason = 'time_limit'
        elif self.max_iter is not None and self.count > self.max_iter:
            self.reason = 'Maximum_Iterations_Exceeded'
        return [1 if self.reason else 0]


def cached_solver(key, tol, warm=False):
    """
    IPOPT solver of structure `key` with tolerance `tol`, its callback and a lock.

    Built once per (key, tol, warm) (`build_solver`); the arguments are normalised first,
    as the cache tells ``cached_solver(key, tol)`` from ``cached_solver(key, tol, False)``.
    """
    return build_solver(key, float(tol), bool(warm))


@lru_cache(maxsize=32)
def build_solver(key, tol, warm):
    """
    Build the IPOPT solver of `solver`.

    `warm`: for a start near a solution (a given guess, a polish), a small fixed barrier
    parameter (monotone, mu_init 1e-4) keeps IPOPT in the start's basin; the adaptive
    strategy of a cold start may leave it in the first iterations.
    """
    lay, nlp, _ = build_nlp(*key)
    callback = _StopCallback(f'coarse_stop_{abs(hash((key, tol, warm)))}', lay.n_x,
                             lay.n_g, nlp['p'].shape[0])
    options = {'print_time': False, 'ipopt.sb': 'yes', 'ipopt.print_level': 0,
               'ipopt.max_iter': 100000, 'ipopt.tol': float(tol),
               'ipopt.acceptable_tol': max(10.0 * float(tol), 1e-6),
               'ipopt.constr_viol_tol': float(tol), 'ipopt.honor_original_bounds': 'yes',
               'iteration_callback': callback}
    if warm:
        options.update({'ipopt.mu_strategy': 'monotone', 'ipopt.mu_init': 1e-4})
    else:
        options['ipopt.mu_strategy'] = 'adaptive'
    return ca.nlpsol('coarse', 'ipopt', nlp, options), callback, threading.Lock()


def prepare(n_cables, intervals=30, *, least_violation=True, minimum_time=False,
            tension_rows=True, tol=1e-6, speed_rows=False):
    """
    Build the NLPs of `n_cables` cables ahead of the first solve (about 0.5-2 s each).

    `solve_coarse` builds them on first use; a node may call this at start-up instead.
    Which NLP a robot needs: `tension_rows` when min_tension or max_tension is finite (the
    default robot), `least_violation` when any limit is, `minimum_time` for
    `fastest_coarse_time`, `speed_rows` when max_speed is finite.
    """
    keys = [(n_cables, intervals, False, tension_rows, False, speed_rows)]
    if least_violation:
        keys.append((n_cables, intervals, False, False, True, speed_rows))
    if minimum_time:
        keys.append((n_cables, intervals, True, tension_rows, False, speed_rows))
    for key in keys:
        cached_solver(key, float(tol))
        if not (key[2] or key[4]):
            cached_solver(key, float(tol), True)      # for a given guess and the polish
