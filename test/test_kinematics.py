"""
Forward kinematics (core.model.kinematics): pulley angles and rates -> end-effector state.

The references are the test's own NumPy statement of eqs. (2)-(5) (`numpy_model`): angles
beta = (||P_i|| - ||X - P_i||) / r and rates beta_dot = -(1/r) J X_dot of seeded random
workspace states are mapped back, for n = 3, 4 and 6 cables.
"""

from cable_balance_planner.core.model.kinematics import forward_kinematics, forward_position
from cable_balance_planner.core.model.kinematics import forward_velocity, LENGTH_TOLERANCE
from cable_balance_planner.core.model.robot import paper_robot, RobotParameters
import numpy as np
from numpy_model import lengths_jacobian
import pytest

ROBOTS = {
    3: paper_robot(),
    4: RobotParameters(anchors=[[-1.0, -1.0, 1.6], [1.1, -0.9, 1.5], [1.0, 1.0, 1.7],
                                [-0.9, 1.1, 1.5]]),
    6: RobotParameters(anchors=[[np.cos(a), np.sin(a), 1.4 + 0.1 * (k % 3)]
                                for k, a in enumerate(np.linspace(0.0, 2 * np.pi, 7)[:-1])],
                       pulley_radius=0.05),
}


def angles(X, robot):
    """beta_i = (L0_i - L_i) / r (eq. 5), L_i = ||X - P_i|| (eq. 2)."""
    L, _ = lengths_jacobian(X, robot.P)
    return (np.linalg.norm(robot.P, axis=1) - L) / robot.pulley_radius


def rates(X, X_dot, robot):
    """beta_dot = -(1/r) J X_dot (eqs. 3, 5)."""
    _, J = lengths_jacobian(X, robot.P)
    return -J @ X_dot / robot.pulley_radius


def workspace_states(robot, count, seed):
    """Seeded random positions of the workspace (check_position) and velocities up to 1 m/s."""
    rng = np.random.default_rng(seed)
    low, high = robot.P.min(axis=0), robot.P.max(axis=0)
    states = []
    while len(states) < count:
        X = rng.uniform([low[0], low[1], 0.05], [high[0], high[1], low[2] - 0.05])
        try:
            robot.check_position(X)
        except ValueError:
            continue
        states.append((X, rng.uniform(-1.0, 1.0, 3)))
    return states


@pytest.mark.parametrize('n', sorted(ROBOTS))
def test_round_trip_of_random_workspace_states(n):
    robot = ROBOTS[n]
    for X, X_dot in workspace_states(robot, 40, seed=n):
        X_fk, X_dot_fk = forward_kinematics(angles(X, robot), rates(X, X_dot, robot), robot)
        np.testing.assert_allclose(X_fk, X, rtol=0, atol=1e-10)
        np.testing.assert_allclose(X_dot_fk, X_dot, rtol=0, atol=1e-9)


@pytest.mark.parametrize('n', sorted(ROBOTS))
def test_velocity_is_the_derivative_of_the_position_map(n):
    """X_dot of beta_dot = the central difference of X(beta) along beta_dot."""
    robot, h = ROBOTS[n], 1e-6
    for X, X_dot in workspace_states(robot, 10, seed=10 + n):
        beta, beta_dot = angles(X, robot), rates(X, X_dot, robot)
        difference = (forward_position(beta + h * beta_dot, robot)
                      - forward_position(beta - h * beta_dot, robot)) / (2 * h)
        np.testing.assert_allclose(forward_velocity(X, beta_dot, robot), difference,
                                   rtol=0, atol=1e-6)


def test_least_squares_point_of_slightly_noisy_lengths():
    """With n > 3, lengths off by 0.1 mm give the least-squares point, close to the true one."""
    robot = ROBOTS[4]
    rng = np.random.default_rng(7)
    X, _ = workspace_states(robot, 1, seed=7)[0]
    noise = rng.normal(0.0, 1e-4, robot.n_cables)
    X_fk = forward_position(angles(X, robot) + noise / robot.pulley_radius, robot)
    assert np.linalg.norm(X_fk - X) < 5e-4
    L, J = lengths_jacobian(X_fk, robot.P)
    L_measured = np.linalg.norm(X - robot.P, axis=1) - noise
    # the least-squares optimality condition J^T (L(X) - L_measured) = 0
    np.testing.assert_allclose(J.T @ (L - L_measured), 0.0, atol=1e-12)


def test_warm_start_guess_gives_the_same_point():
    robot = ROBOTS[3]
    X, _ = workspace_states(robot, 1, seed=3)[0]
    np.testing.assert_allclose(forward_position(angles(X, robot), robot, guess=X + 0.05), X,
                               atol=1e-10)


def _inconsistent_four():
    """Four cable lengths of a point, one of them 5 cm too long."""
    robot = ROBOTS[4]
    beta = angles(np.array([0.1, 0.0, 0.8]), robot)
    beta[2] -= 0.05 / robot.pulley_radius
    return beta, robot


@pytest.mark.parametrize('case, match', [
    (lambda: (np.zeros(2), ROBOTS[3]), r'pulley angles must be 3 numbers.*shape \(2,\)'),
    (lambda: ([0.0, np.nan, 0.0], ROBOTS[3]), 'pulley angles must be finite'),
    (lambda: (['a', 0.0, 0.0], ROBOTS[3]), 'pulley angles must be 3 numbers'),
    # every cable 2 m shorter than at the origin: no point is that close to three anchors
    (lambda: (np.full(3, 1.9 / 0.03), ROBOTS[3]), 'inconsistent pulley angles: cable lengths'),
    # three cables of 0.2 m: the spheres around the anchors do not meet
    (lambda: ((ROBOTS[3].L0 - 0.2) / 0.03, ROBOTS[3]),
     r'inconsistent pulley angles: no point has cable lengths \[0.2, 0.2, 0.2\] m'),
    (_inconsistent_four, r'inconsistent pulley angles: no point has .* \(residual'),
])
def test_inconsistent_angles_are_refused(case, match):
    beta, robot = case()
    with pytest.raises(ValueError, match=match):
        forward_position(beta, robot)


def test_inconsistent_rates_are_refused():
    robot = ROBOTS[4]
    X, X_dot = workspace_states(robot, 1, seed=4)[0]
    beta_dot = rates(X, X_dot, robot)
    beta_dot[0] += 0.1 / robot.pulley_radius            # cable 1 runs 0.1 m/s too fast
    with pytest.raises(ValueError, match='inconsistent pulley rates: no velocity'):
        forward_velocity(X, beta_dot, robot)
    with pytest.raises(ValueError, match='pulley rates must be finite'):
        forward_velocity(X, [0.0, 0.0, np.inf, 0.0], robot)
    with pytest.raises(ValueError, match='pulley rates must be 4 numbers'):
        forward_velocity(X, [0.0, 0.0, 0.0], robot)


def test_the_length_tolerance_separates_noise_from_inconsistency():
    """Residuals just below LENGTH_TOLERANCE pass, just above it are refused (n = 4)."""
    robot = ROBOTS[4]
    X = np.array([0.1, 0.0, 0.8])
    beta = angles(X, robot)
    _, J = lengths_jacobian(X, robot.P)
    # a length error orthogonal to the range of J leaves a residual of exactly its size
    null = np.linalg.svd(J.T)[2][-1]
    for scale, ok in ((0.9, True), (1.1, False)):
        error = scale * LENGTH_TOLERANCE * null / np.max(np.abs(null))
        if ok:
            forward_position(beta - error / robot.pulley_radius, robot)
        else:
            with pytest.raises(ValueError, match='inconsistent'):
                forward_position(beta - error / robot.pulley_radius, robot)
