"""
Kinematics and dynamics of the suspended cable robot, eqs. (1)-(18).

This module is the one statement of the model. Every function takes CasADi symbols for a
single time instant and a `symbolic_robot` (whose parameters are symbols too) and returns
CasADi expressions; the numerical, vectorised evaluation over time nodes and every
derivative the solver needs are generated from these expressions (see `RobotModel` and
`pmp.py`), never typed a second time. The robot's numbers enter at evaluation time as the
parameter vector ``theta`` (`robot_theta`), so one compiled model serves every robot with
the same number of cables.

Symbols (paper notation, n cables):

==========  ===========  ====================================================
symbol      shape        meaning
==========  ===========  ====================================================
X           (3,)         end-effector position [x, y, z], m
X_dot       (3,)         end-effector velocity, m/s
X_ddot      (3,)         end-effector acceleration, m/s^2
mc          (n,)         counterweight masses, kg (Mc = diag(mc))
tau         (n,)         pulley (motor) torques, N m
L           (n,)         cable lengths, m (eq. 2)
J           (n, 3)       cable Jacobian dL/dX (eq. 3)
beta        (n,)         pulley angles, rad (eq. 5)
M_t         (3, 3)       inertia matrix (eq. 18)
N_t         (3,)         Coriolis, centrifugal and damping terms (eq. 18)
G_t         (3,)         gravity terms (eq. 18)
T           (n,)         cable tensions, N (eq. 15)
==========  ===========  ====================================================
"""

from types import SimpleNamespace

import casadi as ca
import numpy as np


def cable_lengths(X, robot):
    """Cable lengths L_i = ||X - P_i||, eq. (2). Returns SX shape (n, 1)."""
    D = ca.repmat(ca.reshape(X, 1, 3), robot.n_cables, 1) - robot.P
    return ca.sqrt(ca.sum2(D ** 2))


def cable_jacobian(X, robot):
    """Jacobian J = dL/dX, row i = (X - P_i)^T / L_i, eq. (3). Returns SX shape (n, 3)."""
    return ca.jacobian(cable_lengths(X, robot), X)


def jacobian_rate(X, X_dot, robot):
    """Time derivative J_dot of the Jacobian along X_dot. Returns SX shape (n, 3)."""
    J = cable_jacobian(X, robot)
    return ca.reshape(ca.jtimes(ca.vec(J), X, X_dot), robot.n_cables, 3)


def pulley_angles(X, robot):
    """Pulley angles beta_i = (L0_i - L_i) / r, eq. (5). Returns SX shape (n, 1)."""
    return (robot.L0 - cable_lengths(X, robot)) / robot.pulley_radius


def inertia_matrix(X, mc, robot):
    """M_t = r (M + J^T Mc J) + (j'/r) J^T J, eq. (18) with d(beta)/dX = -J/r."""
    J = cable_jacobian(X, robot)
    r, j = robot.pulley_radius, robot.pulley_inertia
    return r * (robot.mass * ca.SX.eye(3) + J.T @ ca.diag(mc) @ J) + (j / r) * (J.T @ J)


def coriolis_terms(X, X_dot, mc, robot):
    """N_t = J^T ((j'/r) J_dot + r Mc J_dot + (c/r) J) X_dot, eq. (18)."""
    J = cable_jacobian(X, robot)
    J_dot = jacobian_rate(X, X_dot, robot)
    r, j, c = robot.pulley_radius, robot.pulley_inertia, robot.damping
    return J.T @ (((j / r) * J_dot + r * ca.diag(mc) @ J_dot + (c / r) * J) @ X_dot)


def gravity_terms(X, mc, robot):
    """G_t = r (G + J^T Gc) with G = [0, 0, m g], Gc = mc g, eq. (18)."""
    J = cable_jacobian(X, robot)
    G = ca.vertcat(0.0, 0.0, robot.mass * robot.gravity)
    return robot.pulley_radius * (G + J.T @ (mc * robot.gravity))


def forward_dynamics(X, X_dot, tau, mc, robot):
    """X_ddot = M_t^{-1} (-J^T tau - N_t - G_t), eqs. (18), (20)."""
    J = cable_jacobian(X, robot)
    rhs = -J.T @ tau - coriolis_terms(X, X_dot, mc, robot) - gravity_terms(X, mc, robot)
    return ca.solve(inertia_matrix(X, mc, robot), rhs)


def generalized_force(X, X_dot, X_ddot, mc, robot):
    """W = M_t X_ddot + N_t + G_t, so that eq. (18) reads W = -J^T tau."""
    return (inertia_matrix(X, mc, robot) @ X_ddot + coriolis_terms(X, X_dot, mc, robot)
            + gravity_terms(X, mc, robot))


def cable_tensions(X, X_dot, X_ddot, tau, mc, robot):
    """
    T = (tau - j' beta_ddot - c beta_dot + r Mc (g + L_ddot)) / r, eq. (15).

    With beta_dot = -J X_dot / r and L_ddot = J_dot X_dot + J X_ddot (eqs. 5-7).
    """
    J = cable_jacobian(X, robot)
    L_dot = J @ X_dot
    L_ddot = jacobian_rate(X, X_dot, robot) @ X_dot + J @ X_ddot
    r, j, c = robot.pulley_radius, robot.pulley_inertia, robot.damping
    beta_dot, beta_ddot = -L_dot / r, -L_ddot / r
    return (tau - j * beta_ddot - c * beta_dot + r * mc * (robot.gravity + L_ddot)) / r


def minimum_norm_torques(J, W):
    """
    Torques tau solving -J^T tau = W with the least norm (tau in the range of J).

    For n = 3 cables this is tau = -J^{-T} W; for n > 3 the pseudo-inverse solution.
    """
    return -J @ ca.solve(J.T @ J, W)


def symbolic_robot(n):
    """
    Robot with symbolic parameters for n cables, and its parameter vector theta.

    Returns
    -------
    robot : SimpleNamespace
        n_cables, P (n, 3), L0 (n,), mass, pulley_radius, pulley_inertia, damping, gravity.
    theta : casadi.SX, shape (3 n + 5,)
        [P row by row, m, r, j', c, g], the layout of `robot_theta`.

    """
    theta = ca.SX.sym('theta', 3 * n + 5)
    P = ca.reshape(theta[0:3 * n], 3, n).T
    robot = SimpleNamespace(n_cables=n, P=P, L0=ca.sqrt(ca.sum2(P ** 2)),
                            mass=theta[3 * n], pulley_radius=theta[3 * n + 1],
                            pulley_inertia=theta[3 * n + 2], damping=theta[3 * n + 3],
                            gravity=theta[3 * n + 4])
    return robot, theta


def robot_theta(robot):
    """Numerical parameter vector theta of a RobotParameters, layout of `symbolic_robot`."""
    return np.concatenate([robot.P.ravel(), [robot.mass, robot.pulley_radius,
                                             robot.pulley_inertia, robot.damping,
                                             robot.gravity]]).reshape(-1, 1)
