"""
Coarse direct solution of the optimal-control problem: guess, feasibility and minimum time.

The indirect method (`bvp.py`) is precise and fast where it converges, but its basin of
convergence is small. This module solves the same problem - minimise J = integral tau^T tau
(eq. 32) between rest points, in fixed or balanced mode, with the robot's tension, torque and
floor limits - by a direct method with few intervals and IPOPT's globalisation, so that it
converges from a minimum-jerk guess where the indirect method does not. Its result is

- a guess for the indirect method: states, co-states estimated from the multipliers of the
  discretised dynamics, mu and the masses (`CoarseSolution.state` gives y in the layout of
  `pmp.py`);
- a feasibility test: when no motion within the limits exists, a least-violation solve
  names the worst violation (limit, cable, time, value);
- a minimum-time estimate (`fastest_coarse_time`).

Discretisation: trapezoidal collocation on a uniform mesh in normalised time s = t / tf,
with X, W = tf X_dot, B = tf^2 X_ddot and tau at the nodes and the equation of motion
M_t X_ddot + N_t + G_t = -J^T tau (eq. 18) imposed implicitly at every node. Trapezoidal
rather than Hermite-Simpson because its KKT conditions are a consistent discretisation of
the co-state equations: the multiplier of the defect of interval k is, up to sign and
scale, the co-state at the interval's midpoint, with no extra algebra and no oscillation;
its O(h^2) error in J (0.2-0.7 % with 30 intervals on the paper's paths, a few per cent
on slow balanced moves whose J is small; it falls 4x per doubling of `intervals`) is what
a guess needs, and the indirect solver makes the result exact. The limits hold at the
nodes: T_min <= T_i <= T_max with T from eq. (15), |tau_i| <= tau_max_i,
z >= min_height and |L_dot_i| <= v_max_i (L_dot = J X_dot, eq. 3). The motion always stays
below the lowest anchor (by the workspace margin): the model holds below the pulleys only,
while the paper's equations would let a cheaper motion pass above them.

With limits, a task that does not converge within a few iterations goes to a
least-violation (elastic) solve of the same problem, which is always feasible: it
minimises the largest violation of each limit (one slack per limit for the whole motion,
so the answer is the smallest relaxation of the limit that would make the task possible,
not a spike that a sum of violations would concentrate on one node). A violation left
means 'infeasible', and its worst point is reported; no violation means its point is a
feasible point from which the original NLP converges.

Each NLP is built once per (number of cables, intervals, free or fixed time, tension rows
or not, elastic or not, speed rows or not) and cached; everything task-specific (start,
goal, tf, the robot's parameters theta, the limit values, the fixed masses) enters as NLP
parameters or bounds, so that a solve costs only IPOPT's iterations.
"""

from dataclasses import dataclass, field
from functools import lru_cache
import math
import threading
import time

import casadi as ca
import numpy as np

from ..indirect.guess import best_counterweights, minimum_jerk
from ..model.dynamics import (cable_jacobian, cable_tensions, generalized_force, robot_theta,
                              symbolic_robot)
from ..model.robot import WORKSPACE_MARGIN
from ..model.robot_model import RobotModel

STATUSES = ('success', 'infeasible', 'failed')
# Largest limit violation (in units of the scales below) that still counts as feasible in
# the least-violation solve.
FEASIBILITY_TOL = 1e-5
# Weight of J in the least-violation solve, relative to J at its start: small, so that
# the largest violations are minimised first (the objective is their sum plus this weight
# times J / J_start).
ELASTIC_COST_WEIGHT = 1e-3
# Weight of J / J_scale against tf / tf_ref in the minimum-time NLP (regularises the
# torques, which are otherwise not unique on a minimum-time arc).
MIN_TIME_REGULARISATION = 1e-4
# Iterations of the first attempt of a task with limits before the least-violation solve
# takes over.
PROBE_ITERATIONS = 25
# Iterations of the first minimum-time attempt (from the minimum-jerk motion) before the
# check at a long motion time takes over.
MINIMUM_TIME_PROBE_ITERATIONS = 120
# IPOPT return statuses that mean "no feasible point was found".
_INFEASIBLE = ('Infeasible_Problem_Detected',)
_LIMIT_UNITS = {'min_tension': 'N', 'max_tension': 'N', 'max_torque': 'N m',
                'min_height': 'm', 'max_speed': 'm/s'}


@dataclass
class Violation:
    """
    The worst limit violation of the least-violation motion of an infeasible request.

    Attributes
    ----------
    limit : str
        'min_tension', 'max_tension', 'max_torque', 'min_height' or 'max_speed'.
    cable : int or None
        0-based cable index (None for the floor).
    time : float
        Time of the violation, s.
    value : float
        What the motion would need there: the tension (N), the torque (N m), the height z
        (m) or the cable speed L_dot (m/s).
    bound : float
        The limit it breaks, in the same unit.

    """

    limit: str
    cable: object
    time: float
    value: float
    bound: float

    def message(self):
        """Return a one-line description, e.g. 'cable 2 would need -3.1 N at t = 0.12 s ...'."""
        unit = _LIMIT_UNITS[self.limit]
        if self.limit == 'min_height':
            return (f'the motion would need to go down to z = {self.value:.3g} m at '
                    f't = {self.time:.3g} s with min_height = {self.bound:g} m')
        if self.limit == 'max_speed':
            return (f'cable {self.cable + 1} would need a speed of {abs(self.value):.3g} m/s '
                    f'at t = {self.time:.3g} s with max_speed = {self.bound:g} m/s')
        name = {'min_tension': 'T_min', 'max_tension': 'T_max',
                'max_torque': 'tau_max'}[self.limit]
        value = abs(self.value) if self.limit == 'max_torque' else self.value
        what = 'a torque of ' if self.limit == 'max_torque' else ''
        return (f'cable {self.cable + 1} would need {what}{value:.3g} {unit} at '
                f't = {self.time:.3g} s with {name} = {self.bound:g} {unit}')


@dataclass
class CoarseSolution:
    """
    Result of `solve_coarse`; arrays have one column per mesh node (scipy's layout).

    Attributes
    ----------
    status : str
        'success' (converged within the limits), 'infeasible' (no motion within the limits
        in this tf: the arrays hold the least-violation motion and `violation` its worst
        point) or 'failed' (IPOPT did not converge).
    message : str
    t : ndarray, shape (m,)
    X, X_dot, X_ddot : ndarray, shape (3, m)
    tau : ndarray, shape (n, m)
    mc : ndarray, shape (n,)
    objective : float
        J = integral tau^T tau dt (trapezoidal rule on the nodes), (N m)^2 s.
    psi_1, psi_2 : ndarray, shape (3, m)
        Co-state estimates (eqs. 24-25, psi = dJ/dx: the PMP co-states of `pmp.py`),
        -J_scale times the multipliers of the X and X_dot defects, which sit at the
        interval midpoints; averaged onto the nodes, extrapolated at the ends.
    mu : ndarray, shape (n, m)
        Estimate of mu(t) = -integral_0^t dH/dmc (eq. 36, with the multipliers of active
        tension limits: the augmented Hamiltonian), from the multipliers of the rows that
        hold mc; mu(tf) = -dJ/dmc of the discrete problem (to IPOPT's tolerance).
    violation : Violation or None
        Worst violation of an infeasible result.
    iterations : int
        IPOPT iterations of all solves of the call.
    solve_time_ms : float
        Wall-clock time of the whole call.
    attempts : list of str
        What was tried, in order.

    """

    status: str
    message: str
    t: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray
    X_ddot: np.ndarray
    tau: np.ndarray
    mc: np.ndarray
    objective: float
    psi_1: np.ndarray
    psi_2: np.ndarray
    mu: np.ndarray
    violation: object = None
    iterations: int = 0
    solve_time_ms: float = 0.0
    attempts: list = field(default_factory=list)

    @property
    def success(self):
        """Whether the status is 'success'."""
        return self.status == 'success'

    @property
    def final_time(self):
        """Motion time tf, s."""
        return float(self.t[-1])

    def state(self):
        """
        Return y = [X, X_dot, psi_1, psi_2, mu] at the nodes, the layout of `pmp.py`.

        Returns
        -------
        ndarray, shape (12 + n, m)

        """
        return np.vstack([self.X, self.X_dot, self.psi_1, self.psi_2, self.mu])


@dataclass
class FastestTime:
    """
    Result of `fastest_coarse_time`.

    Attributes
    ----------
    status : str
        'success', 'unbounded' (no finite limit: any tf is feasible), 'infeasible' (no tf
        is; e.g. a goal that cannot be held at rest within the limits) or 'failed'.
    message : str
    final_time : float
        The coarse fastest feasible tf, s (NaN unless 'success').
    solution : CoarseSolution or None
        The minimum-time motion.
    iterations : int
    solve_time_ms : float

    """

    status: str
    message: str
    final_time: float
    solution: object = None
    iterations: int = 0
    solve_time_ms: float = 0.0


# ---------------------------------------------------------------------------------------
# NLP construction, once per structure


class _Layout:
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
def _problem(n, intervals, free_time, tension_rows, elastic, speed_rows=False):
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
    lay = _Layout(n, intervals, free_time, tension_rows, elastic, speed_rows)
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
        if self.deadline is not None and time.perf_counter() > self.deadline:
            self.reason = 'time_limit'
        elif self.max_iter is not None and self.count > self.max_iter:
            self.reason = 'Maximum_Iterations_Exceeded'
        return [1 if self.reason else 0]


def _solver(key, tol, warm=False):
    """
    IPOPT solver of structure `key` with tolerance `tol`, its callback and a lock.

    Built once per (key, tol, warm) (`_build_solver`); the arguments are normalised first,
    as the cache tells ``_solver(key, tol)`` from ``_solver(key, tol, False)``.
    """
    return _build_solver(key, float(tol), bool(warm))


@lru_cache(maxsize=32)
def _build_solver(key, tol, warm):
    """
    Build the IPOPT solver of `_solver`.

    `warm`: for a start near a solution (a given guess, a polish), a small fixed barrier
    parameter (monotone, mu_init 1e-4) keeps IPOPT in the start's basin; the adaptive
    strategy of a cold start may leave it in the first iterations.
    """
    lay, nlp, _ = _problem(*key)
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
        _solver(key, float(tol))
        if not (key[2] or key[4]):
            _solver(key, float(tol), True)      # for a given guess and the polish


# ---------------------------------------------------------------------------------------
# One request


class _Task:
    """One request: robot numbers, boundary points, limits and the bounds of an NLP."""

    def __init__(self, robot, start, goal, mc_fixed, intervals, limits, start_velocity=None):
        self.robot, self.n = robot, robot.n_cables
        self.model = RobotModel(robot)
        self.start = _point(start, 'start')
        self.goal = _point(goal, 'goal')
        self.start_velocity = (np.zeros(3) if start_velocity is None
                               else _point(start_velocity, 'start_velocity'))
        self.mc_fixed = None
        if mc_fixed is not None:
            mc = np.asarray(mc_fixed, dtype=float).reshape(-1)
            if mc.shape != (self.n,) or not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
                raise ValueError(f'mc_fixed must be {self.n} finite masses >= 0 kg, got '
                                 f'{np.asarray(mc_fixed).tolist()}')
            self.mc_fixed = mc
        if isinstance(intervals, bool) or int(intervals) != intervals or intervals < 2:
            raise ValueError(f'intervals must be an integer >= 2, got {intervals}')
        self.intervals = int(intervals)
        self.theta = robot_theta(robot).ravel()
        self.tau_s = robot.pulley_radius * robot.mass * robot.gravity
        self.force_s = robot.mass * robot.gravity
        # the model holds below the anchors: the motion keeps the workspace margin to them
        self.z_top = float(np.min(robot.P[:, 2])) - WORKSPACE_MARGIN
        if limits:
            self.t_min, self.t_max = robot.min_tension, robot.max_tension
            self.tau_max, self.z_min = robot.tau_max, robot.min_height
            self.v_max = robot.v_max
        else:
            self.t_min, self.t_max = -math.inf, math.inf
            self.tau_max, self.z_min = np.full(self.n, math.inf), -math.inf
            self.v_max = np.full(self.n, math.inf)
        self.tension_rows = bool(math.isfinite(self.t_min) or math.isfinite(self.t_max))
        self.speed_rows = bool(np.any(np.isfinite(self.v_max)))
        self.has_limits = bool(self.tension_rows or np.any(np.isfinite(self.tau_max))
                               or math.isfinite(self.z_min) or self.speed_rows)

    @property
    def balanced(self):
        return self.mc_fixed is None

    def mc_bounds(self):
        if self.mc_fixed is not None:
            return self.mc_fixed, self.mc_fixed
        return np.zeros(self.n), np.full(self.n, self.robot.counterweight_max)

    def key(self, free_time=False, elastic=False):
        return (self.n, self.intervals, free_time, self.tension_rows and not elastic, elastic,
                self.speed_rows)

    def bounds(self, lay, relaxed=False, tf=None):
        """
        Return lbx, ubx, lbg, ubg of the NLP of layout `lay` (relaxed: no limits).

        `tf`: the motion time of a fixed-time NLP, whose scaled start velocity tf v_0 is a
        bound; a free-time NLP starts at rest.
        """
        n, m = self.n, lay.m
        if tf is None and np.any(self.start_velocity):
            raise ValueError('a free-time coarse solve starts at rest (no start velocity)')
        lbx, ubx = np.full(lay.n_x, -np.inf), np.full(lay.n_x, np.inf)
        soft = relaxed or lay.elastic
        tau_lim = np.full(n, np.inf) if soft else self.tau_max / self.tau_s
        for k in range(m):
            sX, _, _, sT = lay.node(k)
            lbx[sT], ubx[sT] = -tau_lim, tau_lim
            lbx[sX.start + 2] = -np.inf if soft else self.z_min
            ubx[sX.start + 2] = self.z_top
        for k, point in ((0, self.start), (m - 1, self.goal)):
            sX, sW, _, _ = lay.node(k)
            lbx[sX] = ubx[sX] = point
            lbx[sW] = ubx[sW] = 0.0
        if tf is not None:
            sW = lay.node(0)[1]
            lbx[sW] = ubx[sW] = tf * self.start_velocity   # W = tf X_dot
        lbx[lay.i_mc:lay.i_mc + n], ubx[lay.i_mc:lay.i_mc + n] = self.mc_bounds()
        if lay.free_time:
            lbx[lay.i_tf], ubx[lay.i_tf] = 1e-3, 1e3
        lbx[lay.i_slack:] = 0.0
        lbg, ubg = np.zeros(lay.n_g), np.zeros(lay.n_g)
        lo, hi = lbg[lay.i_limits:], ubg[lay.i_limits:]
        inf = np.full(n, np.inf)
        v_max = inf if relaxed else self.v_max
        speed_lo, speed_hi = [], []
        if lay.elastic:
            t_lo = np.full(n, self.t_min / self.force_s)
            t_hi = np.full(n, self.t_max / self.force_s)
            tau = self.tau_max / self.tau_s
            if lay.speed_rows:
                speed_lo, speed_hi = [-v_max, -inf], [inf, v_max]
            lo[:] = np.tile(np.concatenate([t_lo, -inf, -tau, -inf, [self.z_min],
                                            *speed_lo]), m)
            hi[:] = np.tile(np.concatenate([inf, t_hi, inf, tau, [np.inf], *speed_hi]), m)
            return lbx, ubx, lbg, ubg
        if lay.speed_rows:
            speed_lo, speed_hi = [-v_max], [v_max]
        if lay.tension_rows:
            t_lo = np.full(n, -np.inf if relaxed else self.t_min / self.force_s)
            t_hi = np.full(n, np.inf if relaxed else self.t_max / self.force_s)
            speed_lo, speed_hi = [t_lo, *speed_lo], [t_hi, *speed_hi]
        if speed_lo:
            lo[:] = np.tile(np.concatenate(speed_lo), m)
            hi[:] = np.tile(np.concatenate(speed_hi), m)
        return lbx, ubx, lbg, ubg

    def pack(self, lay, guess, mc, tf, tf_ref=None):
        """Decision vector from a guess (t, X, X_dot, X_ddot, tau) on the mesh of `lay`."""
        _, X, V, A, tau = _resample(guess, lay.m)
        x0 = np.zeros(lay.n_x)
        Z = np.vstack([X, tf * V, tf ** 2 * A, tau / self.tau_s])
        x0[:lay.n_traj] = Z.T.ravel()
        x0[lay.i_mc:lay.i_mc + self.n] = mc
        if lay.free_time:
            x0[lay.i_tf] = tf / tf_ref
        return x0

    def unpack(self, lay, x, tf):
        """Return the node arrays X, X_dot, X_ddot, tau and mc of a decision vector."""
        Z = x[:lay.n_traj].reshape(lay.m, lay.per_node).T
        mc = np.clip(x[lay.i_mc:lay.i_mc + self.n], *self.mc_bounds())
        return Z[0:3], Z[3:6] / tf, Z[6:9] / tf ** 2, Z[9:] * self.tau_s, mc

    def violations(self, X, V, A, tau, mc):
        """
        Limit violations at the nodes, in units of m g (tension), r m g (torque), m and m/s.

        Returns
        -------
        dict
            limit name -> ndarray (n, m) (or (1, m) for the floor), > 0 where violated.
        T, L_dot : ndarray, shape (n, m)
            Tensions and cable speeds.

        """
        T = self.model.cable_tensions(X, V, A, tau, mc)
        L_dot = self.model.kinematics(X, V, A)[1]
        with np.errstate(invalid='ignore'):
            return {'min_tension': (self.t_min - T) / self.force_s,
                    'max_tension': (T - self.t_max) / self.force_s,
                    'max_torque': (np.abs(tau) - self.tau_max[:, None]) / self.tau_s,
                    'min_height': (self.z_min - X[2:3]),
                    'max_speed': np.abs(L_dot) - self.v_max[:, None]}, T, L_dot

    def worst_violation(self, t, X, V, A, tau, mc):
        """Return (scaled size, Violation) of the largest violation at the nodes."""
        table, T, L_dot = self.violations(X, V, A, tau, mc)
        best = (-np.inf, None)
        for name, v in table.items():
            v = np.where(np.isfinite(v), v, -np.inf)
            i, k = np.unravel_index(np.argmax(v), v.shape)
            if v[i, k] > best[0]:
                if name == 'min_height':
                    item = Violation(name, None, float(t[k]), float(X[2, k]), self.z_min)
                elif name == 'max_torque':
                    item = Violation(name, int(i), float(t[k]), float(tau[i, k]),
                                     float(self.tau_max[i]))
                elif name == 'max_speed':
                    item = Violation(name, int(i), float(t[k]), float(L_dot[i, k]),
                                     float(self.v_max[i]))
                else:
                    bound = self.t_min if name == 'min_tension' else self.t_max
                    item = Violation(name, int(i), float(t[k]), float(T[i, k]), bound)
                best = (float(v[i, k]), item)
        return best


def _point(value, name):
    try:
        out = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be three numbers [x, y, z]') from None
    if not np.all(np.isfinite(out)):
        raise ValueError(f'{name} must be finite')
    return out


def _minimum_jerk_guess(task, tf, mc, m):
    """Minimum-jerk motion with inverse-dynamics torques at m uniform nodes."""
    t = np.linspace(0.0, tf, m)
    X, V, A = minimum_jerk(task.start, task.goal, tf, t, task.start_velocity)
    return t, X, V, A, task.model.inverse_dynamics(X, V, A, mc)


def _lowered_guess(task, tf, mc, m, depth):
    """Return the minimum-jerk motion with a dip of `depth` m in z (a second start)."""
    t, X, V, A, _ = _minimum_jerk_guess(task, tf, mc, m)
    s = t / tf
    # a dip with zero rate at both ends: depth * 16 s^2 (1 - s)^2
    X, V, A = X.copy(), V.copy(), A.copy()
    X[2] -= depth * 16.0 * s ** 2 * (1.0 - s) ** 2
    V[2] -= depth * 16.0 * (2 * s - 6 * s ** 2 + 4 * s ** 3) / tf
    A[2] -= depth * 16.0 * (2 - 12 * s + 12 * s ** 2) / tf ** 2
    return t, X, V, A, task.model.inverse_dynamics(X, V, A, mc)


def _resample(guess, m):
    """Interpolate a guess (t, X, X_dot, X_ddot, tau) linearly onto m uniform nodes."""
    t, *arrays = guess
    t = np.asarray(t, dtype=float)
    tn = np.linspace(0.0, t[-1], m)
    if t.size == m and np.allclose(t, tn):
        return (tn, *[np.asarray(a, dtype=float) for a in arrays])
    return (tn, *[np.array([np.interp(tn, t, row) for row in np.asarray(a, dtype=float)])
                  for a in arrays])


_CONVERGED = ('Solve_Succeeded', 'Solved_To_Acceptable_Level')


@dataclass
class _Run:
    """One IPOPT run."""

    x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: str
    iterations: int
    p: np.ndarray = None

    @property
    def converged(self):
        return self.status in _CONVERGED


def _run(task, key, x0, p, bounds, deadline, max_iter, tol, warm=False):
    """Call IPOPT on structure `key` from x0 (`warm`: near a solution); return a _Run."""
    if deadline is not None and time.perf_counter() >= deadline:
        return _Run(x0, np.zeros(_problem(*key)[0].n_g), math.nan, 'time_limit', 0, p)
    solver, callback, lock = _solver(key, float(tol), bool(warm))
    lbx, ubx, lbg, ubg = bounds
    with lock:                      # one IPOPT memory per cached solver: one call at a time
        callback.arm(deadline, int(max_iter))
        try:
            out = solver(x0=np.clip(x0, lbx, ubx), p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        finally:
            reason = callback.reason
            callback.arm(None, None)
        stats = solver.stats()
    status = stats['return_status']
    if status == 'User_Requested_Stop':
        status = reason or status
    x = np.array(out['x']).ravel()
    if not np.all(np.isfinite(x)):
        status = 'not_finite'
    return _Run(x, np.array(out['lam_g']).ravel(), float(out['f']), status,
                int(stats.get('iter_count', 0)), np.asarray(p, dtype=float))


def _solution(task, key, run, tf, status, message):
    """Build a CoarseSolution from an IPOPT run of a fixed-time NLP."""
    lay, _, dg_dmc = _problem(*key)
    X, V, A, tau, mc = task.unpack(lay, run.x, tf)
    t = np.linspace(0.0, tf, lay.m)
    w = trapezoid_weights(lay.m) * tf
    J = float(np.sum(w * np.sum(tau ** 2, axis=0)))
    # the objective is weight J / J_s (+ slacks), so dJ = (J_s / weight) d(objective)
    J_s = tf * task.tau_s ** 2 / (run.p[-1] if lay.elastic else 1.0)
    # co-states at the interval midpoints: psi = dJ/dx = -J_scale lam of the defect rows
    lam = run.lam_g[:lay.i_motion].reshape(lay.N, 6).T
    mid = np.vstack([-J_s * lam[0:3], -J_s * tf * lam[3:6]])
    nodes = np.empty((6, lay.m))
    nodes[:, 1:-1] = 0.5 * (mid[:, 1:] + mid[:, :-1])
    nodes[:, 0] = 1.5 * mid[:, 0] - 0.5 * mid[:, 1]
    nodes[:, -1] = 1.5 * mid[:, -1] - 0.5 * mid[:, -2]
    # mu: the rows holding mc contribute lam dg/dmc per node; their sum is dJ/dmc
    rows = lay.row_nodes()
    contrib = J_s * np.array(dg_dmc(run.x, run.p)) * run.lam_g[:, None]
    per_node = np.zeros((lay.m, task.n))
    np.add.at(per_node, rows[rows >= 0], contrib[rows >= 0])
    rate = per_node.T / w                        # dH/dmc at the nodes
    mu = np.zeros((task.n, lay.m))
    mu[:, 1:] = -np.cumsum(0.5 * (rate[:, 1:] + rate[:, :-1]) * np.diff(t), axis=1)
    return CoarseSolution(status=status, message=message, t=t, X=X, X_dot=V, X_ddot=A,
                          tau=tau, mc=mc, objective=J, psi_1=nodes[0:3], psi_2=nodes[3:6],
                          mu=mu, iterations=run.iterations)


def _mass_start(task, tf, mc_guess):
    """Start masses of a solve: mc_fixed, mc_guess, or the best ones for minimum jerk."""
    if not task.balanced:
        return task.mc_fixed
    if mc_guess is not None:
        mc = np.asarray(mc_guess, dtype=float).reshape(task.n)
        return np.clip(mc, *task.mc_bounds())
    if task.robot.counterweight_max <= 0.0:
        return np.zeros(task.n)      # every mass held at 0 (lsq_linear needs lo < hi)
    t = np.linspace(0.0, tf, 31)
    mc, _ = best_counterweights(task.model, *minimum_jerk(task.start, task.goal, tf, t,
                                                          task.start_velocity), t,
                                task.robot.counterweight_max)
    return mc


def _guess_tuple(guess):
    """Return (t, X, X_dot, X_ddot, tau) and masses (or None) of a user guess."""
    if isinstance(guess, CoarseSolution):
        return (guess.t, guess.X, guess.X_dot, guess.X_ddot, guess.tau), guess.mc
    try:
        t, X, V, A, tau = guess
    except (TypeError, ValueError):
        raise ValueError('guess must be a CoarseSolution or a tuple (t, X, X_dot, X_ddot, '
                         'tau)') from None
    return (t, X, V, A, tau), None


def solve_coarse(robot, start, goal, final_time, *, mc_fixed=None, intervals=30, guess=None,
                 limits=True, max_iter=300, tol=1e-6, time_limit=None, mc_guess=None,
                 start_velocity=None):
    """
    Solve the optimal-control problem coarsely by trapezoidal collocation and IPOPT.

    Minimises J = integral_0^tf tau^T tau dt (eq. 32) between rest at `start` and rest at
    `goal` in time `final_time`, with the counterweights fixed (`mc_fixed`) or optimised
    within 0 <= mc <= counterweight_max (balanced mode, `mc_fixed` None), and, when
    `limits`, T_min <= T_i <= T_max (eq. 15), |tau_i| <= tau_max_i, z >= min_height and
    |L_dot_i| <= v_max_i at the nodes.

    Attempts, until one converges: from `guess` (default: the minimum-jerk motion with
    inverse-dynamics torques; a given guess is first tried as a warm start, which keeps
    IPOPT in its basin, then cold), then from two lowered paths. With limits, an attempt
    that does not converge within `PROBE_ITERATIONS` iterations hands over to a
    least-violation (elastic: the largest violation of each limit minimised) solve from its
    last iterate: a violation left means 'infeasible' (the worst one is named); none gives
    a feasible point from which the original NLP is solved (warm, then cold).

    Parameters
    ----------
    robot : RobotParameters
        The robot, with its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m (not checked against the workspace: `plan` does that).
    final_time : float
        Motion time tf, s.
    mc_fixed : array_like, shape (n,), optional
        Fixed counterweights, kg (fixed mode); None: balanced mode.
    intervals : int
        Number of collocation intervals (the mesh has intervals + 1 nodes).
    guess : CoarseSolution or tuple (t, X, X_dot, X_ddot, tau), optional
        Initial motion (any mesh; interpolated linearly).
    limits : bool
        Enforce the robot's limits (False: the unconstrained problem of the paper).
    max_iter : int
        IPOPT iterations per attempt.
    tol : float
        IPOPT tolerance.
    time_limit : float, optional
        Wall-clock seconds for the whole call.
    mc_guess : array_like, shape (n,), optional
        Start masses of the balanced mode (default: the best masses for the guess's motion,
        or those of a CoarseSolution guess).
    start_velocity : array_like, shape (3,), optional
        X_dot(0), m/s (default: rest).

    Returns
    -------
    CoarseSolution

    Raises
    ------
    ValueError
        For malformed arguments.

    """
    t_start = time.perf_counter()
    tf = float(final_time)
    if not math.isfinite(tf) or tf <= 0.0:
        raise ValueError(f'final_time must be finite and > 0 s, got {final_time}')
    task = _Task(robot, start, goal, mc_fixed, intervals, limits, start_velocity)
    deadline = None if time_limit is None else t_start + float(time_limit)
    result = _solve(task, tf, guess, mc_guess, max_iter, tol, deadline)
    result.solve_time_ms = (time.perf_counter() - t_start) * 1e3
    return result


def _solve(task, tf, guess, mc_guess, max_iter, tol, deadline):
    """
    Run the attempts of `solve_coarse`.

    Without limits: from the guess, then from the lowered paths. With limits: from the guess
    with at most `PROBE_ITERATIONS` iterations (a feasible task converges in far fewer;
    IPOPT's own detection of infeasibility takes hundreds of expensive restoration
    iterations), then the least-violation solve, which is always feasible and converges
    reliably: it either leaves a violation (infeasible) or is itself the constrained optimum
    (an exact penalty), which the original NLP then polishes from there.
    """
    key = task.key()
    lay = _problem(*key)[0]
    p = np.concatenate([task.theta, [tf]])
    bounds = task.bounds(lay, tf=tf)
    if guess is not None:
        motion, guess_mc = _guess_tuple(guess)
        mc0 = _mass_start(task, tf, mc_guess if mc_guess is not None else guess_mc)
    else:
        mc0 = _mass_start(task, tf, mc_guess)
        motion = _minimum_jerk_guess(task, tf, mc0, lay.m)
    log = {'attempts': [], 'iterations': 0}

    def attempt(name, run_key, x0, bnds, iterations=max_iter, warm=False, params=p):
        run = _run(task, run_key, x0, params, bnds, deadline, iterations, tol, warm)
        log['iterations'] += run.iterations
        log['attempts'].append(f'{name}: {run.status}')
        return run

    def finish(run_key, run, status, message):
        out = _solution(task, run_key, run, tf, status,
                        f'{message} ({"; ".join(log["attempts"])})')
        out.attempts, out.iterations = log['attempts'], log['iterations']
        return out

    starts = [('guess', lambda: motion, guess is not None)]
    if guess is not None:
        starts.append(('guess, cold start', lambda: motion, False))
    z_low = max(task.z_min, 0.0) + 0.1
    top = min(task.start[2], task.goal[2])
    for fraction in (0.5, 1.0):
        depth = fraction * (top - z_low)
        if depth > 0.05:
            starts.append((f'lowered path ({depth:.2f} m)',
                           lambda d=depth: _lowered_guess(task, tf, mc0, lay.m, d), False))
    first = None
    for name, make_motion, warm in starts:
        x0 = task.pack(lay, make_motion(), mc0, tf)
        cap = min(max_iter, PROBE_ITERATIONS) if task.has_limits else max_iter
        run = attempt(name, key, x0, bounds, cap, warm)
        if run.converged:
            return finish(key, run, 'success', 'converged')
        first = first or run
        if run.status == 'time_limit':
            return finish(key, first, 'failed', 'no convergence within the time limit')
        if not task.has_limits:
            continue
        # the least-violation solve decides, from the last iterate if it is usable
        key_e = task.key(elastic=True)
        lay_e = _problem(*key_e)[0]
        x_e = np.zeros(lay_e.n_x)
        x_e[:lay.i_slack] = run.x[:lay.i_slack] if run.status != 'not_finite' else x0
        tau_n = x_e[:lay.n_traj].reshape(lay.m, lay.per_node)[:, 9:]
        cost = float(np.sum(trapezoid_weights(lay.m) * np.sum(tau_n ** 2, axis=1)))
        weight = ELASTIC_COST_WEIGHT / max(cost, 1e-6)
        elastic = attempt('least violation', key_e, x_e, task.bounds(lay_e, tf=tf),
                          params=np.append(p, weight))
        if not elastic.converged:
            if elastic.status == 'time_limit':
                return finish(key, first, 'failed', 'no convergence within the time limit')
            continue
        X, V, A, tau, mc = task.unpack(lay_e, elastic.x, tf)
        size, worst = task.worst_violation(np.linspace(0.0, tf, lay.m), X, V, A, tau, mc)
        if size > FEASIBILITY_TOL:
            out = finish(key_e, elastic, 'infeasible', worst.message())
            out.message, out.violation = worst.message(), worst
            return out
        for warm in (True, False):
            polish = attempt('from the least-violation point' + ('' if warm else ', cold'),
                             key, elastic.x[:lay.i_slack], bounds, warm=warm)
            if polish.converged:
                return finish(key, polish, 'success', 'converged')
        return finish(key_e, elastic, 'failed', 'a motion within the limits exists (the '
                      'least-violation solve found one) but IPOPT did not converge from it')
    return finish(key, first, 'failed', 'IPOPT did not converge')


def mass_starts(robot, start, goal, final_time, count=3, seed=0):
    """
    Return start masses for `solve_coarse_multistart`, shape (k, n).

    In order: the best masses for the minimum-jerk motion (least squares, as the default
    start of `solve_coarse`), all zero, all at ``counterweight_max`` (or, if unbounded,
    twice the largest least-squares mass and at least the end-effector mass), then
    seeded random masses within those bounds, `count` in all.
    """
    task = _Task(robot, start, goal, None, 2, False)
    lsq = _mass_start(task, float(final_time), None)
    upper = robot.counterweight_max
    if not math.isfinite(upper):
        upper = max(2.0 * float(np.max(lsq)), robot.mass)
    out = [lsq, np.zeros(robot.n_cables), np.full(robot.n_cables, upper)]
    rng = np.random.default_rng(seed)
    while len(out) < count:
        out.append(rng.uniform(0.0, upper, robot.n_cables))
    unique = []
    for mc in out[:count]:
        if not any(np.allclose(mc, u) for u in unique):
            unique.append(mc)
    return np.array(unique)


def solve_coarse_multistart(robot, start, goal, final_time, *, starts=3, time_limit=None,
                            **options):
    """
    Balanced-mode `solve_coarse` from several start masses, keeping the lowest J.

    J(mc) has several local minima for slow moves and for more than three cables; a few
    starts (`mass_starts`) find the better basins.

    Parameters
    ----------
    robot : RobotParameters
        The robot, with its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m.
    final_time : float
        Motion time tf, s.
    starts : int or array_like, shape (k, n)
        Number of starts from `mass_starts`, or the start masses themselves.
    time_limit : float, optional
        Wall-clock seconds for all starts together.
    **options
        Further keywords of `solve_coarse` (intervals, limits, max_iter, tol, guess).

    Returns
    -------
    CoarseSolution
        The successful solution of lowest J (else the first result); ``attempts`` lists
        every start with its J, ``iterations`` and ``solve_time_ms`` cover all starts.

    """
    t_start = time.perf_counter()
    if 'mc_fixed' in options or 'mc_guess' in options:
        raise ValueError('solve_coarse_multistart is for the balanced mode: it sets the '
                         'start masses itself')
    if np.ndim(starts) == 0:
        masses = mass_starts(robot, start, goal, final_time, int(starts))
    else:
        masses = np.asarray(starts, dtype=float).reshape(-1, robot.n_cables)
    deadline = None if time_limit is None else t_start + float(time_limit)
    best, first, log, iterations = None, None, [], 0
    for mc in masses:
        remaining = None if deadline is None else deadline - time.perf_counter()
        if remaining is not None and remaining <= 0.0:
            log.append(f'start {np.round(mc, 3).tolist()}: skipped (time limit)')
            continue
        result = solve_coarse(robot, start, goal, final_time, mc_guess=mc,
                              time_limit=remaining, **options)
        iterations += result.iterations
        log.append(f'start {np.round(mc, 3).tolist()}: {result.status}, '
                   f'J = {result.objective:.6g}')
        first = first or result
        if result.success and (best is None or result.objective < best.objective):
            best = result
    out = best or first
    out.attempts, out.iterations = log, iterations
    out.solve_time_ms = (time.perf_counter() - t_start) * 1e3
    return out


def fastest_coarse_time(robot, start, goal, *, mc_fixed=None, intervals=30, max_iter=300,
                        tol=1e-6, time_limit=None, final_time_guess=None, check=True):
    """
    Coarse fastest feasible motion time: a minimum-time NLP with the robot's limits.

    The same collocation, constraints and limits as `solve_coarse`, with tf a decision
    variable; the objective is tf (1 + 1e-4 J / (r m g)^2), the small second term making
    the torques unique. Only a finite min_tension, max_torque or max_speed bounds the motion
    time (without them cables may push or pull without bound); else the status is
    'unbounded'.
    If the NLP does not converge from the minimum-jerk motion within 120 iterations (a
    feasible task takes 20-70), `solve_coarse` at a long
    motion time (10 times the guess, at least 10 s) either shows that no motion time
    keeps the limits ('infeasible') or gives a feasible start for a second attempt. The
    result is then checked with `solve_coarse` at tf (1 + 1e-3).

    Parameters
    ----------
    robot : RobotParameters
        The robot and its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m.
    mc_fixed : array_like, shape (n,), optional
        Fixed counterweights, kg; None: balanced mode (masses optimised as well).
    intervals : int
        Collocation intervals.
    max_iter : int
        IPOPT iterations per attempt.
    tol : float
        IPOPT tolerance.
    time_limit : float, optional
        Wall-clock seconds for the whole call.
    final_time_guess : float, optional
        Start value of tf (default from the distance d: 2 sqrt(2 d / g) + 0.2 s).
    check : bool
        Confirm the result by `solve_coarse` at 1.001 tf (its result is ``solution``).

    Returns
    -------
    FastestTime

    """
    t_start = time.perf_counter()
    task = _Task(robot, start, goal, mc_fixed, intervals, True)
    deadline = None if time_limit is None else t_start + float(time_limit)
    log = {'iterations': 0}

    def done(status, message, tf=math.nan, solution=None):
        return FastestTime(status, message, tf, solution, log['iterations'],
                           (time.perf_counter() - t_start) * 1e3)

    def remaining():
        return None if deadline is None else max(deadline - time.perf_counter(), 0.0)

    if not (math.isfinite(task.t_min) or np.any(np.isfinite(task.tau_max))
            or task.speed_rows):
        return done('unbounded', 'none of min_tension, max_torque and max_speed is finite: '
                    'the motion time is not bounded below')
    distance = float(np.linalg.norm(task.goal - task.start))
    tf_ref = float(final_time_guess) if final_time_guess else (
        2.0 * math.sqrt(2.0 * distance / robot.gravity) + 0.2)
    key = task.key(free_time=True)
    lay = _problem(*key)[0]

    def minimum_time(guess, mc, tf_guess, iterations):
        x0 = task.pack(lay, guess, mc, tf_guess, tf_guess)
        p = np.concatenate([task.theta, [tf_guess]])
        run = _run(task, key, x0, p, task.bounds(lay), deadline, iterations, tol)
        log['iterations'] += run.iterations
        return run, tf_guess

    mc0 = _mass_start(task, tf_ref, None)
    run, tf_ref = minimum_time(_minimum_jerk_guess(task, tf_ref, mc0, lay.m), mc0, tf_ref,
                               min(max_iter, MINIMUM_TIME_PROBE_ITERATIONS))
    if not run.converged and run.status != 'time_limit':
        tf_long = max(10.0 * tf_ref, 10.0)
        slow = solve_coarse(robot, start, goal, tf_long, mc_fixed=mc_fixed,
                            intervals=intervals, tol=tol, time_limit=remaining())
        log['iterations'] += slow.iterations
        if slow.status == 'infeasible':
            return done('infeasible', f'no motion time keeps the limits: even in '
                        f'{tf_long:g} s {slow.message}', solution=slow)
        if slow.success:
            run, tf_ref = minimum_time((slow.t, slow.X, slow.X_dot, slow.X_ddot, slow.tau),
                                       slow.mc, tf_long, max_iter)
    if not run.converged:
        reason = 'time limit' if run.status == 'time_limit' else run.status
        return done('failed', f'the minimum-time NLP did not converge ({reason})')
    tf = float(run.x[lay.i_tf] * tf_ref)
    if not check:
        return done('success', 'converged', tf)
    X, V, A, tau, mc = task.unpack(lay, run.x, tf)
    t = np.linspace(0.0, tf, lay.m)
    factor = 1.001
    solution = solve_coarse(robot, start, goal, tf * factor, mc_fixed=mc_fixed,
                            intervals=intervals, tol=tol,
                            guess=(t * factor, X, V / factor, A / factor ** 2, tau),
                            mc_guess=None if mc_fixed is not None else mc,
                            time_limit=remaining())
    log['iterations'] += solution.iterations
    if not solution.success:
        return done('failed', f'the minimum-time solution {tf:.4g} s did not check: '
                    f'solve_coarse at {tf * factor:.4g} s gave {solution.status} '
                    f'({solution.message})', tf, solution)
    return done('success', 'converged', tf, solution)
