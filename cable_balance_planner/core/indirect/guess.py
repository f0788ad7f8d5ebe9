"""
Initial guesses of the boundary value problem, eqs. (24)-(27) read backwards.

`minimum_jerk` gives the motion of the guess (rest-to-rest, or from a start velocity);
`best_counterweights` the masses that suit it best; `initial_guess` turns a motion into
states, co-states and mu (torques by inverse dynamics, psi_2 through the inverse control
law, psi_1 from the psi_2 equation);
`rescale_time` stretches a solution of another motion time into a continuation guess.
"""

from types import SimpleNamespace

import numpy as np
from scipy.optimize import lsq_linear

from .pmp import N_CORE

# A coarse mass within this of a bound (kg) starts the BVP held at the bound.
MASS_BOUND_TOL = 1e-6


def minimum_jerk(start, goal, final_time, t, start_velocity=None):
    """
    Minimum-jerk motion to a rest point, the motion of the initial guess.

    The quintic with X(0) = start, X_dot(0) = v_0, X_ddot(0) = 0 and rest at the goal:
    X(s) = start + v_0 tf s + D (10 s^3 - 15 s^4 + 6 s^5) + v_0 tf (4 s^3 - 7 s^4 + 3 s^5),
    s = t / tf, D = goal - start - v_0 tf (for v_0 = 0 the rest-to-rest minimum-jerk motion).

    Parameters
    ----------
    start, goal : ndarray, shape (3,)
        Positions at t = 0 and t = final_time (at rest there).
    final_time : float
        Motion time tf.
    t : ndarray, shape (m,)
        Times in [0, tf].
    start_velocity : ndarray, shape (3,), optional
        Velocity at t = 0 (default: rest).

    Returns
    -------
    X, X_dot, X_ddot : ndarray, shape (3, m)

    """
    s = t / final_time
    d = (np.asarray(goal) - np.asarray(start))[:, None]
    X = start[:, None] + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    X_dot = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / final_time
    X_ddot = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / final_time ** 2
    if start_velocity is not None and np.any(start_velocity):
        w = np.asarray(start_velocity, dtype=float)[:, None] * final_time
        # the v_0 terms of the quintic: w (s - 6 s^3 + 8 s^4 - 3 s^5), w = v_0 tf
        X = X + w * (s - 6 * s ** 3 + 8 * s ** 4 - 3 * s ** 5)
        X_dot = X_dot + w * (1 - 18 * s ** 2 + 32 * s ** 3 - 15 * s ** 4) / final_time
        X_ddot = X_ddot + w * (-36 * s + 96 * s ** 2 - 60 * s ** 3) / final_time ** 2
    return X, X_dot, X_ddot


def reference_motion(ends, final_time, t):
    """Return `minimum_jerk` between the boundary conditions `ends` (an Ends)."""
    return minimum_jerk(ends.start, ends.goal, final_time, t, ends.start_velocity)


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


def unbalanced_effort(model, ends, final_time, nodes=101):
    """
    J (eq. 32) of the minimum-jerk motion without counterweights: the effort's scale.

    The inverse-dynamics torques of `minimum_jerk` with mc = 0, integrated by the
    trapezoidal rule on `nodes` uniform nodes, (N m)^2 s.
    """
    t = np.linspace(0.0, final_time, nodes)
    tau = model.inverse_dynamics(*reference_motion(ends, final_time, t),
                                 np.zeros(model.robot.n_cables))
    power = np.sum(tau ** 2, axis=0)
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))


def initial_guess(system, model, ends, final_time, mc, t):
    """
    Build the initial guess of y on the mesh t from the minimum-jerk motion.

    Torques come from inverse dynamics, psi_2 from the inverse control law
    psi_2 = 2 M_t (J^T J)^{-1} J^T tau (eq. 27), psi_1 from the psi_2 equation
    psi_2' = -dH/dX_dot (eq. 25) and mu by integrating mu' = -dH/dmc from mu(0) = 0.

    Returns
    -------
    ndarray, shape (12 + n, m)

    """
    X, X_dot, X_ddot = reference_motion(ends, final_time, t)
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


def coarse_guess(coarse, robot, *, balanced):
    """
    Turn a coarse direct solution into a start of the BVP.

    Returns
    -------
    SimpleNamespace
        ``sol.x`` (m,), ``sol.y`` (12 + n, m), ``mc`` (n,) and ``free`` (n,) bool: the
        masses strictly inside their bounds are free (balanced mode).

    """
    mc = np.clip(coarse.mc, 0.0, robot.counterweight_max)
    if balanced:
        free = (mc > MASS_BOUND_TOL) & (mc < robot.counterweight_max - MASS_BOUND_TOL)
    else:
        free = np.zeros(mc.size, bool)
    return SimpleNamespace(sol=SimpleNamespace(x=coarse.t, y=coarse.state()), mc=mc,
                           free=free)
