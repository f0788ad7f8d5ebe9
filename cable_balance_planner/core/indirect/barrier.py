"""
The barrier control law: the relaxed logarithmic barrier and its per-node Newton method.

The barrier law of `limits.ConstrainedSystem` adds w sum phi(g_k) of the limits' margins
g_k >= 0 to the running cost (Hauser and Saccon, 2006), with phi(s) = -log(s) for
s >= delta, continued below delta by the quadratic with the same value, slope and
curvature at delta (so phi is C2 and finite for any s). Its torques minimise a small
strictly convex function at every node (`newton`, vectorised over the nodes).
"""

import numpy as np

# Newton iterations of the control law, its line-search halvings, and the step (relative to
# the torque scale) below which the last, full Newton step leaves an error of its square.
NEWTON_ITERATIONS = 60
LINE_SEARCH_HALVINGS = 40
NEWTON_TOL = 1e-8
# Relative rounding level of the Newton objective, below which the line search accepts.
ROUNDING = 1e-13


def relaxed_log(g, delta):
    """phi, phi' and phi'' of the relaxed logarithmic barrier, elementwise (NumPy)."""
    log_branch = g >= delta
    safe = np.where(log_branch, g, 1.0)
    u = (g - 2.0 * delta) / delta
    value = np.where(log_branch, -np.log(safe), 0.5 * u ** 2 - 0.5 - np.log(delta))
    d1 = np.where(log_branch, -1.0 / safe, u / delta)
    d2 = np.where(log_branch, 1.0 / safe ** 2, 1.0 / delta ** 2)
    return value, d1, d2


def newton(tau, q, A, b, w, delta):  # noqa: D417 (q, A, b: the terms of the formula)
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
            relaxed_log(g, delta)[0] @ w)

    scale = 1.0 + np.max(np.abs(q), axis=1)
    active = np.arange(x.shape[0])
    for _ in range(NEWTON_ITERATIONS):
        xa, Aa, ba, qa = x[active], A[active], b[active], q[active]
        g = np.einsum('mkn,mn->mk', Aa, xa) + ba
        phi, d1, d2 = relaxed_log(g, delta)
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
