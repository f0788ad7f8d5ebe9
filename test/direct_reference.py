"""
Independent direct-method reference solver for the cable-robot balancing problem.

This module is a test oracle.  It states the model of Vezvari & Nikoobin (2017), with the
readings of its formulas given below, on its own in CasADi, and solves the optimal-control
problem with a *direct* method (discretise, then optimise with IPOPT).  It does not use the
planner package, so the tests can compare the planner's indirect (Pontryagin + ``solve_bvp``)
objective with an independently computed one.

Model
-----
End-effector point ``X = [x, y, z]``, ``n >= 3`` cables with anchor points ``P_i``; ``u_i =
(X - P_i) / L_i`` is row ``i`` of ``J`` and ``(J_dot X_dot)_i = (|X_dot|^2 - (u_i . X_dot)^2)
/ L_i``.  With ``D_i = r mc_i + j'/r`` the equation of motion
``M_t X_ddot + N_t + G_t = -J^T tau`` reads

* ``M_t = r m I + J^T diag(D) J``,
* ``N_t = J^T (D * (J_dot X_dot) + (c / r) J X_dot)``,
* ``G_t = r m g e_z + J^T (r g mc)``,

which is ``M_t = r (M + J^T Mc J) + (j'/r) J^T J`` etc. of the notes, regrouped.  The cost is
``integral_0^tf |tau|^2 dt`` with rest-to-rest boundary conditions.  The counterweights
``mc`` are either fixed or free constants with bounds ``mc_lower <= mc <= mc_upper``.

Methods
-------
``method='multiple_shooting'`` (default)
    Decision variables: the state ``(X, X_dot)`` at the ``N + 1`` grid nodes, the torques at
    the nodes and ``mc``.  The torque is *continuous and piecewise linear* in time (linear
    interpolation of the node values); all ``n`` torques are optimised (for ``n > 3`` the
    optimiser finds the minimum-norm torques by itself).  Each interval is integrated with
    Butcher's 7-stage explicit Runge-Kutta method of order 6, in ``ceil(h / 0.025 s)``
    substeps (one substep for ``tf <= 1.5 s`` at ``N = 60``, two for ``tf = 3 s``), the
    torque being evaluated at the stage times.  Continuity constraints link the intervals,
    the boundary states are fixed through variable bounds, and the cost of the
    piecewise-linear torque is integrated exactly: ``sum_k h / 3 (a_k^2 + a_k b_k + b_k^2)``.
``method='collocation'``
    The system is fully actuated, so ``X(t)`` is a flat output.  ``X(t)`` is a C2 quintic
    Hermite spline (node values of ``X``, ``X_dot``, ``X_ddot``), the torques are the
    minimum-norm inverse-dynamics torques of that spline at *every* instant, and the cost is
    integrated with 6 Gauss-Legendre points per interval (reported with 12).  The dynamics
    hold exactly, not only at collocation points, and the NLP has no equality constraints.
    The objective converges like ``h^8``: 20-40 intervals give ~1e-10 relative accuracy for
    ``tf <= 1 s`` and ~1e-7 for ``tf = 3 s``; the default 60 works too.

Why the objective is an upper bound
-----------------------------------
Every admissible control that steers the system from ``start`` to ``goal`` costs at least
the continuous-time optimum ``J*``.  With multiple shooting the returned torques define such
a control on all of ``[0, tf]`` (nothing is projected or interpolated afterwards), and
``objective`` is the exact integral of their square.  The only departure from exact
feasibility is the integration error of the state: :func:`solve_direct` re-integrates the
returned torques with 4x more substeps and reports the terminal state defect in ``message``
(at most 5e-9 in the study below, 1.2e-10 at ``tf <= 1 s``).  Doubling the substeps changes the
objective by at most 5e-11 (``tf = 1 s``) and 6e-9 (``tf = 3 s``) relative on the paper
paths, far below the control-parameterisation gap.  The collocation variant is feasible by
construction; its only error is the quadrature of the smooth integrand.  IPOPT's own
tolerance sets a floor: with ``tol=1e-8`` the constraint violation may put the objective
~2e-9 relative below ``J*`` (seen on paper path 2), and for tiny objectives (``J* < 1e-4``)
``tol=1e-10`` leaves ~1e-12 absolute.

Refinement study (paper robot, ``tol=1e-10``)
---------------------------------------------
16 moves: both paper paths, the bounds example below, and 13 random moves of 0.3-1.0 m
(``numpy.random.default_rng(0)``) between points inside the triangle of the anchors (0.15 m
margin) with ``0.2 <= z <= 1.3``; ``tf`` in {0.3, 1, 3} s; fixed ``mc = 0`` and balanced
with ``mc >= 0``: 96 problems.  Reference ``J*``: collocation with 80 intervals (it agrees
with 40 intervals to < 5e-13 relative for ``tf <= 1 s`` and < 2e-7 for ``tf = 3 s``).
Largest relative excess ``J / J* - 1`` of multiple shooting with ``N`` intervals:

==============  ===============  =========  =========  =========
tf, mode        J* range         N = 60     N = 120    N = 240
==============  ===============  =========  =========  =========
0.3 s, fixed    0.93 - 11        1.1e-08    7.0e-10    3.8e-11
0.3 s, bal.     0.86 - 11        1.1e-08    7.0e-10    4.4e-11
1 s, fixed      0.40 - 1.7       3.0e-08    1.9e-09    1.2e-10
1 s, bal.       0.016 - 0.17     1.8e-08    1.1e-09    7.0e-11
3 s, fixed      1.3 - 2.3        4.9e-07    3.0e-08    1.8e-09
3 s, bal.       4.5e-5 - 7.3e-3  4.1e-06    2.2e-07    1.5e-08
==============  ===============  =========  =========  =========

The excess shrinks ~16x per halving of ``h`` (it is quadratic in the ``O(h^2)`` torque
error); at the default ``N = 60`` it is positive in all 96 problems and at most 4.1e-6, within
the 1e-5 target.  The smallest entries are >= 9e-10 (``N = 60``); at ``N = 240`` three
problems come out below ``J*``, by at most 3e-11 relative, or 1.6e-8 relative (7e-13 absolute)
for the problem with ``J* = 4.5e-5``.  Balanced moves with ``tf = 3 s`` have tiny objectives
(gravity is almost fully compensated) and the largest relative gaps.  Counterweights at
``N = 60`` agree with the reference to 1.7e-8 kg (``tf <= 1 s``) and 1.3e-7 kg (``tf = 3 s``).

Balanced problems can have several local minima (seen only for ``tf = 3 s``, e.g. J = 0.0624
with ``mc = (5.07, 4.76, 0.97)`` against J = 0.00186 with ``mc = (3.17, 2.75, 1.27)``).  If
``initial_counterweights`` is None, a coarse 8-interval collocation problem is solved from
three starts (bounded least-squares counterweights of the minimum-jerk move, 1 kg and 0 kg,
clipped to the bounds) and the best one seeds the solve (~0.1 s).  The initial path is that
coarse spline (balanced) or the minimum-jerk move (fixed), with inverse-dynamics torques.

Paper paths (``tf = 1 s``), default settings
--------------------------------------------
=========  ============  ==============  =================  ============================
path       mode          J (this code)   J (paper)          mc (this code / paper)
=========  ============  ==============  =================  ============================
1          unbalanced    0.61582576      0.6186 (-0.45 %)
1          balanced      0.15907777      0.1600 (-0.58 %)   0.94198 0.09076 2.09610 /
                                                            0.9420  0.0908  2.0961
2          unbalanced    1.54475002      1.5445 (+0.02 %)
2          balanced      0.16864767      0.1691 (-0.27 %)   1.76323 2.82141 2.48505 /
                                                            1.7632  2.8214  2.4851
=========  ============  ==============  =================  ============================

Converged values (collocation, 80 intervals): 0.6158257598, 0.1590777644, 1.5447500011,
0.1686476671.  Bounds: start (0.3, 0, 0.8), goal (-0.3, 0, 0.8), ``tf = 0.4 s``.  Without
bounds the optimum is ``mc = (0.04026, -1.25103, 1.87938)``, ``J = 1.1746785``; with
``mc >= 0`` it is ``mc = (0.03360, 0, 1.86790)``, ``J = 1.2797302`` (``mc_2`` at its bound);
fixed ``mc = 0`` gives ``J = 1.3995604``.  With ``tf = 0.3 s`` and ``mc >= 0`` two masses sit
at 0: ``mc = (0, 0, 1.71323)``, ``J = 2.6220275`` (unbounded: 1.5972929).

Physical limits
---------------
:func:`solve_direct` takes the limits of issue 8 as inequality constraints, all off by
default: ``min_tension <= T_i <= max_tension`` with ``T`` from eq. (15) at the forward-dynamics
acceleration, ``|tau_i| <= max_torque_i``, ``z >= min_height`` and the motor speed limit
``|L_dot_i| <= max_speed_i`` with ``L_dot_i = (X - P_i) . X_dot / |X - P_i|`` (issue 20).  The
torque is piecewise linear, so its bounds are variable bounds at the nodes and hold exactly on
the whole motion; the cable speeds are constrained like the tensions (at the nodes and the
interior substep ends, then checked densely and tightened).
The tensions are constrained at the nodes and, when an interval has ``S > 1`` RK6 substeps
(``tf / N > 0.025 s``), at its interior substep ends (exact states of the integrator); the
height at the nodes (variable bounds) and at the interior substep ends.  Between check points
the continuous motion can cross a tension or floor limit by ``O(h^2)`` (2.6e-3 N on Path 1
with ``min_tension = 5`` at ``N = 60``), so every solve is checked on a dense re-integration of
its torques (``DirectSolution.dense``: 4x finer substeps, ``4 S N + 1`` samples) and repeated,
warm-started, with each violated limit tightened by 1.5x its violation until the dense
samples keep every limit to 1e-9 (at most ``_MAX_TIGHTEN`` re-solves; one or two solves in
all in every case of the study below).  The returned torques then steer the model from ``start`` to
``goal`` within the limits, so ``objective`` stays an upper bound of the continuous
constrained optimum; the tightening costs ``multiplier x tightening``, the ``O(h^2)`` part of
the table.  Forcing interior checks (``S = 3`` at ``tf = 1 s``) makes each interval 3x as
expensive, the same as 3x as many intervals, which also refine the control: on Path 1 with
``min_tension = 5``, ``N = 60, S = 3`` gives ``J / J* - 1 = 1.8e-6`` and ``N = 180, S = 1``
1.8e-7, at the same cost, so only the substeps the accuracy rule asks for are used.

Refinement study with limits (``tol=1e-10``, default settings otherwise; relative excess
``J / J* - 1``; reference ``J*``: ``N = 480`` where given, else the Richardson extrapolation
of ``N = 60, 120, 240`` with their observed order 2.0-2.9; ``paperK`` / ``fourK`` are the
random tasks of ``test_limits_crosscheck.py``, torque limits are fractions of the task's
unconstrained peak torque):

======================================  =============  ========  ========  ========
case                                    J*             N = 60    N = 120   N = 240
======================================  =============  ========  ========  ========
Path 1, fixed, min_tension 0            0.61582577     1.1e-07   4.4e-08   1.5e-08
Path 1, fixed, min_tension 5            0.61683159     3.0e-06   7.0e-07   9.4e-08
Path 1, fixed, max_torque 90 %          0.61596436     1.5e-06   2.7e-08   1.3e-08
Path 1, balanced, min_tension 5         0.1591321 (e)  5.6e-06   9.8e-07   1.7e-07
floor task (tf 5.1 s), min_height 0     2.3800836 (e)  1.3e-06   2.9e-07   6.5e-08
paper1, fixed, T >= 0, 90 % torque      1.2436844 (e)  1.4e-05   1.9e-06   2.4e-07
paper0, balanced, T >= 5, 95 % torque   0.3944548 (e)  1.7e-05   4.4e-06   1.1e-06
four0 (4 cables), fixed, T >= 5, 95 %   1.4252689 (e)  3.0e-06   6.6e-07   1.5e-07
four4 (4 cables), bal., T >= 5, 95 %    0.5390313 (e)  1.5e-04   3.7e-05   9.4e-06
======================================  =============  ========  ========  ========

(e): extrapolated.  ``N = 480`` on Path 1: 0.6158257688, 0.6168315930, 0.6159643571.
The excess shrinks 4-8x per halving of ``h`` (the tightening is ``O(h^2)``, the control
near the junctions of the arcs ``O(h^3)``), and it is positive in every case: a feasible
motion never beats the continuous optimum.  At the default ``N = 60`` it is at most 1.7e-5
except on the most constrained task (four4: the limits raise J by 54 %), 1.5e-4; ``N = 120``
keeps all of them within 4e-5.  So for a 1e-4 comparison use ``N >= 120``, or ``N = 60``
with a refinement where the other method comes out lower (``test_limits_crosscheck.py``
does that).  The tightening at ``N = 60`` was 2.6e-3 N (Path 1, ``min_tension = 5``),
1.2e-3 N (balanced), 3.6e-3 N (four4) and 1.5e-6 m (floor).  Solve times with limits
at ``N = 60`` on the loaded 2-core machine: 1-7 s for ``tf <= 1.5 s`` (2 solves, 15-40 IPOPT
iterations), 20-65 s for the floor task (4 substeps per interval, first call with the NLP
construction).

The fastest feasible motion time, :func:`direct_fastest_time`, bisects on ``tf`` with the
feasibility of this problem (IPOPT converged and the dense samples keep the limits to 1e-7),
starting from the minimum-time NLP (``tf`` free).  A control that is piecewise linear needs
about one interval for a sudden change (the brake after a free fall), so the discrete answer
lies above the continuous one by up to ``~h/3``: 2.3 ms for the vertical drop of 0.8 m with
``min_tension = 0`` (continuous answer sqrt(2 d / g) = 0.40386 s, direct 0.40620 s at
``N = 60``).

Timings
-------
2-core machine shared with other jobs, median of 3, paper paths 1 / 2, seconds:

=================================  ===========  ===========
configuration                      fixed        balanced
=================================  ===========  ===========
multiple_shooting, N=60, 1e-10     0.21 / 0.23  0.46 / 0.31
multiple_shooting, N=200, 1e-8     0.76 / 0.68  1.52 / 1.23
collocation, N=20, 1e-10           0.08 / 0.09  0.39 / 0.33
collocation, N=60, 1e-10           0.28 / 0.39  0.73 / 0.90
collocation, N=200, 1e-8           0.82 / 1.14  2.42 / 1.63
=================================  ===========  ===========

Balanced solves include the ~0.1 s multi-start.  Over the 96-problem study the default
solve took 0.16-0.62 s (median per group), 1.0 s at most.  The NLP is built once per
(method, n, N, substeps, tol, max_iter) and cached in the module: ~0.4 s for multiple
shooting with one substep (``N`` = 60 or 200), ~0.75 s with two, 0.2-0.6 s for collocation,
plus ~0.2 s once for the coarse multi-start problem.  Start, goal, ``tf``, robot parameters
and bounds are NLP parameters or variable bounds, so they need no rebuild.

"""

import copy
from dataclasses import dataclass
import time

import casadi as ca
import numpy as np
from scipy.optimize import lsq_linear

__all__ = ['DirectSolution', 'solve_direct', 'limits_kept', 'FastestTime', 'direct_fastest_time',
           'model_terms', 'inverse_dynamics_residual', 'tensions', 'paper_anchors',
           'PAPER_ROBOT', 'PAPER_PATHS']

PAPER_ROBOT = {'mass': 3.0, 'radius': 0.03, 'inertia': 0.001, 'damping': 0.01, 'gravity': 9.81}
"""Robot parameters of the paper's Table 1 (keyword arguments of :func:`solve_direct`)."""

PAPER_PATHS = {
    1: {'start': (0.5, -0.3, 1.1), 'goal': (-0.1, 0.45, 0.3), 'final_time': 1.0,
        'unbalanced': 0.6186, 'balanced': 0.1600, 'mc': (0.9420, 0.0908, 2.0961)},
    2: {'start': (-0.4, -0.2, 0.55), 'goal': (0.35, 0.05, 1.2), 'final_time': 1.0,
        'unbalanced': 1.5445, 'balanced': 0.1691, 'mc': (1.7632, 2.8214, 2.4851)},
}
"""The paper's two paths (Tables 2 and 5) and its rounded results (Tables 3, 4, 6, 7)."""

_N_MODEL_PARAMS = 5  # m, r, j', c, g
_H_MAX = 0.025  # largest integration substep of the shooting method [s]
_N_QUAD = 6  # Gauss points per interval of the collocation method
_SCREEN_INTERVALS = 8  # intervals of the coarse multi-start of balanced solves
_METHODS = ('multiple_shooting', 'collocation')
_FINE = 4  # substeps of the dense re-integration per substep of the NLP
_VIOLATION_TARGET = 1e-9  # largest dense limit violation accepted without tightening
_MAX_TIGHTEN = 4  # re-solves with tightened limits
_MIN_TIME_WEIGHT = 1e-6  # weight of the effort in the minimum-time objective

# Butcher's 7-stage explicit Runge-Kutta method of order 6.
_RK6_C = (0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0 / 3.0, 0.5, 0.5, 1.0)
_RK6_A = (
    (),
    (1.0 / 3.0,),
    (0.0, 2.0 / 3.0),
    (1.0 / 12.0, 1.0 / 3.0, -1.0 / 12.0),
    (-1.0 / 16.0, 9.0 / 8.0, -3.0 / 16.0, -3.0 / 8.0),
    (0.0, 9.0 / 8.0, -3.0 / 8.0, -3.0 / 4.0, 0.5),
    (9.0 / 44.0, -9.0 / 11.0, 63.0 / 44.0, 18.0 / 11.0, 0.0, -16.0 / 11.0),
)
_RK6_B = (11.0 / 120.0, 0.0, 27.0 / 40.0, 27.0 / 40.0, -4.0 / 15.0, -4.0 / 15.0,
          11.0 / 120.0)

# Quintic Hermite basis on s in [0, 1] (monomial coefficients, lowest degree first) for the
# node data (q0, h v0, h^2 a0, q1, h v1, h^2 a1).
_HERMITE5 = np.array([
    [1.0, 0.0, 0.0, -10.0, 15.0, -6.0],
    [0.0, 1.0, 0.0, -6.0, 8.0, -3.0],
    [0.0, 0.0, 0.5, -1.5, 1.5, -0.5],
    [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],
    [0.0, 0.0, 0.0, -4.0, 7.0, -3.0],
    [0.0, 0.0, 0.0, 0.5, -1.0, 0.5],
])

_CACHE = {}


@dataclass
class DirectSolution:
    """
    Result of :func:`solve_direct`.

    Attributes
    ----------
    success : bool
        IPOPT reported convergence (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    objective : float
        ``integral_0^tf |tau|^2 dt`` of the returned trajectory: exact for the piecewise-linear
        torques of multiple shooting, 12-point Gauss per interval for collocation.
    counterweights : numpy.ndarray
        ``(n,)`` counterweight masses used (the fixed ones, or the optimised ones).
    t : numpy.ndarray
        ``(N + 1,)`` uniform time grid.
    X, X_dot : numpy.ndarray
        ``(3, N + 1)`` position and velocity at the grid nodes.
    tau : numpy.ndarray
        ``(n, N + 1)`` torques at the grid nodes.  Multiple shooting: the torque is the
        linear interpolation of these node values (continuous, piecewise linear).
        Collocation: node values of the inverse-dynamics torque of the quintic spline.
    solve_time_s : float
        Wall time of the :func:`solve_direct` call (including the NLP construction when the
        configuration was not cached yet).
    message : str
        IPOPT status, iteration count and an accuracy check (terminal defect of a finer
        re-integration for multiple shooting, coarse and fine quadrature for collocation).
    violation : dict or None
        Multiple shooting: the largest violation of each limit (``min_tension``,
        ``max_tension``, ``max_torque``, ``min_height``; 0 when kept or off) on the dense
        re-integration ``dense``.
    dense : dict or None
        Multiple shooting: the returned torques re-integrated from ``start`` with 4x more
        substeps, at the nodes and every fine substep end (``4 S N + 1`` points, ``S``
        substeps per interval): ``t``, ``X``, ``X_dot``, ``X_ddot`` (``(3, m)``), ``tau``,
        ``T`` (eq. 15, ``(n, m)``).
    tightening : dict or None
        Multiple shooting: how much the tension and floor limits were tightened to keep them
        on the dense re-integration (``min_tension``, ``max_tension`` per cable,
        ``min_height``).
    return_status : str
        IPOPT's return status of the last solve.
    defect : float
        Multiple shooting: largest terminal state error of the dense re-integration [m, m/s].

    """

    success: bool
    objective: float
    counterweights: np.ndarray
    t: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray
    tau: np.ndarray
    solve_time_s: float
    message: str
    violation: dict = None
    dense: dict = None
    tightening: dict = None
    return_status: str = ''
    defect: float = np.nan


def _sym_solve(mat, rhs):
    """
    Return ``mat^{-1} rhs`` for a symmetric 3x3 matrix stored as its upper triangle.

    Parameters
    ----------
    mat : sequence
        ``(m00, m01, m02, m11, m12, m22)``.
    rhs : sequence
        Right-hand side, three entries.

    Returns
    -------
    tuple
        The three entries of the solution (adjugate formula).

    """
    m00, m01, m02, m11, m12, m22 = mat
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    r0, r1, r2 = rhs
    return ((c00 * r0 + c01 * r1 + c02 * r2) / det,
            (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det)


def _model_functions(n):
    """
    Build the forward and inverse dynamics for ``n`` cables as CasADi functions.

    Parameters
    ----------
    n : int
        Number of cables.

    Returns
    -------
    fwd : casadi.Function
        ``(q, v, tau, mc, P, prm) -> X_ddot`` with ``P`` the flattened ``(n, 3)`` anchors and
        ``prm = (m, r, j', c, g)``.
    inv : casadi.Function
        ``(q, v, a, mc, P, prm) -> tau``, the minimum-norm torques
        ``-J (J^T J)^{-1} (M_t a + N_t + G_t)`` (the unique ones for ``n = 3``).

    """
    q = ca.SX.sym('q', 3)
    v = ca.SX.sym('v', 3)
    a = ca.SX.sym('a', 3)
    tau = ca.SX.sym('tau', n)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    m, r, jp, c, g = (prm[k] for k in range(_N_MODEL_PARAMS))
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    rm = r * m
    mass_mat = [rm, 0, 0, rm, 0, rm]
    jtj = [0] * 6
    rhs = [0, 0, -rm * g]
    force = [rm * a[0], rm * a[1], rm * (a[2] + g)]
    units = []
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for i in range(n):
        d = [q[k] - anchors[3 * i + k] for k in range(3)]
        length = ca.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        u = [d[k] / length for k in range(3)]
        units.append(u)
        l_dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        jdot_v = (vv - l_dot * l_dot) / length
        dd = r * mc[i] + jp / r
        for k, (k1, k2) in enumerate(pairs):
            uu = u[k1] * u[k2]
            mass_mat[k] = mass_mat[k] + dd * uu
            jtj[k] = jtj[k] + uu
        common = dd * jdot_v + (c / r) * l_dot + r * g * mc[i]
        s_fwd = tau[i] + common
        s_inv = dd * (u[0] * a[0] + u[1] * a[1] + u[2] * a[2]) + common
        for k in range(3):
            rhs[k] = rhs[k] - s_fwd * u[k]
            force[k] = force[k] + s_inv * u[k]
    acc = ca.vertcat(*_sym_solve(mass_mat, rhs))
    y = _sym_solve(jtj, force)
    tau_id = ca.vertcat(*[-(u[0] * y[0] + u[1] * y[1] + u[2] * y[2]) for u in units])
    opts = {'cse': True}
    fwd = ca.Function('fwd', [q, v, tau, mc, anchors, prm], [acc], opts)
    inv = ca.Function('inv', [q, v, a, mc, anchors, prm], [tau_id], opts)
    return fwd, inv


def _eq15_functions(n):
    """
    Build the paper's model (eqs. 1-18) in matrix form, and the tensions of eq. (15).

    Written separately from :func:`_model_functions` (which regroups the same terms), so the
    two statements check each other in the oracle's own tests.

    Parameters
    ----------
    n : int
        Number of cables.

    Returns
    -------
    terms : casadi.Function
        ``(q, v, mc, P, prm) -> (M_t, N_t, G_t, J)`` of eq. (18): ``M_t`` 3 x 3, ``N_t`` and
        ``G_t`` 3 x 1, ``J`` n x 3.
    tension : casadi.Function
        ``(q, v, a, tau, mc, P, prm) -> T``, eq. (15):
        ``T = (tau - j' beta_ddot - c beta_dot + r Mc (g + L_ddot)) / r`` with
        ``beta_dot = -J v / r``, ``L_ddot = J_dot v + J a``, ``beta_ddot = -L_ddot / r``.

    """
    q = ca.SX.sym('q', 3)
    v = ca.SX.sym('v', 3)
    a = ca.SX.sym('a', 3)
    tau = ca.SX.sym('tau', n)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    m, r, jp, c, g = (prm[k] for k in range(_N_MODEL_PARAMS))
    pts = ca.reshape(anchors, 3, n).T  # n x 3
    diff = ca.repmat(q.T, n, 1) - pts
    lengths = ca.sqrt(ca.sum2(diff * diff))
    jac = diff / ca.repmat(lengths, 1, 3)  # row i: (X - P_i)^T / L_i
    l_dot = ca.mtimes(jac, v)
    # d/dt of row i: v / L_i - (X - P_i) L_dot_i / L_i^2
    jac_dot = (ca.repmat(v.T, n, 1) - jac * ca.repmat(l_dot, 1, 3)) / ca.repmat(lengths, 1, 3)
    mc_mat = ca.diag(mc)
    mass = m * ca.SX.eye(3)
    m_t = r * (mass + ca.mtimes([jac.T, mc_mat, jac])) + (jp / r) * ca.mtimes(jac.T, jac)
    n_t = ca.mtimes(jac.T, ca.mtimes((jp / r) * jac_dot + r * ca.mtimes(mc_mat, jac_dot)
                                     + (c / r) * jac, v))
    g_t = r * (ca.vertcat(0, 0, m * g) + ca.mtimes(jac.T, mc * g))
    terms = ca.Function('terms', [q, v, mc, anchors, prm], [m_t, n_t, g_t, jac], {'cse': True})
    l_ddot = ca.mtimes(jac_dot, v) + ca.mtimes(jac, a)
    beta_dot = -l_dot / r
    beta_ddot = -l_ddot / r
    tension = (tau - jp * beta_ddot - c * beta_dot + r * mc * (g + l_ddot)) / r
    ten = ca.Function('tension', [q, v, a, tau, mc, anchors, prm], [tension], {'cse': True})
    return terms, ten


def _tension_of_state(n, fwd):
    """Return ``(q, v, tau, mc, P, prm) -> T``: eq. (15) at the acceleration of ``fwd``."""
    _, ten = _eq15_functions(n)
    q = ca.SX.sym('q', 3)
    v = ca.SX.sym('v', 3)
    tau = ca.SX.sym('tau', n)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    acc = fwd(q, v, tau, mc, anchors, prm)
    return ca.Function('tension_x', [q, v, tau, mc, anchors, prm],
                       [ten(q, v, acc, tau, mc, anchors, prm)], {'cse': True})


def _interval_integrator(n, fwd, substeps, all_states=False):
    """
    Build the flow map of one control interval with linearly interpolated torques.

    Parameters
    ----------
    n : int
        Number of cables.
    fwd : casadi.Function
        Forward dynamics from :func:`_model_functions`.
    substeps : int
        Number of RK6 steps per interval.
    all_states : bool, optional
        Return the state after every substep (``6 x substeps``) instead of the final one.

    Returns
    -------
    casadi.Function
        ``(x0, tau0, tau1, mc, P, prm, h) -> x1`` for the state ``x = (X, X_dot)``.

    """
    x0 = ca.SX.sym('x0', 6)
    u0 = ca.SX.sym('u0', n)
    u1 = ca.SX.sym('u1', n)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    h = ca.SX.sym('h')

    def rhs(x, s):
        return ca.vertcat(x[3:], fwd(x[:3], x[3:], u0 + s * (u1 - u0), mc, anchors, prm))

    x = x0
    dt = h / substeps
    ds = 1.0 / substeps
    states = []
    for j in range(substeps):
        ks = []
        for ci, ai in zip(_RK6_C, _RK6_A):
            xi = x
            for kk, aij in zip(ks, ai):
                if aij != 0.0:
                    xi = xi + (dt * aij) * kk
            ks.append(rhs(xi, (j + ci) * ds))
        x = x + dt * sum(bi * kk for bi, kk in zip(_RK6_B, ks) if bi != 0.0)
        states.append(x)
    out = ca.horzcat(*states) if all_states else x
    return ca.Function('phi', [x0, u0, u1, mc, anchors, prm, h], [out], {'cse': True})


def _hermite_basis(s, order):
    """
    Evaluate the ``order``-th s-derivative of the quintic Hermite basis.

    Parameters
    ----------
    s : array_like
        Points in ``[0, 1]``.
    order : int
        Derivative order (0, 1 or 2).

    Returns
    -------
    numpy.ndarray
        ``(len(s), 6)`` basis values.

    """
    coef = _HERMITE5
    for _ in range(order):
        coef = coef[:, 1:] * np.arange(1, coef.shape[1])
    powers = np.vander(np.atleast_1d(s), coef.shape[1], increasing=True)
    return powers @ coef.T


def _interval_cost(n, inv, n_quad):
    """
    Build the Gauss-Legendre cost of one quintic-Hermite interval.

    Parameters
    ----------
    n : int
        Number of cables.
    inv : casadi.Function
        Inverse dynamics from :func:`_model_functions`.
    n_quad : int
        Number of Gauss points.

    Returns
    -------
    casadi.Function
        ``(z0, z1, mc, P, prm, h) -> cost`` with the scaled node data
        ``z = (X, h X_dot, h^2 X_ddot)``.

    """
    xg, wg = np.polynomial.legendre.leggauss(n_quad)
    s = 0.5 * (xg + 1.0)
    b0, b1, b2 = (_hermite_basis(s, k) for k in range(3))
    z0 = ca.SX.sym('z0', 9)
    z1 = ca.SX.sym('z1', 9)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    h = ca.SX.sym('h')
    data = ca.horzcat(z0[0:3], z0[3:6], z0[6:9], z1[0:3], z1[3:6], z1[6:9])
    cost = 0
    for j in range(n_quad):
        tau = inv(ca.mtimes(data, b0[j]), ca.mtimes(data, b1[j]) / h,
                  ca.mtimes(data, b2[j]) / (h * h), mc, anchors, prm)
        cost = cost + 0.5 * wg[j] * ca.dot(tau, tau)
    return ca.Function('cost', [z0, z1, mc, anchors, prm, h], [h * cost], {'cse': True})


def _ipopt_options(tol, max_iter):
    """Return the IPOPT options shared by both methods."""
    return {'ipopt.tol': float(tol), 'ipopt.max_iter': int(max_iter),
            'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
            'ipopt.mu_strategy': 'adaptive', 'ipopt.bound_relax_factor': 0.0}


def _parameter_symbols(n, n_int):
    """Return the NLP parameter vector and its parts (anchors, model parameters, h)."""
    p = ca.MX.sym('p', 3 * n + _N_MODEL_PARAMS + 1)
    return p, p[:3 * n], p[3 * n:3 * n + _N_MODEL_PARAMS], p[-1] / n_int


def _interval_checks(n, fwd, substeps):
    """
    Build the flow map of one interval together with its limit check points.

    Returns
    -------
    casadi.Function
        ``(x0, tau0, tau1, mc, P, prm, h) -> (x1, T, z, v)``: the end state, the tensions
        (eq. 15) ``n x substeps`` at the interval's start and at its interior substep ends,
        the heights ``1 x (substeps - 1)`` and the cable speeds ``n x (substeps - 1)`` at the
        interior substep ends.

    """
    phi = _interval_integrator(n, fwd, substeps, all_states=True)
    ten = _tension_of_state(n, fwd)
    x0 = ca.SX.sym('x0', 6)
    u0 = ca.SX.sym('u0', n)
    u1 = ca.SX.sym('u1', n)
    mc = ca.SX.sym('mc', n)
    anchors = ca.SX.sym('P', 3 * n)
    prm = ca.SX.sym('prm', _N_MODEL_PARAMS)
    h = ca.SX.sym('h')
    traj = phi(x0, u0, u1, mc, anchors, prm, h)
    tensions = [ten(x0[:3], x0[3:], u0, mc, anchors, prm)]
    for j in range(1, substeps):
        frac = j / substeps
        x = traj[:, j - 1]
        tensions.append(ten(x[:3], x[3:], u0 + frac * (u1 - u0), mc, anchors, prm))
    heights = traj[2, :substeps - 1]
    rate = _cable_speed_function(n)
    speeds = ca.horzcat(*[rate(traj[:3, j], traj[3:, j], anchors) for j in range(substeps - 1)])
    return ca.Function('phi_checks', [x0, u0, u1, mc, anchors, prm, h],
                       [traj[:, substeps - 1], ca.horzcat(*tensions), heights, speeds],
                       {'cse': True})


def _cable_speed_function(n):
    """
    Return ``(q, v, P) -> L_dot``: the rates of the cable lengths ``L_i = |X - P_i|``.

    ``L_dot_i = (X - P_i) . X_dot / L_i`` (``n x 1``), the cable speed that the motor speed
    limit ``|L_dot_i| <= max_speed_i`` bounds.
    """
    q = ca.SX.sym('q', 3)
    v = ca.SX.sym('v', 3)
    anchors = ca.SX.sym('P', 3 * n)
    rates = []
    for i in range(n):
        d = q - anchors[3 * i:3 * i + 3]
        rates.append(ca.dot(d, v) / ca.norm_2(d))
    return ca.Function('cable_speed', [q, v, anchors], [ca.vertcat(*rates)])


def _build_shooting(n, n_int, substeps, tol, max_iter, tension=False, floor=False,
                    free_tf=False, speed=False):
    """
    Build the multiple-shooting NLP (variables: mc, node states, node torques).

    ``tension`` / ``floor`` / ``speed`` add the tensions (eq. 15) at the nodes and at the
    interior substep ends, the height at the interior substep ends and the cable speeds at the
    nodes and the interior substep ends, as constraints (their bounds are set per solve; the
    heights at the nodes are variable bounds).  ``free_tf`` appends ``tf`` to
    the variables and minimises ``tf + _MIN_TIME_WEIGHT * effort`` (the minimum-time problem
    of :func:`direct_fastest_time`).
    """
    fwd, inv = _model_functions(n)
    checks = (tension or floor or speed) and substeps > 1
    mc = ca.MX.sym('mc', n)
    xs = ca.MX.sym('X', 6, n_int + 1)
    us = ca.MX.sym('U', n, n_int + 1)
    p, anchors, prm, h = _parameter_symbols(n, n_int)
    variables = [mc, ca.vec(xs), ca.vec(us)]
    if free_tf:
        tf = ca.MX.sym('tf')
        h = tf / n_int
        variables.append(tf)
    ten = _tension_of_state(n, fwd)
    if checks:
        phi = _interval_checks(n, fwd, substeps)
        x_end, t_in, z_in, v_in = phi.map(n_int)(xs[:, :-1], us[:, :-1], us[:, 1:], mc,
                                                 anchors, prm, h)
    else:
        phi = _interval_integrator(n, fwd, substeps)
        x_end = phi.map(n_int)(xs[:, :-1], us[:, :-1], us[:, 1:], mc, anchors, prm, h)
    ua, ub = us[:, :-1], us[:, 1:]
    effort = h / 3.0 * ca.sum1(ca.sum2(ua * ua + ua * ub + ub * ub))
    cons = [ca.vec(x_end - xs[:, 1:])]
    n_tension = n_floor = 0
    if tension:
        if checks:
            cons.append(ca.vec(t_in))
            n_tension = substeps * n_int
        else:
            cons.append(ca.vec(ten.map(n_int)(xs[:3, :-1], xs[3:, :-1], us[:, :-1], mc,
                                              anchors, prm)))
            n_tension = n_int
        cons.append(ten(xs[:3, -1], xs[3:, -1], us[:, -1], mc, anchors, prm))
        n_tension += 1
    if floor and checks:
        cons.append(ca.vec(z_in))
        n_floor = (substeps - 1) * n_int
    n_speed = 0
    if speed:
        cons.append(ca.vec(_cable_speed_function(n).map(n_int + 1)(xs[:3, :], xs[3:, :],
                                                                   anchors)))
        n_speed = n_int + 1
        if checks:
            cons.append(ca.vec(v_in))
            n_speed += (substeps - 1) * n_int
    nlp = {'x': ca.vertcat(*variables), 'p': p,
           'f': tf + _MIN_TIME_WEIGHT * effort if free_tf else effort,
           'g': ca.vertcat(*cons)}
    solver = ca.nlpsol('direct_shooting', 'ipopt', nlp, _ipopt_options(tol, max_iter))
    check = _interval_integrator(n, fwd, _FINE * substeps, all_states=True)
    return {'solver': solver, 'inv': inv, 'check': check, 'fwd': fwd, 'tension': ten,
            'n_tension': n_tension, 'n_floor': n_floor, 'n_speed': n_speed,
            'free_tf': free_tf, 'substeps': substeps, 'speed': _cable_speed_function(n)}


def _build_collocation(n, n_int, tol, max_iter):
    """Build the inverse-dynamics collocation NLP (variables: mc, scaled node data)."""
    _, inv = _model_functions(n)
    cost = _interval_cost(n, inv, _N_QUAD)
    mc = ca.MX.sym('mc', n)
    zs = ca.MX.sym('Z', 9, n_int + 1)
    p, anchors, prm, h = _parameter_symbols(n, n_int)
    f = ca.sum2(cost.map(n_int)(zs[:, :-1], zs[:, 1:], mc, anchors, prm, h))
    opts = _ipopt_options(tol, max_iter)
    # The gradient of this unconstrained NLP carries round-off of up to ~1e-8 (it grows like
    # 1 / h), which can keep the dual infeasibility above tol: stop when the objective has
    # stagnated (relative change < 1e-13) for three iterates with an NLP error below 1e-6.
    opts['ipopt.acceptable_tol'] = max(float(tol), 1e-6)
    opts['ipopt.acceptable_obj_change_tol'] = 1e-13
    opts['ipopt.acceptable_iter'] = 3
    solver = ca.nlpsol('direct_collocation', 'ipopt',
                       {'x': ca.vertcat(mc, ca.vec(zs)), 'p': p, 'f': f}, opts)
    check = _interval_cost(n, inv, 2 * _N_QUAD).map(n_int)
    return {'solver': solver, 'inv': inv, 'check': check}


def _minimum_jerk(start, goal, t, tf, v0=None):
    """
    Return position, velocity and acceleration ``(3, len(t))`` of the minimum-jerk move.

    From rest, or from the velocity ``v0`` (zero acceleration at both ends, rest at the
    goal): the quintic's coefficients solved here from its six end conditions.
    """
    s = t / tf
    if v0 is None or not np.any(v0):
        d = (goal - start)[:, None]
        pos = start[:, None] + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        vel = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / tf
        acc = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / tf ** 2
        return pos, vel, acc
    x0, x1 = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    v = np.asarray(v0, dtype=float) * tf
    # p(s) = x0 + v s + c3 s^3 + c4 s^4 + c5 s^5 with p(1) = x1, p'(1) = 0, p''(1) = 0
    ends = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])
    rhs = np.vstack([x1 - x0 - v, -v, np.zeros(3)])
    c3, c4, c5 = np.linalg.solve(ends, rhs)
    pos = (x0[:, None] + v[:, None] * s + c3[:, None] * s ** 3 + c4[:, None] * s ** 4
           + c5[:, None] * s ** 5)
    vel = (v[:, None] + 3 * c3[:, None] * s ** 2 + 4 * c4[:, None] * s ** 3
           + 5 * c5[:, None] * s ** 4) / tf
    acc = (6 * c3[:, None] * s + 12 * c4[:, None] * s ** 2 + 20 * c5[:, None] * s ** 3) / tf ** 2
    return pos, vel, acc


def _initial_path(case, t):
    """
    Return the initial guess of position, velocity and acceleration at times ``t``.

    The coarse spline of the balanced multi-start when there is one, else the minimum-jerk
    move.
    """
    nodes = case.get('guess')
    if nodes is None:
        return _minimum_jerk(case['start'], case['goal'], t, case['tf'], case['v0'])
    m = nodes.shape[1] - 1
    h = case['tf'] / m
    k = np.clip(np.floor(t / h).astype(int), 0, m - 1)
    s = t / h - k
    data = np.concatenate([nodes[:, k], nodes[:, k + 1]])  # (18, len(t))
    out = []
    for order in range(3):
        basis = _hermite_basis(s, order)  # (len(t), 6)
        val = sum(data[3 * j:3 * j + 3] * basis[:, j] for j in range(6))
        out.append(val / h ** order)
    return tuple(out)


def _inverse_dynamics(inv, pos, vel, acc, mc, anchors, prm):
    """Evaluate the minimum-norm inverse-dynamics torques ``(n, k)`` at ``k`` points."""
    return np.array(inv.map(pos.shape[1])(pos, vel, acc, mc, anchors, prm))


def _initial_counterweights(inv, start, goal, tf, anchors, prm, lo, hi, v0=None):
    """
    Return bounded least-squares counterweights for the minimum-jerk move.

    The torques are affine in ``mc`` along a given path, so the cost of the minimum-jerk path
    is a quadratic function of ``mc``; its bounded minimiser is a good initial guess.
    """
    n = lo.size
    n_pts = 101
    t = np.linspace(0.0, tf, n_pts)
    pos, vel, acc = _minimum_jerk(start, goal, t, tf, v0)
    tau0 = _inverse_dynamics(inv, pos, vel, acc, np.zeros(n), anchors, prm)
    cols = []
    for i in range(n):
        tau_i = _inverse_dynamics(inv, pos, vel, acc, np.eye(n)[i], anchors, prm)
        cols.append((tau_i - tau0).T.ravel())
    weights = np.full(n_pts, tf / (n_pts - 1))
    weights[[0, -1]] *= 0.5
    sqrt_w = np.repeat(np.sqrt(weights), n)
    amat = np.array(cols).T * sqrt_w[:, None]
    bvec = -tau0.T.ravel() * sqrt_w
    mc = np.clip(np.zeros(n), lo, hi)
    free = lo < hi
    if np.any(free):
        bvec = bvec - amat[:, ~free] @ mc[~free]
        res = lsq_linear(amat[:, free], bvec, bounds=(lo[free], hi[free]))
        mc[free] = res.x
    return np.clip(mc, lo, hi)


def _screen_counterweights(inv, case):
    """
    Pick the initial counterweights of a balanced solve by a cheap multi-start.

    The balanced problem can have several local minima (seen for ``tf = 3 s``).  A coarse
    collocation problem (``_SCREEN_INTERVALS`` intervals) is solved from the least-squares
    counterweights of the minimum-jerk move, from 1 kg and from 0 kg (all clipped to the
    bounds).

    Returns
    -------
    mc : numpy.ndarray
        Counterweights of the lowest coarse objective.
    nodes : numpy.ndarray
        Scaled node data of its coarse spline (initial guess of the path).

    """
    lo, hi = case['lo'], case['hi']
    starts = [_initial_counterweights(inv, case['start'], case['goal'], case['tf'],
                                      case['anchors'], case['prm'], lo, hi, case['v0'])]
    for value in (1.0, 0.0):
        cand = np.clip(np.full(lo.size, value), lo, hi)
        if all(np.abs(cand - s).max() > 1e-6 for s in starts):
            starts.append(cand)
    key = ('collocation', case['n'], _SCREEN_INTERVALS, 1e-8, 200)
    if key not in _CACHE:
        _CACHE[key] = _build_collocation(case['n'], _SCREEN_INTERVALS, 1e-8, 200)
    coarse = dict(case, n_int=_SCREEN_INTERVALS, guess=None)
    best = None
    for mc0 in starts:
        coarse['mc0'] = mc0
        out = _run_collocation(_CACHE[key], coarse)
        if out['success'] and (best is None or out['objective'] < best['objective']):
            best = out
    if best is None:
        return starts[0], None
    return best['counterweights'], best['nodes']


def _boundary_bounds(w0, n, lo, hi, offset_end, start, goal, start_rate):
    """
    Return variable bounds: mc bounds and fixed boundary states (first 6 after mc).

    ``start_rate``: the start velocity in the NLP's units (rest at the goal).
    """
    lbx = np.full(w0.size, -np.inf)
    ubx = np.full(w0.size, np.inf)
    lbx[:n] = lo
    ubx[:n] = hi
    for i0, pos, rate in ((n, start, start_rate), (offset_end, goal, 0.0)):
        lbx[i0:i0 + 3] = ubx[i0:i0 + 3] = pos
        lbx[i0 + 3:i0 + 6] = ubx[i0 + 3:i0 + 6] = rate
    return lbx, ubx


def _shooting_guess(prob, case, t):
    """Return the initial NLP variables: a previous solution, the coarse spline or min-jerk."""
    anchors, prm = case['anchors'], case['prm']
    prev = case.get('previous')
    if prev is not None:
        # The previous solution's path, traversed in the new time: same node positions,
        # velocities scaled by tf_old / tf_new, inverse-dynamics torques of the scaled motion.
        speed = prev.t[-1] / case['tf']
        s_old = t * prev.t[-1] / case['tf']
        pos = np.array([np.interp(s_old, prev.t, row) for row in prev.X])
        vel = speed * np.array([np.interp(s_old, prev.t, row) for row in prev.X_dot])
        tau_old = np.array([np.interp(s_old, prev.t, row) for row in prev.tau])
        acc = np.array(prob['fwd'].map(t.size)(pos, vel / speed, tau_old,
                                               prev.counterweights, anchors, prm))
        acc = speed ** 2 * acc
        mc0 = np.clip(prev.counterweights, case['lo'], case['hi'])
    else:
        pos, vel, acc = _initial_path(case, t)
        mc0 = case['mc0']
    u0 = _inverse_dynamics(prob['inv'], pos, vel, acc, mc0, anchors, prm)
    w0 = np.concatenate([mc0, np.vstack([pos, vel]).T.ravel(), u0.T.ravel()])
    if prob['free_tf']:
        w0 = np.append(w0, case['tf'])
    return w0


def _shooting_bounds(prob, case, w0, delta):
    """Return ``lbx, ubx, lbg, ubg`` with the limits tightened by ``delta``."""
    n, n_int = case['n'], case['n_int']
    lim = case['limits']
    lbx, ubx = _boundary_bounds(w0, n, case['lo'], case['hi'], n + 6 * n_int, case['start'],
                                case['goal'], case['v0'])
    i_u = n + 6 * (n_int + 1)
    lbx[i_u:i_u + n * (n_int + 1)] = np.tile(-lim['max_torque'], n_int + 1)
    ubx[i_u:i_u + n * (n_int + 1)] = np.tile(lim['max_torque'], n_int + 1)
    z_floor = lim['min_height'] + delta['min_height']
    for k in range(1, n_int):
        lbx[n + 6 * k + 2] = z_floor
    if prob['free_tf']:
        lbx[-1], ubx[-1] = case['tf_range']
    lbg, ubg = [np.zeros(6 * n_int)], [np.zeros(6 * n_int)]
    if prob['n_tension']:
        lbg.append(np.tile(lim['min_tension'] + delta['min_tension'], prob['n_tension']))
        ubg.append(np.tile(lim['max_tension'] - delta['max_tension'], prob['n_tension']))
    if prob['n_floor']:
        lbg.append(np.full(prob['n_floor'], z_floor))
        ubg.append(np.full(prob['n_floor'], np.inf))
    if prob['n_speed']:
        v_max = lim['max_speed'] - delta['max_speed']
        lbg.append(np.tile(-v_max, prob['n_speed']))
        ubg.append(np.tile(v_max, prob['n_speed']))
    return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)


def _dense_shooting(prob, case, mc, x_start, us, h):
    """
    Re-integrate the piecewise-linear torques with ``_FINE`` x more substeps.

    Returns
    -------
    dict
        ``t, X, X_dot, X_ddot, tau, T`` at the nodes and at every fine substep end
        (``_FINE * substeps * N + 1`` points), and the per-cable violations of each limit.

    """
    n_int = case['n_int']
    anchors, prm = case['anchors'], case['prm']
    fine = _FINE * prob['substeps']
    x = np.asarray(x_start, dtype=float)
    states, taus = [x[:, None]], [us[:, :1]]
    frac = np.arange(1, fine + 1) / fine
    for k in range(n_int):
        traj = np.array(prob['check'](x, us[:, k], us[:, k + 1], mc, anchors, prm, h))
        states.append(traj)
        taus.append(us[:, k:k + 1] * (1.0 - frac) + us[:, k + 1:k + 2] * frac)
        x = traj[:, -1]
    xs = np.hstack(states)
    tau = np.hstack(taus)
    m = xs.shape[1]
    t = np.concatenate([[0.0], (np.arange(n_int)[:, None] + frac[None, :]).ravel() * h])
    acc = np.array(prob['fwd'].map(m)(xs[:3], xs[3:], tau, mc, anchors, prm))
    ten = np.array(prob['tension'].map(m)(xs[:3], xs[3:], tau, mc, anchors, prm))
    l_dot = np.array(prob['speed'].map(m)(xs[:3], xs[3:], anchors))
    lim = case['limits']
    viol = {'min_tension': np.max(lim['min_tension'][:, None] - ten, axis=1),
            'max_tension': np.max(ten - lim['max_tension'][:, None], axis=1),
            'max_torque': np.max(np.abs(tau) - lim['max_torque'][:, None], axis=1),
            'min_height': np.array([np.max(lim['min_height'] - xs[2])]),
            'max_speed': np.max(np.abs(l_dot) - lim['max_speed'][:, None], axis=1)}
    viol = {key: np.maximum(val, 0.0) for key, val in viol.items()}
    return {'t': t, 'X': xs[:3], 'X_dot': xs[3:], 'X_ddot': acc, 'tau': tau, 'T': ten,
            'L_dot': l_dot, 'violation': viol}


def _run_shooting(prob, case):
    """
    Solve the multiple-shooting NLP and post-process its result.

    With tension or floor limits the solve is repeated (up to ``_MAX_TIGHTEN`` times) with
    those limits tightened by 1.5 x the violation found on the dense re-integration, until
    it is below ``_VIOLATION_TARGET``.
    """
    n, n_int = case['n'], case['n_int']
    t = np.linspace(0.0, case['tf'], n_int + 1)
    w0 = _shooting_guess(prob, case, t)
    delta = {'min_tension': np.zeros(n), 'max_tension': np.zeros(n), 'min_height': 0.0,
             'max_speed': np.zeros(n)}
    solver = prob['solver']
    iterations, passes = 0, 0
    while True:
        passes += 1
        lbx, ubx, lbg, ubg = _shooting_bounds(prob, case, w0, delta)
        res = solver(x0=np.clip(w0, lbx, ubx), p=case['p'], lbx=lbx, ubx=ubx, lbg=lbg,
                     ubg=ubg)
        stats = solver.stats()
        iterations += stats['iter_count']
        w = np.array(res['x']).ravel()
        tf = float(w[-1]) if prob['free_tf'] else case['tf']
        h = tf / n_int
        mc = np.clip(w[:n], case['lo'], case['hi'])
        xs = w[n:n + 6 * (n_int + 1)].reshape(n_int + 1, 6).T
        us = w[n + 6 * (n_int + 1):n + (6 + n) * (n_int + 1)].reshape(n_int + 1, n).T
        dense = _dense_shooting(prob, case, mc, xs[:, 0], us, h)
        viol = dense['violation']
        worst = max(viol['min_tension'].max(), viol['max_tension'].max(),
                    viol['min_height'].max(), viol['max_speed'].max())
        if not stats['success'] or worst <= _VIOLATION_TARGET or passes > _MAX_TIGHTEN:
            break
        for key in delta:
            delta[key] = delta[key] + np.where(viol[key] > _VIOLATION_TARGET,
                                               1.5 * viol[key], 0.0).reshape(
                                                   np.shape(delta[key]))
        w0 = w
    ua, ub = us[:, :-1], us[:, 1:]
    objective = float(h / 3.0 * np.sum(ua * ua + ua * ub + ub * ub))
    defect = np.abs(np.concatenate([dense['X'][:, -1], dense['X_dot'][:, -1]])
                    - np.concatenate([case['goal'], np.zeros(3)])).max()
    violation = {key: float(val.max()) for key, val in viol.items()}
    msg = ('multiple_shooting: %s after %d iterations in %d solve(s) (%d RK6 substeps per '
           'interval); terminal state defect of a %dx finer re-integration: %.2e; largest '
           'limit violation on it: %.2e'
           % (stats['return_status'], iterations, passes, prob['substeps'], _FINE, defect,
              max(violation.values())))
    return {'success': bool(stats['success']), 'objective': objective, 'counterweights': mc,
            't': np.linspace(0.0, tf, n_int + 1), 'X': xs[:3], 'X_dot': xs[3:], 'tau': us,
            'message': msg, 'dense': dense, 'violation': violation,
            'tightening': {key: np.array(val, dtype=float) for key, val in delta.items()},
            'return_status': stats['return_status'], 'defect': defect}


def _run_collocation(prob, case):
    """Solve the inverse-dynamics collocation NLP and post-process its result."""
    n, n_int, tf = case['n'], case['n_int'], case['tf']
    anchors, prm = case['anchors'], case['prm']
    t = np.linspace(0.0, tf, n_int + 1)
    h = tf / n_int
    pos, vel, acc = _initial_path(case, t)
    w0 = np.concatenate([case['mc0'], np.vstack([pos, h * vel, h * h * acc]).T.ravel()])
    lbx, ubx = _boundary_bounds(w0, n, case['lo'], case['hi'], n + 9 * n_int, case['start'],
                                case['goal'], h * case['v0'])
    solver = prob['solver']
    res = solver(x0=w0, p=case['p'], lbx=lbx, ubx=ubx)
    stats = solver.stats()
    w = np.array(res['x']).ravel()
    mc = np.clip(w[:n], case['lo'], case['hi'])
    zs = w[n:].reshape(n_int + 1, 9).T
    objective = float(np.sum(np.array(prob['check'](zs[:, :-1], zs[:, 1:], mc, anchors,
                                                    prm, h))))
    xq, xv, xa = zs[0:3], zs[3:6] / h, zs[6:9] / (h * h)
    us = _inverse_dynamics(prob['inv'], xq, xv, xa, mc, anchors, prm)
    msg = ('collocation: %s after %d iterations; objective %.12g with %d and %.12g with %d '
           'Gauss points per interval' % (stats['return_status'], stats['iter_count'],
                                          objective, 2 * _N_QUAD, float(res['f']), _N_QUAD))
    success = bool(stats['success'])
    if stats['return_status'] == 'Search_Direction_Becomes_Too_Small':
        # A tiny Newton step at the round-off floor of the gradient: converged if the final
        # dual infeasibility is small.
        inf_du = stats.get('iterations', {}).get('inf_du', [np.inf])
        success = bool(inf_du) and inf_du[-1] < 1e-6
    return {'success': success, 'objective': objective, 'counterweights': mc,
            't': t, 'X': xq, 'X_dot': xv, 'tau': us, 'message': msg, 'nodes': zs}


def _as_vector(value, n, name):
    """Broadcast a scalar or ``(n,)`` array to a float ``(n,)`` array."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 1 or arr.size not in (1, n):
        raise ValueError('%s must be a scalar or have %d entries' % (name, n))
    return np.broadcast_to(arr.reshape(-1), (n,)).copy()


def _limit_vectors(n, min_tension, max_tension, max_torque, min_height, max_speed=np.inf):
    """Validate the limits and return them as a dict of ``(n,)`` arrays and a float."""
    lim = {'min_tension': _as_vector(min_tension, n, 'min_tension'),
           'max_tension': _as_vector(max_tension, n, 'max_tension'),
           'max_torque': _as_vector(max_torque, n, 'max_torque'),
           'min_height': float(min_height),
           'max_speed': _as_vector(max_speed, n, 'max_speed')}
    if np.any(np.isnan(np.concatenate([lim['min_tension'], lim['max_tension'],
                                       lim['max_torque'], lim['max_speed']]))) or np.isnan(
                                           lim['min_height']):
        raise ValueError('limits must not be NaN')
    if (np.any(lim['min_tension'] >= lim['max_tension']) or np.any(lim['max_torque'] <= 0.0)
            or np.any(lim['max_speed'] <= 0.0)):
        raise ValueError('need min_tension < max_tension, max_torque > 0 and max_speed > 0')
    return lim


def _solve(anchors, params, start, goal, final_time, counterweights, mc_lower, mc_upper,
           n_intervals, tol, method, initial_counterweights, max_iter, substeps=None,
           limits=None, previous=None, tf_range=None, start_velocity=None):
    """
    Implement :func:`solve_direct`.

    ``substeps`` overrides the RK6 substep rule, ``limits`` is the dict of
    :func:`_limit_vectors` (None: no limits), ``previous`` a :class:`DirectSolution` whose
    path (time-scaled) is the initial guess, and ``tf_range`` = ``(lo, hi)`` makes ``tf`` free
    (the minimum-time problem; ``final_time`` is then its initial guess).
    """
    tic = time.perf_counter()
    anchors = np.asarray(anchors, dtype=float)
    if anchors.ndim != 2 or anchors.shape[1] != 3 or anchors.shape[0] < 3:
        raise ValueError('anchors must be an (n, 3) array with n >= 3')
    if method not in _METHODS:
        raise ValueError('method must be one of %s, not %r' % (_METHODS, method))
    n = anchors.shape[0]
    tf = float(final_time)
    n_int = int(n_intervals)
    if not tf > 0.0 or n_int < 1:
        raise ValueError('final_time must be > 0 and n_intervals >= 1')
    if limits is None:
        limits = _limit_vectors(n, -np.inf, np.inf, np.inf, -np.inf)
    tension_on = bool(np.any(np.isfinite(limits['min_tension']))
                      or np.any(np.isfinite(limits['max_tension'])))
    floor_on = bool(np.isfinite(limits['min_height']))
    speed_on = bool(np.any(np.isfinite(limits['max_speed'])))
    any_limit = (tension_on or floor_on or speed_on
                 or bool(np.any(np.isfinite(limits['max_torque']))))
    if method != 'multiple_shooting' and (any_limit or tf_range is not None):
        raise ValueError('limits and the minimum-time problem need multiple_shooting')
    case = {'n': n, 'n_int': n_int, 'tf': tf, 'anchors': anchors.ravel(),
            'prm': np.asarray(params, dtype=float),
            'start': np.asarray(start, dtype=float).reshape(3),
            'goal': np.asarray(goal, dtype=float).reshape(3),
            'v0': (np.zeros(3) if start_velocity is None
                   else np.asarray(start_velocity, dtype=float).reshape(3)),
            'limits': limits, 'previous': previous, 'tf_range': tf_range}
    case['p'] = np.concatenate([case['anchors'], case['prm'], [tf]])
    if counterweights is None:
        lo = _as_vector(mc_lower, n, 'mc_lower')
        hi = _as_vector(mc_upper, n, 'mc_upper')
        if np.any(lo > hi):
            raise ValueError('mc_lower must not exceed mc_upper')
    else:
        lo = hi = _as_vector(counterweights, n, 'counterweights')
    case['lo'], case['hi'] = lo, hi
    if method == 'multiple_shooting':
        tf_max = tf if tf_range is None else max(tf, tf_range[1])
        if substeps is None:
            substeps = max(1, int(np.ceil(tf_max / n_int / _H_MAX - 1e-9)))
        case['substeps'] = int(substeps)
        key = (method, n, n_int, case['substeps'], float(tol), int(max_iter), tension_on,
               floor_on, tf_range is not None, speed_on)
        if key not in _CACHE:
            _CACHE[key] = _build_shooting(n, n_int, case['substeps'], tol, max_iter,
                                          tension_on, floor_on, tf_range is not None,
                                          speed_on)
        run = _run_shooting
    else:
        key = (method, n, n_int, float(tol), int(max_iter))
        if key not in _CACHE:
            _CACHE[key] = _build_collocation(n, n_int, tol, max_iter)
        run = _run_collocation
    prob = _CACHE[key]
    if counterweights is not None:
        case['mc0'] = lo.copy()
    elif initial_counterweights is not None:
        case['mc0'] = np.clip(_as_vector(initial_counterweights, n, 'initial_counterweights'),
                              lo, hi)
    elif previous is not None:
        case['mc0'] = np.clip(previous.counterweights, lo, hi)
    else:
        case['mc0'], case['guess'] = _screen_counterweights(prob['inv'], case)
    out = run(prob, case)
    return DirectSolution(success=out['success'], objective=out['objective'],
                          counterweights=out['counterweights'], t=out['t'],
                          X=np.array(out['X']), X_dot=np.array(out['X_dot']),
                          tau=np.array(out['tau']), solve_time_s=time.perf_counter() - tic,
                          message=out['message'], violation=out.get('violation'),
                          dense=out.get('dense'), tightening=out.get('tightening'),
                          return_status=out.get('return_status', ''),
                          defect=out.get('defect', np.nan))


def solve_direct(anchors, mass, radius, inertia, damping, gravity, start, goal, final_time, *,
                 counterweights=None, mc_lower=0.0, mc_upper=np.inf, n_intervals=60,
                 tol=1e-10, method='multiple_shooting', initial_counterweights=None,
                 max_iter=3000, min_tension=-np.inf, max_tension=np.inf, max_torque=np.inf,
                 min_height=-np.inf, initial_guess=None, start_velocity=None,
                 max_speed=np.inf):
    """
    Solve the minimum-effort point-to-point problem by a direct method.

    With physical limits (all off by default) the problem is the constrained one:
    ``min_tension <= T_i(t) <= max_tension`` (eq. 15), ``|tau_i(t)| <= max_torque``,
    ``z(t) >= min_height`` and ``|L_dot_i(t)| <= max_speed_i`` on the whole of ``[0, tf]``, see
    the module docstring.

    Parameters
    ----------
    anchors : array_like
        ``(n, 3)`` anchor (pulley) points ``P_i``, ``n >= 3``.
    mass, radius, inertia, damping, gravity : float
        End-effector mass ``m`` [kg], pulley radius ``r`` [m], pulley inertia ``j'``
        [kg m^2], viscous damping ``c`` [N m s] and gravity ``g`` [m/s^2].
    start, goal : array_like
        End-effector positions at ``t = 0`` and ``t = final_time`` (rest to rest, unless
        ``start_velocity``).
    final_time : float
        Duration ``tf`` [s].
    counterweights : array_like or None, optional
        ``(n,)`` fixed counterweight masses (zeros: unbalanced robot), or None to optimise them
        (balanced mode).
    mc_lower, mc_upper : float or array_like, optional
        Bounds of the optimised counterweights (scalars or ``(n,)``), balanced mode only.
    n_intervals : int, optional
        Number ``N`` of uniform intervals.
    tol : float, optional
        IPOPT tolerance.
    method : {'multiple_shooting', 'collocation'}, optional
        Transcription, see the module docstring.
    initial_counterweights : array_like or None, optional
        Initial guess of the optimised counterweights (clipped to the bounds); default: the
        bounded least-squares counterweights of the minimum-jerk move.
    max_iter : int, optional
        IPOPT iteration limit.
    min_tension, max_tension : float or array_like, optional
        Cable tension limits [N], one value or one per cable (``-inf`` / ``inf``: off).
    max_torque : float or array_like, optional
        Motor saturation [N m], ``|tau_i| <= max_torque_i`` (``inf``: off).
    min_height : float, optional
        The floor [m]: ``z(t) >= min_height`` (``-inf``: off).
    initial_guess : DirectSolution or None, optional
        A previous multiple-shooting solution whose path, traversed in ``final_time``, and
        counterweights are the initial guess (skips the multi-start).
    start_velocity : array_like or None, optional
        ``(3,)`` end-effector velocity at ``t = 0`` [m/s] (None: rest).
    max_speed : float or array_like, optional
        Motor speed limit [m/s of cable], ``|L_dot_i| <= max_speed_i`` (``inf``: off).

    Returns
    -------
    DirectSolution
        The discrete solution; ``objective`` is an upper bound of the continuous optimum up to
        the integration error reported in ``message`` (with limits: as long as ``violation``
        is 0, see the module docstring).

    """
    params = (mass, radius, inertia, damping, gravity)
    n = np.asarray(anchors).shape[0]
    limits = _limit_vectors(n, min_tension, max_tension, max_torque, min_height, max_speed)
    args = (anchors, params, start, goal, final_time, counterweights, mc_lower, mc_upper,
            n_intervals, tol, method, initial_counterweights, max_iter)
    # with REMEMBER (the test session), the same problem asked again (another test module,
    # the same task) gets a copy of the first answer, which IPOPT would give again (its
    # ``solve_time_s`` is the first's; benchmarks that time the oracle leave it off)
    key = (_memo_key((*args, limits, start_velocity)) if REMEMBER and initial_guess is None
           else None)
    if key in _SOLVED:
        return copy.deepcopy(_SOLVED[key])
    sol = _solve(*args, limits=limits, previous=initial_guess, start_velocity=start_velocity)
    if key is not None:
        _SOLVED[key] = copy.deepcopy(sol)
    return sol


# Whether solve_direct remembers its answers by their arguments (`_memo_key`); the test
# session's conftest.py turns it on.
REMEMBER = False
_SOLVED = {}


def _memo_key(value):
    """Return a hashable key of nested arguments (numbers and arrays by their values)."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, dict):
        return tuple((k, _memo_key(v)) for k, v in sorted(value.items()))
    if isinstance(value, (tuple, list)) and any(
            v is None or isinstance(v, (str, dict, tuple, list)) for v in value):
        return tuple(_memo_key(v) for v in value)
    try:
        array = np.asarray(value, dtype=float)
    except ValueError:      # a sequence of arrays of different shapes
        return tuple(_memo_key(v) for v in value)
    return ('array', array.shape, array.tobytes())


@dataclass
class FastestTime:
    """
    Result of :func:`direct_fastest_time`.

    Attributes
    ----------
    time : float
        The smallest motion time found feasible [s] (upper end of the final bracket).
    lower : float
        The largest motion time found infeasible [s] (0 if none was tried);
        ``time - lower <= tol`` when ``success``.
    success : bool
        A bracket of width ``<= tol`` was found.
    min_time_nlp : float
        ``tf`` of the minimum-time NLP (NaN if it did not converge).
    solution : DirectSolution
        The minimum-effort solution at ``time``.
    trials : list of (float, bool)
        Every motion time tried and whether it was feasible, in order.

    """

    time: float
    lower: float
    success: bool
    min_time_nlp: float
    solution: DirectSolution
    trials: list


def limits_kept(sol):
    """Return whether a limited solve converged with a dense violation below 1e-7."""
    return bool(sol.success and max(sol.violation.values()) < 1e-7 and sol.defect < 1e-5)


def direct_fastest_time(anchors, mass, radius, inertia, damping, gravity, start, goal, *,
                        counterweights=None, mc_lower=0.0, mc_upper=np.inf,
                        min_tension=-np.inf, max_tension=np.inf, max_torque=np.inf,
                        min_height=-np.inf, tol=1e-3, n_intervals=60, tf_guess=1.0,
                        tf_max=30.0, max_iter=200, ipopt_tol=1e-8, max_speed=np.inf):
    """
    Return the smallest motion time for which the direct problem with the limits is feasible.

    Feasible means: :func:`solve_direct` with the limits converges and its dense
    re-integration violates no limit by more than 1e-7.  First a feasible time is found
    (``tf_guess``, doubled until feasible, at most ``tf_max``); then the minimum-time NLP
    (``tf`` free, objective ``tf + 1e-6 effort``) started from that solution gives a
    candidate ``tf_mt``; ``tf_mt + tol / 2`` is tried, then times below the smallest feasible
    one in doubling steps (``tol``, ``2 tol``, ...) until one is infeasible (the minimum-time
    NLP is run once more if they get below its answer: it can stop at a local minimum), and a
    bisection between the largest infeasible and the smallest feasible time closes the
    bracket to ``tol``.  Every solve starts from the smallest feasible solution found so far,
    traversed in the new time; a solve that needs more than ``max_iter`` iterations counts as
    infeasible.

    Parameters
    ----------
    anchors, mass, radius, inertia, damping, gravity, start, goal
        As for :func:`solve_direct`.
    counterweights, mc_lower, mc_upper
        As for :func:`solve_direct` (None: balanced mode, the masses are free).
    min_tension, max_tension, max_torque, min_height, max_speed
        The limits, as for :func:`solve_direct`.
    tol : float, optional
        Width of the final bracket [s].
    n_intervals : int, optional
        Intervals of every solve.
    tf_guess, tf_max : float, optional
        First motion time tried, and the largest one tried when searching a feasible one.
    max_iter, ipopt_tol : optional
        IPOPT iteration limit and tolerance of every solve.

    Returns
    -------
    FastestTime
        See there.

    """
    params = (mass, radius, inertia, damping, gravity)
    n = np.asarray(anchors).shape[0]
    limits = _limit_vectors(n, min_tension, max_tension, max_torque, min_height, max_speed)
    trials = []

    def attempt(tf, previous):
        sol = _solve(anchors, params, start, goal, tf, counterweights, mc_lower, mc_upper,
                     n_intervals, ipopt_tol, 'multiple_shooting', None, max_iter,
                     limits=limits, previous=previous)
        ok = limits_kept(sol)
        trials.append((float(tf), ok))
        return sol, ok

    tf = float(tf_guess)
    best, lower = None, 0.0
    while best is None:
        sol, ok = attempt(tf, None)
        if ok:
            best, upper = sol, tf
        elif 2.0 * tf > tf_max:
            raise ValueError('no feasible motion time up to tf_max = %g s' % tf_max)
        else:
            lower, tf = tf, 2.0 * tf

    def min_time(previous, tf_hi):
        mt = _solve(anchors, params, start, goal, tf_hi, counterweights, mc_lower, mc_upper,
                    n_intervals, ipopt_tol, 'multiple_shooting', None, max_iter,
                    limits=limits, previous=previous, tf_range=(max(lower, 1e-3), tf_hi))
        return float(mt.t[-1]) if limits_kept(mt) else np.nan

    tf_mt = min_time(best, upper)
    if lower + tol < tf_mt + 0.5 * tol < upper:
        sol, ok = attempt(tf_mt + 0.5 * tol, best)
        if ok:
            best, upper = sol, tf_mt + 0.5 * tol
    # walk down from the smallest feasible time in doubling steps until one is infeasible
    # (the minimum-time NLP may stop at a local minimum: if the walk gets below it, the NLP
    # is run once more from there)
    step, restarted = tol, False
    while upper - lower > tol:
        tf = max(upper - step, 0.5 * (lower + upper))
        sol, ok = attempt(tf, best)
        if not ok:
            lower = tf
            break
        best, upper, step = sol, tf, 2.0 * step
        if not restarted and np.isfinite(tf_mt) and upper < tf_mt - tol:
            restarted = True
            tf_new = min_time(best, upper)
            if lower + tol < tf_new + 0.5 * tol < upper:
                sol, ok = attempt(tf_new + 0.5 * tol, best)
                if ok:
                    best, upper, step = sol, tf_new + 0.5 * tol, tol
    while upper - lower > tol:
        tf = 0.5 * (lower + upper)
        sol, ok = attempt(tf, best)
        if ok:
            best, upper = sol, tf
        else:
            lower = tf
    return FastestTime(time=upper, lower=lower, success=upper - lower <= tol,
                       min_time_nlp=tf_mt, solution=best, trials=trials)


def model_terms(anchors, mass, radius, inertia, damping, gravity, counterweights, X, X_dot):
    """
    Evaluate the matrices of eq. (18) of the paper at ``m`` states.

    Parameters
    ----------
    anchors : array_like
        ``(n, 3)`` anchor points.
    mass, radius, inertia, damping, gravity : float
        As for :func:`solve_direct`.
    counterweights : array_like
        ``(n,)`` masses.
    X, X_dot : array_like
        ``(3, m)`` positions and velocities.

    Returns
    -------
    M_t : numpy.ndarray
        ``(m, 3, 3)``.
    N_t, G_t : numpy.ndarray
        ``(3, m)``.
    J : numpy.ndarray
        ``(m, n, 3)``.

    """
    anchors = np.asarray(anchors, dtype=float)
    n = anchors.shape[0]
    X = np.asarray(X, dtype=float).reshape(3, -1)
    X_dot = np.asarray(X_dot, dtype=float).reshape(3, -1)
    terms, _ = _eq15_functions(n)
    prm = np.array([mass, radius, inertia, damping, gravity], dtype=float)
    mc = _as_vector(counterweights, n, 'counterweights')
    out = [terms(X[:, k], X_dot[:, k], mc, anchors.ravel(), prm) for k in range(X.shape[1])]
    m_t = np.array([np.array(o[0]) for o in out])
    n_t = np.array([np.array(o[1]).ravel() for o in out]).T
    g_t = np.array([np.array(o[2]).ravel() for o in out]).T
    jac = np.array([np.array(o[3]) for o in out])
    return m_t, n_t, g_t, jac


def inverse_dynamics_residual(anchors, mass, radius, inertia, damping, gravity,
                              counterweights, X, X_dot, X_ddot, tau):
    """
    Return ``M_t X_ddot + N_t + G_t + J^T tau`` (eq. 18) at ``m`` samples, ``(3, m)`` [N m].

    Zero when the torques ``tau`` ``(n, m)`` produce the motion; see :func:`model_terms`.
    """
    m_t, n_t, g_t, jac = model_terms(anchors, mass, radius, inertia, damping, gravity,
                                     counterweights, X, X_dot)
    acc = np.asarray(X_ddot, dtype=float).reshape(3, -1)
    tau = np.asarray(tau, dtype=float)
    return (np.einsum('kij,jk->ik', m_t, acc) + n_t + g_t
            + np.einsum('kni,nk->ik', jac, tau.reshape(jac.shape[1], -1)))


def tensions(anchors, mass, radius, inertia, damping, gravity, counterweights, X, X_dot,
             X_ddot, tau):
    """
    Return the cable tensions of eq. (15) at ``m`` samples, ``(n, m)`` [N].

    ``T = (tau - j' beta_ddot - c beta_dot + r Mc (g + L_ddot)) / r`` with the given motion
    ``X, X_dot, X_ddot`` ``(3, m)`` and torques ``tau`` ``(n, m)``.
    """
    anchors = np.asarray(anchors, dtype=float)
    n = anchors.shape[0]
    _, ten = _eq15_functions(n)
    prm = np.array([mass, radius, inertia, damping, gravity], dtype=float)
    mc = _as_vector(counterweights, n, 'counterweights')
    X = np.asarray(X, dtype=float).reshape(3, -1)
    m = X.shape[1]
    return np.array(ten.map(m)(X, np.asarray(X_dot, dtype=float).reshape(3, m),
                               np.asarray(X_ddot, dtype=float).reshape(3, m),
                               np.asarray(tau, dtype=float).reshape(n, m), mc,
                               anchors.ravel(), prm))


def paper_anchors(a=2.0, h=1.5):
    """
    Return the paper's anchor points (eq. 1).

    Parameters
    ----------
    a : float, optional
        Side of the equilateral triangle of anchors [m].
    h : float, optional
        Height of the anchors [m].

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` array with rows ``P1, P2, P3``.

    """
    b = np.sqrt(a ** 2 - (a / 2.0) ** 2)
    return np.array([[-a / 2.0, -b / 3.0, h], [a / 2.0, -b / 3.0, h], [0.0, 2.0 * b / 3.0, h]])


if __name__ == '__main__':
    for number, path in PAPER_PATHS.items():
        for mode, fixed in (('unbalanced', np.zeros(3)), ('balanced', None)):
            sol = solve_direct(paper_anchors(), start=path['start'], goal=path['goal'],
                               final_time=path['final_time'], counterweights=fixed,
                               **PAPER_ROBOT)
            print('path %d %-10s J = %.8f (paper %.4f)  mc = %s  %.2f s  %s'
                  % (number, mode, sol.objective, path[mode],
                     np.array2string(sol.counterweights, precision=5), sol.solve_time_s,
                     'ok' if sol.success else 'FAILED'))
        print('path %d paper mc = %s' % (number, path['mc']))
