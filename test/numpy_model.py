"""
Independent NumPy statement of the paper's model, for the tests only.

Written from the paper's eqs. (1)-(18) with hand-derived derivatives (J_dot in closed
form), sharing no code with the package: the package builds the same quantities
symbolically in CasADi.
"""

import numpy as np


def lengths_jacobian(X, P):
    """
    Return L (n,), J (n, 3) at one position X (3,), eqs. (2)-(3).

    Parameters
    ----------
    X : ndarray, shape (3,)
        End-effector position.
    P : ndarray, shape (n, 3)
        Anchors.

    """
    D = X - P
    L = np.linalg.norm(D, axis=1)
    return L, D / L[:, None]


def jacobian_rate(X, V, P):
    """
    Return J_dot (n, 3): d/dt (X - P_i)/L_i = V/L_i - (X - P_i) L_dot_i / L_i^2.

    Parameters
    ----------
    X, V : ndarray, shape (3,)
        Position and velocity.
    P : ndarray, shape (n, 3)
        Anchors.

    """
    L, J = lengths_jacobian(X, P)
    L_dot = J @ V
    return V[None, :] / L[:, None] - (X - P) * (L_dot / L ** 2)[:, None]


def matrices(X, V, mc, robot):
    """
    Return M_t, N_t, G_t and J at one state, eq. (18) of the paper.

    Parameters
    ----------
    X, V : ndarray, shape (3,)
        Position and velocity.
    mc : ndarray, shape (n,)
        Counterweights.
    robot : RobotParameters
        Numbers of the robot.

    """
    P = robot.P
    m, r, j, c, g = (robot.mass, robot.pulley_radius, robot.pulley_inertia, robot.damping,
                     robot.gravity)
    _, J = lengths_jacobian(X, P)
    J_dot = jacobian_rate(X, V, P)
    Mc = np.diag(mc)
    M_t = r * (m * np.eye(3) + J.T @ Mc @ J) + (j / r) * J.T @ J
    N_t = J.T @ ((j / r) * J_dot + r * Mc @ J_dot + (c / r) * J) @ V
    G_t = r * (np.array([0.0, 0.0, m * g]) + J.T @ (mc * g))
    return M_t, N_t, G_t, J


def forward_dynamics(X, V, tau, mc, robot):
    """
    Return X_ddot from M_t X_ddot + N_t + G_t = -J^T tau.

    Parameters
    ----------
    X, V : ndarray, shape (3,)
        Position and velocity.
    tau : ndarray, shape (n,)
        Torques.
    mc : ndarray, shape (n,)
        Counterweights.
    robot : RobotParameters
        Numbers of the robot.

    """
    M_t, N_t, G_t, J = matrices(X, V, mc, robot)
    return np.linalg.solve(M_t, -J.T @ tau - N_t - G_t)


def tensions(X, V, A, tau, mc, robot):
    """
    Return T from eq. (15) with beta_dot = -J V / r and L_ddot = J_dot V + J A.

    Parameters
    ----------
    X, V, A : ndarray, shape (3,)
        Position, velocity, acceleration.
    tau : ndarray, shape (n,)
        Torques.
    mc : ndarray, shape (n,)
        Counterweights.
    robot : RobotParameters
        Numbers of the robot.

    """
    r, j, c, g = robot.pulley_radius, robot.pulley_inertia, robot.damping, robot.gravity
    _, J = lengths_jacobian(X, robot.P)
    L_ddot = jacobian_rate(X, V, robot.P) @ V + J @ A
    beta_dot, beta_ddot = -(J @ V) / r, -L_ddot / r
    return (tau - j * beta_ddot - c * beta_dot + r * mc * (g + L_ddot)) / r


def random_state(rng, robot, n_points):
    """
    Return seeded random positions (3, m) inside the workspace and velocities (3, m).

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded generator.
    robot : RobotParameters
        Robot whose anchors bound the workspace.
    n_points : int
        Number of states.

    """
    w = rng.dirichlet([2.0] * robot.n_cables, size=n_points)
    xy = 0.8 * w @ robot.P[:, :2]
    z = rng.uniform(0.2, np.min(robot.P[:, 2]) - 0.2, size=n_points)
    X = np.column_stack([xy, z]).T
    return X, rng.normal(scale=0.5, size=(3, n_points))
