"""
Independent direct-method reference for one set of counterweights over several moves.

A test oracle for `plan_task` and `design_counterweights`: it optimises the motions of K
rest-to-rest moves *and* one common set of counterweights in a single NLP, with IPOPT, and
does not use the planner package. It is built from the building blocks of
``direct_reference.py`` (the model stated on its own in CasADi and the inverse-dynamics
collocation of its ``method='collocation'``): each move's path ``X(t)`` is a C2 quintic
Hermite spline on a uniform grid, the torques are the minimum-norm inverse-dynamics torques
of that spline at every instant, and the cost is integrated with Gauss-Legendre points per
interval; the NLP has no equality constraints, its variables are the common masses and the
node data of every move::

    min   sum_k sum_intervals  integral |tau_k(t)|^2 dt       over mc, Z_1 .. Z_K
    s.t.  mc_lower <= mc <= mc_upper,  rest at the ends of every move (fixed node data)

The motions are feasible by construction, so the objective bounds the continuous optimum
from above; with 24 intervals per move it is accurate to ~1e-9 relative for tf <= 1.5 s
(``direct_reference`` module docstring: ``h^8`` convergence of the collocation).

The starting masses are the bounded least-squares counterweights of all moves'
minimum-jerk motions together (the torques are affine in mc along a given path), the
starting paths those minimum-jerk motions.
"""

import time

import casadi as ca
from direct_reference import (_interval_cost, _inverse_dynamics, _ipopt_options,
                              _minimum_jerk, _model_functions, _N_QUAD)
import numpy as np
from scipy.optimize import lsq_linear

__all__ = ['solve_direct_task']

_CACHE = {}


def _build(n, K, n_int, tol, max_iter):
    """Build the NLP of K moves with n_int intervals each and common masses."""
    _, inv = _model_functions(n)
    cost = _interval_cost(n, inv, _N_QUAD)
    mc = ca.MX.sym('mc', n)
    zs = [ca.MX.sym(f'Z{k}', 9, n_int + 1) for k in range(K)]
    p = ca.MX.sym('p', 3 * n + 5 + K)
    anchors, prm, tfs = p[:3 * n], p[3 * n:3 * n + 5], p[3 * n + 5:]
    z0 = ca.horzcat(*[z[:, :-1] for z in zs])
    z1 = ca.horzcat(*[z[:, 1:] for z in zs])
    h = ca.horzcat(*[ca.repmat(tfs[k] / n_int, 1, n_int) for k in range(K)])
    f = ca.sum2(cost.map(K * n_int)(z0, z1, mc, anchors, prm, h))
    opts = _ipopt_options(tol, max_iter)
    # as in direct_reference._build_collocation: the gradient carries round-off that can keep
    # the dual infeasibility above tol; stop when the objective has stagnated
    opts['ipopt.acceptable_tol'] = max(float(tol), 1e-6)
    opts['ipopt.acceptable_obj_change_tol'] = 1e-13
    opts['ipopt.acceptable_iter'] = 3
    solver = ca.nlpsol('direct_task', 'ipopt',
                       {'x': ca.vertcat(mc, *[ca.vec(z) for z in zs]), 'p': p, 'f': f}, opts)
    check = _interval_cost(n, inv, 2 * _N_QUAD).map(K * n_int)
    return {'solver': solver, 'inv': inv, 'check': check}


def _least_squares_masses(inv, moves, anchors, prm, lo, hi):
    """Bounded least-squares masses of all moves' minimum-jerk motions together."""
    n = lo.size
    rows, rhs = [], []
    for start, goal, tf in moves:
        t = np.linspace(0.0, tf, 101)
        pos, vel, acc = _minimum_jerk(start, goal, t, tf)
        tau0 = _inverse_dynamics(inv, pos, vel, acc, np.zeros(n), anchors, prm)
        cols = [(_inverse_dynamics(inv, pos, vel, acc, np.eye(n)[i], anchors, prm)
                 - tau0).T.ravel() for i in range(n)]
        w = np.full(t.size, tf / (t.size - 1))
        w[[0, -1]] *= 0.5
        sw = np.repeat(np.sqrt(w), n)
        rows.append(np.array(cols).T * sw[:, None])
        rhs.append(-tau0.T.ravel() * sw)
    A, b = np.vstack(rows), np.concatenate(rhs)
    if np.all(lo == hi):
        return lo.copy()
    return np.clip(lsq_linear(A, b, bounds=(lo, hi)).x, lo, hi)


def solve_direct_task(anchors, mass, radius, inertia, damping, gravity, moves, *,
                      counterweights=None, mc_lower=0.0, mc_upper=np.inf, n_intervals=24,
                      tol=1e-10, initial_counterweights=None, max_iter=3000):
    """
    Solve K rest-to-rest moves with one common set of counterweights by a direct method.

    Parameters
    ----------
    anchors : array_like
        ``(n, 3)`` anchor points.
    mass, radius, inertia, damping, gravity : float
        Robot parameters (as ``direct_reference.solve_direct``).
    moves : sequence of (start, goal, final_time)
        The moves.
    counterweights : array_like or None, optional
        Fixed masses, or None to optimise the common masses within the bounds.
    mc_lower, mc_upper : float or array_like, optional
        Bounds of the optimised masses.
    n_intervals : int, optional
        Intervals per move.
    tol : float, optional
        IPOPT tolerance.
    initial_counterweights : array_like or None, optional
        Starting masses; default: least squares over the minimum-jerk motions.
    max_iter : int, optional
        IPOPT iteration limit.

    Returns
    -------
    dict
        ``success``, ``objective`` (total, 12 Gauss points per interval), ``objectives``
        (per move), ``counterweights``, ``message``, ``solve_time_s``.

    """
    tic = time.perf_counter()
    anchors = np.asarray(anchors, dtype=float)
    n, K, N = anchors.shape[0], len(moves), int(n_intervals)
    prm = np.array([mass, radius, inertia, damping, gravity], dtype=float)
    moves = [(np.asarray(s, dtype=float), np.asarray(g, dtype=float), float(tf))
             for s, g, tf in moves]
    if counterweights is None:
        lo = np.broadcast_to(np.asarray(mc_lower, dtype=float), (n,)).copy()
        hi = np.broadcast_to(np.asarray(mc_upper, dtype=float), (n,)).copy()
    else:
        lo = hi = np.asarray(counterweights, dtype=float).reshape(n)
    key = (n, K, N, float(tol), int(max_iter))
    if key not in _CACHE:
        _CACHE[key] = _build(n, K, N, tol, max_iter)
    prob = _CACHE[key]
    if initial_counterweights is not None:
        mc0 = np.clip(np.asarray(initial_counterweights, dtype=float), lo, hi)
    else:
        mc0 = _least_squares_masses(prob['inv'], moves, anchors.ravel(), prm, lo, hi)
    w0, lbx, ubx = [mc0], [lo], [hi]
    for start, goal, tf in moves:
        h = tf / N
        t = np.linspace(0.0, tf, N + 1)
        pos, vel, acc = _minimum_jerk(start, goal, t, tf)
        z = np.vstack([pos, h * vel, h * h * acc])
        lb, ub = np.full(z.shape, -np.inf), np.full(z.shape, np.inf)
        for col, X in ((0, start), (N, goal)):
            lb[0:3, col] = ub[0:3, col] = X
            lb[3:6, col] = ub[3:6, col] = 0.0
        w0.append(z.T.ravel())
        lbx.append(lb.T.ravel())
        ubx.append(ub.T.ravel())
    p = np.concatenate([anchors.ravel(), prm, [tf for *_, tf in moves]])
    solver = prob['solver']
    res = solver(x0=np.concatenate(w0), p=p, lbx=np.concatenate(lbx), ubx=np.concatenate(ubx))
    stats = solver.stats()
    w = np.array(res['x']).ravel()
    mc = np.clip(w[:n], lo, hi)
    zs = w[n:].reshape(K, N + 1, 9)
    z0 = np.hstack([z[:-1].T for z in zs])
    z1 = np.hstack([z[1:].T for z in zs])
    h = np.repeat([tf / N for *_, tf in moves], N)[None, :]
    costs = np.array(prob['check'](z0, z1, mc, anchors.ravel(), prm, h)).ravel()
    objectives = costs.reshape(K, N).sum(axis=1)
    success = bool(stats['success']) or stats['return_status'] == \
        'Search_Direction_Becomes_Too_Small'
    return {'success': success, 'objective': float(objectives.sum()),
            'objectives': objectives, 'counterweights': mc,
            'message': f"{stats['return_status']} after {stats['iter_count']} iterations",
            'solve_time_s': time.perf_counter() - tic}
