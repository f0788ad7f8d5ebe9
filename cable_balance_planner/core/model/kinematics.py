"""
Forward kinematics: measured pulley angles and rates -> end-effector position and velocity.

The inverse of eqs. (2)-(5). The model's direction, X -> beta, is `dynamics.pulley_angles`
(beta_i = (L0_i - ||X - P_i||) / r, eq. 5); its derivative d(beta)/dX = -J / r (eq. 3) is
generated from it by CasADi, so the relation is stated once. Here:

- the position X solves beta(X) = beta_measured by a Gauss-Newton iteration with a
  backtracking line search, from a start below the anchors: exact for n = 3 cables, the
  least-squares point for n > 3;
- the velocity X_dot solves d(beta)/dX X_dot = beta_dot_measured (eq. 5 differentiated:
  beta_dot = -(1/r) J X_dot), exactly for n = 3 and in the least-squares sense for n > 3.

Lengths that no point has (spheres that do not meet, a negative length, four cables whose
lengths disagree) leave a residual: above `LENGTH_TOLERANCE` (m of cable) they are refused
with a ValueError, as are rates that no velocity has (above `RATE_TOLERANCE`), NaN and a
wrong number of values.
"""

from functools import lru_cache

import casadi as ca
import numpy as np

from .dynamics import pulley_angles, robot_theta, symbolic_robot

# Largest cable-length residual r |beta(X) - beta| (m) of an accepted position: larger means
# that no point has these lengths (1 mm: far above encoder resolution, far below a slack
# cable's error).
LENGTH_TOLERANCE = 1e-3
# Largest cable-rate residual r |d(beta)/dX X_dot - beta_dot| (m/s) of an accepted velocity.
RATE_TOLERANCE = 1e-2
# Gauss-Newton: iteration limit, step (m) below which X has converged, halvings per step.
MAX_ITERATIONS = 50
STEP_TOLERANCE = 1e-13
MAX_HALVINGS = 30


@lru_cache(maxsize=None)
def _angle_functions(n):
    """Return the function (X, theta) -> (beta (n,), d(beta)/dX (n, 3)) of n cables, eq. (5)."""
    robot, theta = symbolic_robot(n)
    X = ca.SX.sym('X', 3)
    beta = pulley_angles(X, robot)
    return ca.Function('pulley_angles', [X, theta], [beta, ca.jacobian(beta, X)])


def angles_and_jacobian(X, robot):
    """
    Return the pulley angles beta(X) (eq. 5) and their Jacobian d(beta)/dX = -J / r.

    Parameters
    ----------
    X : array_like, shape (3,)
        End-effector position, m.
    robot : RobotParameters
        The robot.

    Returns
    -------
    beta : ndarray, shape (n,)
    dbeta_dX : ndarray, shape (n, 3)

    """
    beta, dbeta_dX = _angle_functions(robot.n_cables)(np.asarray(X, dtype=float),
                                                      robot_theta(robot))
    return np.array(beta).ravel(), np.array(dbeta_dX)


def _measured(values, n, what):
    """Return `values` as a finite float array of shape (n,), or raise ValueError."""
    try:
        values = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be {n} numbers, one per cable') from None
    if values.shape != (n,):
        raise ValueError(f'{what} must be {n} numbers, one per cable, got shape {values.shape}')
    if not np.all(np.isfinite(values)):
        raise ValueError(f'{what} must be finite, got {values.tolist()}')
    return values


def initial_position(L, robot):
    """
    Return a start of the position iteration below the anchors, shape (3,).

    Above the centroid of the anchors' horizontal positions, at the mean height that each
    cable of length L_i would give there hanging below its anchor.
    """
    P = robot.P
    centre = P[:, :2].mean(axis=0)
    reach = np.sum((P[:, :2] - centre) ** 2, axis=1)
    drop = np.sqrt(np.maximum(L ** 2 - reach, 1e-6))
    return np.array([centre[0], centre[1], float(np.mean(P[:, 2] - drop))])


def forward_position(beta, robot, guess=None, tolerance=LENGTH_TOLERANCE):
    """
    Return the end-effector position X with pulley angles `beta`, eqs. (2)-(5) inverted.

    Gauss-Newton on the residual beta(X) - beta with a backtracking line search: the one
    point for n = 3 cables (the solution below the anchors), the least-squares point for
    n > 3.

    Parameters
    ----------
    beta : array_like, shape (n,)
        Pulley angles, rad (eq. 5: zero at the origin, growing as the cable shortens).
    robot : RobotParameters
        The robot.
    guess : array_like, shape (3,), optional
        Where to start (the last known position); default `initial_position`.
    tolerance : float
        Largest accepted cable-length residual r |beta(X) - beta|, m.

    Returns
    -------
    ndarray, shape (3,)

    Raises
    ------
    ValueError
        For a wrong number of angles, NaN, or angles whose cable lengths no point has
        (the message gives the residual).

    """
    n, r = robot.n_cables, robot.pulley_radius
    beta = _measured(beta, n, 'pulley angles')
    L = robot.L0 - r * beta                     # eq. (5)
    if np.any(L <= 0.0):
        raise ValueError(f'inconsistent pulley angles: cable lengths {_fmt(L)} m are not all '
                         'positive')
    X = initial_position(L, robot) if guess is None else np.array(guess, dtype=float)
    residual, dbeta_dX = _residual(X, beta, robot)
    cost = residual @ residual
    for _ in range(MAX_ITERATIONS):
        step = np.linalg.lstsq(dbeta_dX, -residual, rcond=None)[0]
        for _ in range(MAX_HALVINGS):
            trial_residual, trial_jacobian = _residual(X + step, beta, robot)
            trial_cost = trial_residual @ trial_residual
            if trial_cost <= cost:
                break
            step = 0.5 * step
        else:
            break                                # no descent left: a (local) minimum
        X, residual, dbeta_dX, cost = X + step, trial_residual, trial_jacobian, trial_cost
        if np.linalg.norm(step) < STEP_TOLERANCE:
            break
    error = r * float(np.max(np.abs(residual)))
    if not np.isfinite(error) or error > tolerance:
        raise ValueError(f'inconsistent pulley angles: no point has cable lengths {_fmt(L)} m '
                         f'(residual {error:.3g} m > {tolerance:g} m)')
    return X


def _residual(X, beta, robot):
    model, dbeta_dX = angles_and_jacobian(X, robot)
    return model - beta, dbeta_dX


def forward_velocity(X, beta_dot, robot, tolerance=RATE_TOLERANCE):
    """
    Return the end-effector velocity X_dot with pulley rates `beta_dot` at position X.

    Solves d(beta)/dX X_dot = beta_dot (eq. 5 differentiated: beta_dot = -(1/r) J X_dot),
    in the least-squares sense for n > 3 cables.

    Parameters
    ----------
    X : array_like, shape (3,)
        End-effector position, m (from `forward_position`).
    beta_dot : array_like, shape (n,)
        Pulley rates, rad/s.
    robot : RobotParameters
        The robot.
    tolerance : float
        Largest accepted cable-rate residual r |d(beta)/dX X_dot - beta_dot|, m/s.

    Returns
    -------
    ndarray, shape (3,)

    Raises
    ------
    ValueError
        For a wrong number of rates, NaN, or rates that no velocity has.

    """
    beta_dot = _measured(beta_dot, robot.n_cables, 'pulley rates')
    _, dbeta_dX = angles_and_jacobian(X, robot)
    X_dot = np.linalg.lstsq(dbeta_dX, beta_dot, rcond=None)[0]
    error = robot.pulley_radius * float(np.max(np.abs(dbeta_dX @ X_dot - beta_dot)))
    if error > tolerance:
        raise ValueError(f'inconsistent pulley rates: no velocity has cable rates '
                         f'{_fmt(-robot.pulley_radius * beta_dot)} m/s (residual {error:.3g} '
                         f'm/s > {tolerance:g} m/s)')
    return X_dot


def forward_kinematics(beta, beta_dot, robot, guess=None):
    """
    Return the end-effector state (X, X_dot) of measured pulley angles and rates.

    Parameters
    ----------
    beta, beta_dot : array_like, shape (n,)
        Pulley angles (rad) and rates (rad/s), eq. (5).
    robot : RobotParameters
        The robot.
    guess : array_like, shape (3,), optional
        Start of the position iteration.

    Returns
    -------
    X, X_dot : ndarray, shape (3,)

    Raises
    ------
    ValueError
        As `forward_position` and `forward_velocity`.

    """
    X = forward_position(beta, robot, guess)
    return X, forward_velocity(X, beta_dot, robot)


def _fmt(values):
    return '[' + ', '.join(f'{v:.6g}' for v in values) + ']'
